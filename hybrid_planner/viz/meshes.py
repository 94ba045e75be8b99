"""Robot link meshes for the viewer, as compact triangle arrays grouped by colour.

:func:`robot_meshes` reads the URDF's visual (or collision) geometry through Pinocchio — the
same URDF and ``package_dir`` as :func:`hybrid_planner.robot.load_panda` — loads each mesh
file with trimesh, merges duplicate vertices (normals are recomputed in the browser) and
groups the sub-meshes of a link by colour, so that every link is drawn by a few buffer
meshes in its own frame. The result is cached per robot model and kind.

Sizes for the Panda of pybullet_data: visual meshes 52.5 k vertices / 102 k triangles
(about 1.2 MB as float32 + uint16 arrays), collision meshes 2.7 k triangles.
"""

from __future__ import annotations

import functools
import os
import warnings
from dataclasses import dataclass
from typing import cast

import numpy as np
import pinocchio as pin

from .._validate import check_choice
from ..robot import RobotModel
from .colors import COLORS

__all__ = ["LinkMesh", "MESH_KINDS", "robot_meshes"]

#: What :func:`robot_meshes` can draw.
MESH_KINDS: tuple[str, ...] = ("visual", "collision")


@dataclass(frozen=True, eq=False)
class LinkMesh:
    """One colour group of one link's mesh.

    Attributes:
        link: frame name the mesh is fixed in (``T_world_link`` places it).
        T_link_mesh: (4, 4) placement of the vertices in the link frame.
        vertices: (V, 3) float32 m, in the mesh frame (mesh scale applied).
        faces: (F, 3) uint16 or uint32 vertex indices.
        color: ``0xRRGGBB``.
    """

    link: str
    T_link_mesh: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    color: int


def _quantize_color(rgb) -> int:
    """RGB 0..255 -> 0xRRGGBB with each channel rounded to a step of 16 (so groups stay few)."""
    c = np.clip(np.round(np.asarray(rgb, dtype=float)[:3] / 16.0) * 16.0, 0, 255).astype(int)
    return int(c[0]) << 16 | int(c[1]) << 8 | int(c[2])


def _submesh_color(g) -> int:
    """The colour pybullet would show for a trimesh sub-mesh: its texture's mean if it has one,
    else the material's diffuse colour, else Panda white."""
    visual = g.visual
    mat = getattr(visual, "material", None)
    if getattr(mat, "image", None) is not None:
        try:
            return _quantize_color(visual.to_color().vertex_colors[:, :3].mean(axis=0))
        except Exception:  # a texture trimesh cannot sample: fall back to the diffuse colour
            pass
    main = getattr(mat, "main_color", None)
    if main is not None:
        return _quantize_color(main)
    if hasattr(visual, "vertex_colors") and getattr(visual, "kind", None) in ("vertex", "face"):
        return _quantize_color(np.asarray(visual.vertex_colors)[:, :3].mean(axis=0))
    return COLORS["robot_light"]


def _load_parts(path: str, single_color: int | None) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """(vertices, faces, colour) of each sub-mesh of a mesh file."""
    import trimesh

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = cast(trimesh.Scene, trimesh.load(path, force="scene", process=False))  # force="scene": a Scene
    parts = []
    for node in scene.graph.nodes_geometry:
        T, name = scene.graph[node]
        g = scene.geometry[name]
        if not hasattr(g, "faces") or len(g.faces) == 0:
            continue
        v = np.asarray(g.vertices, dtype=float) @ T[:3, :3].T + T[:3, 3]
        color = single_color if single_color is not None else _submesh_color(g)
        parts.append((v, np.asarray(g.faces, dtype=np.int64), color))
    return parts


def _merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate parts and merge duplicate vertices (rounded to 1e-6 m)."""
    V = np.concatenate([p[0] for p in parts])
    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    F = np.concatenate([p[1] + o for p, o in zip(parts, offsets)])
    key = np.round(V * 1e6).astype(np.int64)
    uniq, inverse = np.unique(key, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    Vm = np.zeros((len(uniq), 3))
    Vm[inverse] = V
    Fm = inverse[F]
    keep = (Fm[:, 0] != Fm[:, 1]) & (Fm[:, 1] != Fm[:, 2]) & (Fm[:, 0] != Fm[:, 2])
    Fm = Fm[keep]
    dtype = np.uint16 if len(Vm) < 65536 else np.uint32
    return Vm.astype(np.float32), Fm.astype(dtype)


@functools.lru_cache(maxsize=8)
def robot_meshes(robot: RobotModel, kind: str = "visual") -> tuple[LinkMesh, ...]:
    """The link meshes of ``robot`` (cached per model object and kind).

    Args:
        robot: a :class:`~hybrid_planner.robot.RobotModel` (its ``urdf_path`` and ``package_dir``).
        kind: ``"visual"`` (the URDF's visual meshes, with their colours) or ``"collision"``
            (the collision meshes, Panda white; about 40 times smaller).

    Returns:
        The meshes, each fixed in one link frame of ``robot``.
    """
    check_choice("kind", kind, MESH_KINDS)
    gtype = pin.GeometryType.VISUAL if kind == "visual" else pin.GeometryType.COLLISION
    if kind == "collision":
        geom = robot.collision_model
    else:
        geom = pin.buildGeomFromUrdf(robot.model, robot.urdf_path, gtype, package_dirs=[robot.package_dir])
    model = robot.model
    out: list[LinkMesh] = []
    for g in geom.geometryObjects:
        path = getattr(g, "meshPath", "")
        if not path or not os.path.isfile(path):
            continue  # primitive shapes are not used by the Panda URDF
        frame = model.frames[g.parentFrame]
        # geometry placement is relative to the parent joint; the frame's too
        T_link_mesh = (frame.placement.inverse() * g.placement).homogeneous.copy()
        scale = np.asarray(g.meshScale, dtype=float).reshape(3)
        single = COLORS["robot_collision_mesh"] if kind == "collision" else None
        groups: dict[int, list] = {}
        for v, f, color in _load_parts(path, single):
            groups.setdefault(color, []).append((v * scale, f))
        for color, parts in sorted(groups.items()):
            V, F = _merge(parts)
            V.setflags(write=False)
            F.setflags(write=False)
            T_link_mesh.setflags(write=False)
            out.append(LinkMesh(frame.name, T_link_mesh, V, F, color))
    return tuple(out)

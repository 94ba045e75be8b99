"""A robot's collision meshes in its link frames (trimesh), and point-in-mesh tests.

:func:`link_collision_meshes` turns the Pinocchio collision model of a
:class:`~hybrid_planner.robot.model.RobotModel` into one trimesh per link frame; the sphere fitter
(:mod:`hybrid_planner.robot.sphere_fit`), the exact mesh distances
(:mod:`hybrid_planner.robot.mesh_distance`) and the coverage tests read them.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, cast

import numpy as np

from .._validate import SeedLike, check_positive_int, rng_from
from ..errors import InputError
from .model import RobotModel

if TYPE_CHECKING:
    import trimesh

__all__ = ["link_collision_meshes", "sample_surface", "winding_numbers", "outside_mesh"]


def _geometry_mesh(geom_obj):
    """A trimesh of one Pinocchio GeometryObject in its own (geometry) frame, scaled."""
    import coal
    import trimesh

    g = geom_obj.geometry
    path = getattr(geom_obj, "meshPath", "")
    scale = np.asarray(getattr(geom_obj, "meshScale", np.ones(3)), dtype=float)
    if isinstance(g, coal.Box):
        return trimesh.creation.box(extents=2.0 * np.asarray(g.halfSide))
    if isinstance(g, coal.Sphere):
        return trimesh.creation.icosphere(subdivisions=2, radius=g.radius)
    if isinstance(g, coal.Capsule):
        return trimesh.creation.capsule(height=2.0 * g.halfLength, radius=g.radius, count=[32, 16])
    if isinstance(g, coal.Cylinder):
        return trimesh.creation.cylinder(radius=g.radius, height=2.0 * g.halfLength, sections=32)
    if path and os.path.isfile(path):
        m = trimesh.load(path, force="mesh")
        m.merge_vertices()
        m.apply_scale(scale) if np.allclose(scale, scale[0]) else m.apply_transform(np.diag([*scale, 1.0]))
        return m
    if isinstance(g, coal.BVHModelBase):  # already scaled by Pinocchio's loader
        V = np.array([g.vertex(i) for i in range(g.num_vertices)], dtype=float)
        tris = (g.tri_indices(i) for i in range(g.num_tris))
        F = np.array([[t[0], t[1], t[2]] for t in tris], dtype=np.int64)
        return trimesh.Trimesh(V, F, process=True)
    raise InputError("collision_model", f"geometry {geom_obj.name!r} of type {type(g).__name__} is not supported")


def link_collision_meshes(robot: RobotModel) -> dict[str, trimesh.Trimesh]:
    """Collision meshes of ``robot`` expressed in their link frames.

    Each ``GeometryObject`` is attached to a frame (``parentFrame``) with a placement relative
    to its parent joint; the mesh is moved into the frame by ``frame.placement^-1 * placement``.
    Several geometries on one link are concatenated.

    Returns:
        link frame name -> ``trimesh.Trimesh`` (vertices in m, link frame), in kinematic order.
    """
    import trimesh

    parts: dict[str, list] = {}
    model = robot.model
    for go in robot.collision_model.geometryObjects:
        frame = model.frames[go.parentFrame]
        if frame.parentJoint != go.parentJoint:  # frame on another joint: fall back to joint-relative
            frame = None
        m = _geometry_mesh(go).copy()
        M = go.placement if frame is None else frame.placement.inverse() * go.placement
        m.apply_transform(M.homogeneous)
        name = model.frames[go.parentFrame].name if frame is not None else model.names[go.parentJoint]
        parts.setdefault(name, []).append(m)
    out: dict[str, trimesh.Trimesh] = {}
    for name, ms in parts.items():  # (trimesh types concatenate() as any Geometry: of meshes it is a mesh)
        out[name] = ms[0] if len(ms) == 1 else cast("trimesh.Trimesh", trimesh.util.concatenate(ms))
    return out


def sample_surface(mesh: trimesh.Trimesh, n: int, seed: SeedLike = 0) -> np.ndarray:
    """``n`` points (n, 3) uniformly on the surface of a trimesh (area-weighted, seeded)."""
    n = check_positive_int("n", n)
    rng = rng_from(seed)
    tri = mesh.vertices[mesh.faces]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    face = rng.choice(len(area), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    t = tri[face]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def winding_numbers(mesh: trimesh.Trimesh, points: np.ndarray, chunk: int = 2000) -> np.ndarray:
    """Generalised winding numbers (P,) of ``points (P, 3)`` w.r.t. a triangle mesh (same frame).

    About 1 inside a closed, outward-oriented mesh and 0 outside (robust to small holes;
    Van Oosterom-Strackee solid angles).
    """
    tri = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]  # (F, 3, 3)
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        x = points[s:s + chunk, None, None, :]
        v = tri[None] - x  # (n, F, 3, 3)
        a, b, c = v[:, :, 0], v[:, :, 1], v[:, :, 2]
        la, lb, lc = (np.linalg.norm(w, axis=-1) for w in (a, b, c))
        det = np.einsum("...i,...i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("...i,...i", a, b) * lc + np.einsum("...i,...i", b, c) * la
               + np.einsum("...i,...i", c, a) * lb)
        out[s:s + chunk] = np.arctan2(det, den).sum(axis=1) / (2.0 * np.pi)
    return out


def outside_mesh(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Bool (P,): points (P, 3) outside a link mesh (face half-spaces when the mesh is convex,
    else generalised winding number < 1/2)."""
    if mesh.is_watertight and mesh.is_convex:
        n = np.asarray(mesh.face_normals)
        d = np.einsum("fi,fi->f", n, np.asarray(mesh.vertices)[np.asarray(mesh.faces)[:, 0]])
        out = np.zeros(len(points), dtype=bool)
        for s in range(0, len(points), 20000):
            out[s:s + 20000] = np.any(points[s:s + 20000] @ n.T - d > 0.0, axis=1)
        return out
    return winding_numbers(mesh, points) < 0.5

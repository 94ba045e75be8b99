"""Build the Meshcat scene of an :class:`~hybrid_planner.viz.episode.EpisodeView`.

:func:`build_scene` turns an episode into a list of Meshcat *commands* (``set_object``,
``set_transform``, ``set_property``, one ``set_animation``) in the lowered dict form that the
Meshcat viewer decodes from msgpack. The same list feeds the live viewer (sent over ZeroMQ to a
Meshcat server on 127.0.0.1, :mod:`hybrid_planner.viz.live`) and the self-contained page
(:mod:`hybrid_planner.viz.html`), so both show the same thing.

Scene tree (every path under ``/meshcat``)::

    robot/<link>/<k>             actuated Panda, one node per link (animated), meshes by colour
    ghost/panda/<link>/<k>       the ghost as a real Panda (rotate_180 only; collision meshes)
    ghost/spheres/s<j>           ghost spheres (animated positions; the steps that were seen)
    ghost/forecast/s<j>          the same spheres at the forecast steps (EpisodeView.ghost_forecast_from on)
    robot_spheres/s<i>           the actuated Panda's spheres (on request)
    collisions/robot/s<i>        red: robot spheres of colliding pairs, visible at those steps
    collisions/ghost/s<j>        red: ghost spheres of colliding pairs
    collisions/obstacle/s<k>     red: obstacle spheres of colliding pairs
    collisions/links/<n>         red bars joining the centres of the deepest pairs of a step
    paths/<kind>/<n>             end-effector paths (tube + step knots); replans shown in turn
    targets/<p>                  target frames (x red, y green, z blue), targets/active marker
    obstacles, boxes, areas      static scene

Mesh geometry is emitted once (one ``set_object`` per link and colour); the animation only
moves nodes, with ``times``/``values`` packed as float32 typed arrays (4 bytes a number).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .._validate import check_choice, check_range
from ..errors import InputError, OptionalDependencyError
from ..robot.pose import matrix_to_quat, transform_from_pose
from .colors import COLORS, OPACITY, PATH_KINDS, hex_color
from .episode import EpisodeView
from .meshes import MESH_KINDS, robot_meshes

if TYPE_CHECKING:
    from ..robot.model import RobotModel

__all__ = ["SceneOptions", "Scene", "build_scene", "GHOST_MODES", "SPHERE_MODES", "ROOT"]

ROOT = "/meshcat"
#: How the ghost is drawn.
GHOST_MODES: tuple[str, ...] = ("auto", "spheres", "meshes")
#: Which sphere sets are drawn.
SPHERE_MODES: tuple[str, ...] = ("auto", "none", "ghost", "robot", "both")

_EXT_FLOAT32 = 0x17
_EXT_UINT16 = 0x14
_EXT_UINT32 = 0x16
_INTERPOLATE_DISCRETE = 2300  # THREE.InterpolateDiscrete

#: Orbit centre (m, world) of the default camera: between the two robots.
CAMERA_TARGET = (0.5, 0.0, 0.32)
#: Camera position relative to the orbit centre (m, world): in front (-y), a little above.
CAMERA_OFFSET = (0.1, -1.25, 0.5)


@dataclass(frozen=True)
class SceneOptions:
    """What to draw and how.

    Attributes:
        ghost: ``"auto"`` (meshes when the ghost is a real Panda — ``rotate_180`` with ``ghost_q``
            — else spheres), ``"spheres"`` or ``"meshes"`` (needs ``rotate_180`` and ``ghost_q``).
        spheres: sphere sets to draw: ``"auto"`` (the ghost's when it is drawn as spheres),
            ``"none"``, ``"ghost"``, ``"robot"`` or ``"both"``.
        robot_meshes: ``"visual"`` or ``"collision"`` meshes for the actuated Panda.
        paths: path kinds to draw (default: every kind the episode has).
        collisions: highlight colliding sphere pairs.
        max_links: how many of a step's deepest colliding pairs get a red bar between centres.
        targets: draw target frames.
        speed: playback speed (1 = real time, ``dt`` per step).
        path_radius: m, tube radius of the end-effector paths.
        loop: repeat the animation forever (else play once).
        autoplay: start playing when the page opens.
    """

    ghost: str = "auto"
    spheres: str = "auto"
    robot_meshes: str = "visual"
    paths: tuple[str, ...] | None = None
    collisions: bool = True
    max_links: int = 3
    targets: bool = True
    speed: float = 1.0
    path_radius: float = 0.004
    loop: bool = True
    autoplay: bool = True

    def __post_init__(self):
        check_choice("ghost", self.ghost, GHOST_MODES)
        check_choice("spheres", self.spheres, SPHERE_MODES)
        check_choice("robot_meshes", self.robot_meshes, MESH_KINDS)
        if self.paths is not None:
            paths = tuple(self.paths)
            for p in paths:
                check_choice("paths", p, PATH_KINDS)
            object.__setattr__(self, "paths", paths)
        if isinstance(self.max_links, bool) or not isinstance(self.max_links, int) or self.max_links < 0:
            raise InputError("max_links", f"expected an int >= 0, got {self.max_links!r}")
        check_range("speed", self.speed, 0.0, lo_open=True)
        check_range("path_radius", self.path_radius, 0.0, lo_open=True)


@dataclass
class Scene:
    """The commands of one episode and what the page shows beside the 3-D view.

    Attributes:
        commands: lowered Meshcat commands, in order (the animation last).
        legend: (label, ``#rrggbb``) of what is drawn.
        steps: per step: phase name, number of colliding pairs, least clearance (m or None).
        dt: s per step, fps: animation frames per second (``speed / dt``).
        title, info: shown in the page.
        ghost_mode, sphere_mode: what ``auto`` resolved to.
        notes: lines of text for the page's panel (``EpisodeView.notes``).
        curves: kind -> per-step clearance (m, None where not finite), drawn as a chart in the page.
        margin_m: the chart's dashed line (m), or None.
        window: the chart's shaded steps (first, last), or None.
    """

    commands: list[dict]
    legend: list[tuple[str, str]]
    steps: list[dict]
    dt: float
    fps: float
    title: str
    info: dict
    ghost_mode: str
    sphere_mode: str
    n_steps: int = 0
    stats: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    curves: dict = field(default_factory=dict)
    margin_m: float | None = None
    window: tuple[int, int] | None = None


# ============================================================================ lowering helpers
class _Ids:
    def __init__(self):
        self._n = itertools.count()

    def __call__(self, prefix: str) -> str:
        return f"hp-{prefix}-{next(self._n)}"


def _ext_array(arr: np.ndarray, kind: str) -> dict:
    import umsgpack

    if kind == "f32":
        a = np.ascontiguousarray(arr, dtype="<f4")
        return {"itemSize": 1, "type": "Float32Array", "array": umsgpack.Ext(_EXT_FLOAT32, a.tobytes()), "normalized": False}
    if kind == "index":
        a = np.ascontiguousarray(arr)
        if a.max(initial=0) < 65536:
            return {"itemSize": 1, "type": "Uint16Array", "array": umsgpack.Ext(_EXT_UINT16, a.astype("<u2").tobytes()), "normalized": False}
        return {"itemSize": 1, "type": "Uint32Array", "array": umsgpack.Ext(_EXT_UINT32, a.astype("<u4").tobytes()), "normalized": False}
    raise ValueError(kind)


def _f32(arr) -> object:
    import umsgpack

    return umsgpack.Ext(_EXT_FLOAT32, np.ascontiguousarray(arr, dtype="<f4").reshape(-1).tobytes())


def _col_major(T: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(T, dtype=float).T.reshape(-1)]


def _material(ids, color: int, *, opacity: float = 1.0, kind: str = "MeshPhongMaterial", **extra) -> dict:
    m = {"uuid": ids("mat"), "type": kind, "color": int(color), "transparent": bool(opacity < 1.0),
         "opacity": float(opacity), "side": 2 if kind.startswith("Mesh") else 0}
    if kind == "MeshPhongMaterial":
        m["shininess"] = 30
    if opacity < 1.0:
        m["depthWrite"] = False
    m.update(extra)
    return m


def _object(ids, geometry: dict, material: dict, *, obj_type: str = "Mesh", matrix: np.ndarray | None = None) -> dict:
    obj = {"uuid": ids("obj"), "type": obj_type, "geometry": geometry["uuid"], "material": material["uuid"],
           "matrix": _col_major(np.eye(4) if matrix is None else matrix)}
    return {"metadata": {"version": 4.5, "type": "Object"}, "geometries": [geometry], "materials": [material],
            "object": obj}


def _set_object(path: str, obj: dict) -> dict:
    return {"type": "set_object", "object": obj, "path": path}


def _set_transform(path: str, T: np.ndarray) -> dict:
    return {"type": "set_transform", "path": path, "matrix": _col_major(T)}


def _set_property(path: str, key: str, value) -> dict:
    return {"type": "set_property", "path": path, "property": key, "value": value}


def _translation(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _sphere(ids, r: float, segments: int = 16) -> dict:
    return {"uuid": ids("geom"), "type": "SphereGeometry", "radius": float(r), "widthSegments": segments,
            "heightSegments": max(8, segments * 3 // 4)}


def _box(ids, size) -> dict:
    return {"uuid": ids("geom"), "type": "BoxGeometry", "width": float(size[0]), "height": float(size[1]),
            "depth": float(size[2])}


def _buffer_mesh(ids, vertices: np.ndarray, faces: np.ndarray) -> dict:
    pos = _ext_array(np.asarray(vertices, dtype=np.float32).reshape(-1), "f32")
    pos["itemSize"] = 3
    return {"uuid": ids("geom"), "type": "BufferGeometry",
            "data": {"attributes": {"position": pos}, "index": _ext_array(np.asarray(faces).reshape(-1), "index")}}


def _points_geometry(ids, points: np.ndarray) -> dict:
    pos = _ext_array(np.asarray(points, dtype=np.float32).reshape(-1), "f32")
    pos["itemSize"] = 3
    return {"uuid": ids("geom"), "type": "BufferGeometry", "data": {"attributes": {"position": pos}}}


def _grid_geometry(ids, x=(-1.0, 2.0), y=(-1.2, 1.2), step=0.1) -> dict:
    xs = np.arange(x[0], x[1] + 1e-9, step)
    ys = np.arange(y[0], y[1] + 1e-9, step)
    segs = [((a, y[0], 0.0), (a, y[1], 0.0)) for a in xs] + [((x[0], b, 0.0), (x[1], b, 0.0)) for b in ys]
    return _points_geometry(ids, np.asarray(segs, dtype=float).reshape(-1, 3))


def _tube(points: np.ndarray, radius: float, sides: int = 8) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices and faces of a tube along a polyline (consecutive duplicates dropped); None if < 2 points."""
    P = np.asarray(points, dtype=float)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(P, axis=0), axis=1) > 1e-6])
    P = P[keep]
    if len(P) < 2:
        return None
    tang = np.gradient(P, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    # parallel-transport frames: no twisting along the path
    ref = np.array([0.0, 0.0, 1.0]) if abs(tang[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n = np.cross(tang[0], ref)
    n /= np.linalg.norm(n)
    normals = np.empty_like(P)
    for k in range(len(P)):
        n = n - np.dot(n, tang[k]) * tang[k]
        n /= max(np.linalg.norm(n), 1e-12)
        normals[k] = n
    binormals = np.cross(tang, normals)
    ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.cos(ang)[None, :, None] * normals[:, None] + np.sin(ang)[None, :, None] * binormals[:, None]
    V = (P[:, None] + radius * ring).reshape(-1, 3)
    faces = []
    for k in range(len(P) - 1):
        for s in range(sides):
            a, b = k * sides + s, k * sides + (s + 1) % sides
            c, d = a + sides, b + sides
            faces += [(a, c, b), (b, c, d)]
    return V, np.asarray(faces, dtype=np.int64)


def _bool_track(name: str, flags: Sequence[bool] | np.ndarray) -> dict:
    """A discrete visibility track with keys only where ``flags`` change."""
    flags = [bool(f) for f in flags]
    times, values = [0.0], [flags[0]]
    for t in range(1, len(flags)):
        if flags[t] != flags[t - 1]:
            times.append(float(t))
            values.append(flags[t])
    if times[-1] != len(flags) - 1:
        times.append(float(len(flags) - 1))
        values.append(flags[-1])
    return {"name": f".{name}", "type": "boolean", "times": _f32(times), "values": values}


def _vec_track(name: str, values: np.ndarray, jstype: str = "vector3", discrete: bool = False) -> dict:
    V = np.asarray(values, dtype=float)
    tr = {"name": f".{name}", "type": jstype, "times": _f32(np.arange(len(V), dtype=float)), "values": _f32(V)}
    if discrete:
        tr["interpolation"] = _INTERPOLATE_DISCRETE
    return tr


def _pose_tracks(T: np.ndarray) -> list[dict]:
    """Position and quaternion (x, y, z, w) tracks of transforms (T, 4, 4)."""
    q_wijk = matrix_to_quat(T[:, :3, :3])
    # keep consecutive quaternions in the same hemisphere (interpolation is then the short way)
    for k in range(1, len(q_wijk)):
        if np.dot(q_wijk[k], q_wijk[k - 1]) < 0:
            q_wijk[k] = -q_wijk[k]
    return [_vec_track("position", T[:, :3, 3]), _vec_track("quaternion", q_wijk[:, [1, 2, 3, 0]], "quaternion")]


def _rotation_y_to(d: np.ndarray) -> np.ndarray:
    """Rotation matrix taking +y to the unit vector ``d``."""
    y = np.array([0.0, 1.0, 0.0])
    v = np.cross(y, d)
    c = float(np.dot(y, d))
    if np.linalg.norm(v) < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K * (1.0 / (1.0 + c))


# ============================================================================ the builder
def _resolve_modes(view: EpisodeView, opts: SceneOptions) -> tuple[str, str]:
    can_mesh = view.ghost_q is not None and view.ghost_placement == "rotate_180"
    if opts.ghost == "meshes" and not can_mesh:
        why = ("the ghost is mirrored (mirror_x is a reflection: no real Panda can stand there)"
               if view.ghost_placement == "mirror_x" else "the episode has no ghost joints (ghost_q)")
        raise InputError("ghost", f"cannot draw the ghost with meshes: {why}; use 'spheres'")
    if view.ghost_spheres is None and view.ghost_q is None:
        ghost = "none"
    elif opts.ghost == "auto":
        ghost = "meshes" if can_mesh else ("spheres" if view.ghost_spheres is not None else "none")
    else:
        ghost = opts.ghost
    if ghost == "spheres" and view.ghost_spheres is None:
        raise InputError("ghost", "the episode has no ghost spheres to draw")
    spheres = opts.spheres
    if spheres == "auto":
        spheres = "ghost" if ghost == "spheres" else "none"
    if spheres in ("ghost", "both") and view.ghost_spheres is None:
        raise InputError("spheres", "the episode has no ghost spheres to draw")
    return ghost, spheres


def build_scene(view: EpisodeView, options: SceneOptions | None = None, *, robot: RobotModel | None = None) -> Scene:
    """The Meshcat commands showing ``view``.

    Args:
        view: the episode.
        options: what to draw (default :class:`SceneOptions`).
        robot: the actuated robot model (default :func:`hybrid_planner.robot.load_panda`).

    Returns:
        A :class:`Scene`; its ``commands`` can be sent to a live viewer or written as a page.
    """
    from ..robot import load_panda

    try:
        import umsgpack  # noqa: F401  (meshcat's msgpack; the commands carry its Ext arrays)
    except ImportError:
        raise OptionalDependencyError("meshcat", "viz") from None
    if not isinstance(view, EpisodeView):
        raise InputError("view", f"expected an EpisodeView, got {type(view).__name__}")
    opts = options or SceneOptions()
    if not isinstance(opts, SceneOptions):
        raise InputError("options", f"expected SceneOptions, got {type(opts).__name__}")
    robot = robot or load_panda()
    ghost_mode, sphere_mode = _resolve_modes(view, opts)
    ids = _Ids()
    cmds: list[dict] = []
    clips: list[dict] = []
    legend: list[tuple[str, str]] = []
    T = view.n_steps
    fps = opts.speed / view.dt

    def clip(path: str, tracks: list[dict]):
        clips.append({"path": path, "clip": {"fps": fps, "name": "default", "tracks": tracks}})

    # --- scene setup: camera, floor grid (Meshcat's own 20 m grid is hidden: a 3 x 2.4 m one at 10 cm)
    cmds.append(_set_transform("/Cameras/default", _translation(CAMERA_TARGET)))
    off = CAMERA_OFFSET  # world offset of the camera from its orbit centre; the camera node is y-up
    cmds.append(_set_property("/Cameras/default/rotated/<object>", "position", [off[0], off[2], -off[1]]))
    cmds.append(_set_property("/Grid", "visible", False))
    cmds.append(_set_property("/Axes", "visible", False))
    cmds.append(_set_object(f"{ROOT}/floor", _object(ids, _grid_geometry(ids), _material(
        ids, COLORS["floor_grid"], kind="LineBasicMaterial", opacity=0.45), obj_type="LineSegments")))

    # --- the actuated Panda
    meshes = robot_meshes(robot, opts.robot_meshes)
    links = list(dict.fromkeys(m.link for m in meshes))
    T_links = robot.frame_transforms(view.q, links, check_limits=False)  # (T, L, 4, 4)
    for li, link in enumerate(links):
        path = f"{ROOT}/robot/{link}"
        for k, m in enumerate(x for x in meshes if x.link == link):
            geom = _buffer_mesh(ids, m.vertices, m.faces)
            cmds.append(_set_object(f"{path}/{k}", _object(ids, geom, _material(ids, m.color), matrix=m.T_link_mesh)))
        cmds.append(_set_transform(path, T_links[0, li]))
        clip(path, _pose_tracks(T_links[:, li]))
    legend.append(("actuated Panda", hex_color(COLORS["robot_light"])))

    # --- the ghost
    if ghost_mode == "meshes":
        from ..robot.mesh_distance import placement_matrix

        ghost_q = view.ghost_q
        assert ghost_q is not None  # _resolve_modes draws meshes only with the ghost's joints
        B = placement_matrix(view.ghost_placement)
        gmeshes = robot_meshes(robot, "collision")
        glinks = list(dict.fromkeys(m.link for m in gmeshes))
        G = np.einsum("ij,tljk->tlik", B, robot.frame_transforms(ghost_q, glinks, check_limits=False))
        mat = lambda: _material(ids, COLORS["ghost_mesh"], opacity=OPACITY["ghost_mesh"])  # noqa: E731
        for li, link in enumerate(glinks):
            path = f"{ROOT}/ghost/panda/{link}"
            for k, m in enumerate(x for x in gmeshes if x.link == link):
                cmds.append(_set_object(f"{path}/{k}", _object(ids, _buffer_mesh(ids, m.vertices, m.faces), mat(),
                                                               matrix=m.T_link_mesh)))
            cmds.append(_set_transform(path, G[0, li]))
            clip(path, _pose_tracks(G[:, li]))
        legend.append(("ghost Panda (rotate_180)", hex_color(COLORS["ghost_mesh"])))

    def sphere_set(prefix: str, S: np.ndarray, color: int, opacity: float):
        for j in range(S.shape[1]):
            path = f"{prefix}/s{j}"
            cmds.append(_set_object(path, _object(ids, _sphere(ids, S[0, j, 3]), _material(ids, color, opacity=opacity))))
            cmds.append(_set_transform(path, _translation(S[0, j, :3])))
            if np.ptp(S[:, j, :3], axis=0).max() > 0:
                clip(path, [_vec_track("position", S[:, j, :3])])

    def shown_while(path: str, flags: list[bool]):
        cmds.append(_set_property(path, "visible", bool(flags[0])))
        clip(path, [_bool_track("visible", flags)])

    if sphere_mode in ("ghost", "both"):
        f = view.ghost_forecast_from
        ghost_spheres = view.ghost_spheres
        assert ghost_spheres is not None  # _resolve_modes refuses these modes without them
        sphere_set(f"{ROOT}/ghost/spheres", ghost_spheres, COLORS["ghost_spheres"], OPACITY["ghost_spheres"])
        if f is None or f >= T:
            legend.append((f"ghost spheres ({view.ghost_placement})", hex_color(COLORS["ghost_spheres"])))
        else:  # seen until step f - 1, a forecast from step f on: two sets, each shown at its steps
            sphere_set(f"{ROOT}/ghost/forecast", ghost_spheres, COLORS["ghost_forecast"], OPACITY["ghost_forecast"])
            if T > 1:
                shown_while(f"{ROOT}/ghost/spheres", [t < f for t in range(T)])
                shown_while(f"{ROOT}/ghost/forecast", [t >= f for t in range(T)])
            if f > 0:
                legend.append((f"other arm as seen (steps 0..{f - 1})", hex_color(COLORS["ghost_spheres"])))
            legend.append((f"other arm, forecast (steps {f}..{T - 1})", hex_color(COLORS["ghost_forecast"])))
    if sphere_mode in ("robot", "both"):
        sphere_set(f"{ROOT}/robot_spheres", view.robot_sphere_trajectory, COLORS["robot_spheres"], OPACITY["robot_spheres"])
        legend.append(("Panda spheres", hex_color(COLORS["robot_spheres"])))

    # --- static scene
    if view.obstacles is not None:
        for k, s in enumerate(view.obstacles):
            path = f"{ROOT}/obstacles/s{k}"
            cmds.append(_set_object(path, _object(ids, _sphere(ids, s[3], 24), _material(ids, COLORS["obstacle"]))))
            cmds.append(_set_transform(path, _translation(s[:3])))
        legend.append(("obstacle", hex_color(COLORS["obstacle"])))
    for name, (c, size) in view.boxes.items():
        path = f"{ROOT}/boxes/{name}"
        cmds.append(_set_object(path, _object(ids, _box(ids, size), _material(ids, COLORS["bar"]))))
        cmds.append(_set_transform(path, _translation(c)))
    for name, area in view.areas.items():
        color = COLORS.get(f"area_{name}", COLORS["area"])
        path = f"{ROOT}/areas/{name}"
        size = [area[1] - area[0], area[3] - area[2], 0.002]
        cmds.append(_set_object(path, _object(ids, _box(ids, size), _material(ids, color, opacity=OPACITY["area"]))))
        cmds.append(_set_transform(path, _translation([(area[0] + area[1]) / 2, (area[2] + area[3]) / 2, 0.001])))
        legend.append((f"{name} area", hex_color(color)))

    # --- end-effector paths
    kinds = [k for k in (opts.paths if opts.paths is not None else PATH_KINDS) if k in view.paths]
    for kind in kinds:
        color = COLORS[kind]
        for n, (seg, first, last) in enumerate(view.segment_windows(kind)):
            path = f"{ROOT}/paths/{kind}/{n}"
            tube = _tube(seg.points, opts.path_radius)
            if tube is not None:
                cmds.append(_set_object(f"{path}/tube", _object(ids, _buffer_mesh(ids, *tube), _material(ids, color))))
            knots = _object(ids, _points_geometry(ids, seg.points),
                            _material(ids, color, kind="PointsMaterial", size=opts.path_radius * 3.5, sizeAttenuation=True),
                            obj_type="Points")
            cmds.append(_set_object(f"{path}/knots", knots))
            if first > 0 or last < T:
                flags = [first <= t < last for t in range(T)]
                cmds.append(_set_property(path, "visible", flags[0]))
                clip(path, [_bool_track("visible", flags)])
        legend.append((kind.replace("_", " "), hex_color(color)))

    # --- targets
    targets, target_steps = view.targets, view.target_steps
    if opts.targets and targets is not None:
        assert target_steps is not None  # EpisodeView sets them with the targets
        L, w = 0.1, 0.006
        for p, pose in enumerate(targets):
            path = f"{ROOT}/targets/{p}"
            for axis, cname in enumerate(("target_x", "target_y", "target_z")):
                size = [w, w, w]
                size[axis] = L
                shift = np.zeros(3)
                shift[axis] = L / 2
                cmds.append(_set_object(f"{path}/{'xyz'[axis]}", _object(ids, _box(ids, size), _material(ids, COLORS[cname]),
                                                                      matrix=_translation(shift))))
            cmds.append(_set_transform(path, transform_from_pose(pose)))
        active = np.full(T, -1)
        for p, s in enumerate(target_steps):
            active[min(int(s), T):] = p
        path = f"{ROOT}/targets/active"
        cmds.append(_set_object(path, _object(ids, _sphere(ids, 0.03), _material(ids, COLORS["active_target"],
                                                                                opacity=OPACITY["active_target"]))))
        pos = np.array([targets[max(a, 0), :3] for a in active])
        cmds.append(_set_transform(path, _translation(pos[0])))
        cmds.append(_set_property(path, "visible", bool(active[0] >= 0)))
        clip(path, [_vec_track("position", pos, discrete=True), _bool_track("visible", active >= 0)])
        legend.append(("target frames (x, y, z)", "#ff3030"))

    # --- collisions
    coll = view.collisions
    n_coll = sum(len(c) for c in coll)
    if opts.collisions and n_coll:
        others: dict[str, np.ndarray] = {}  # what a collision's ``other`` names (T, N, 4)
        if view.ghost_spheres is not None:
            others["ghost"] = view.ghost_spheres
        if view.obstacles is not None:
            others["obstacle"] = np.broadcast_to(view.obstacles, (T,) + view.obstacles.shape)
        R = view.robot_sphere_trajectory
        red = lambda: _material(ids, COLORS["collision"], opacity=OPACITY["collision"])  # noqa: E731

        def highlight(path: str, S: np.ndarray, flags: np.ndarray):
            cmds.append(_set_object(path, _object(ids, _sphere(ids, S[0, 3] * 1.04), red())))
            cmds.append(_set_transform(path, _translation(S[0, :3])))
            cmds.append(_set_property(path, "visible", bool(flags[0])))
            tracks = [_bool_track("visible", flags)]
            if np.ptp(S[:, :3], axis=0).max() > 0:
                tracks.insert(0, _vec_track("position", S[:, :3]))
            clip(path, tracks)

        hit_robot: dict[int, np.ndarray] = {}
        hit_other: dict[tuple[str, int], np.ndarray] = {}
        for t, cs in enumerate(coll):
            for c in cs:
                hit_robot.setdefault(c.robot_sphere, np.zeros(T, bool))[t] = True
                hit_other.setdefault((c.other, c.other_sphere), np.zeros(T, bool))[t] = True
        for i, hits in sorted(hit_robot.items()):
            highlight(f"{ROOT}/collisions/robot/s{i}", R[:, i], hits)
        for (other, j), hits in sorted(hit_other.items()):
            highlight(f"{ROOT}/collisions/{other}/s{j}", others[other][:, j], hits)
        # bars joining the centres of each step's deepest pairs
        n_links = min(opts.max_links, max(len(c) for c in coll))
        for k in range(n_links):
            path = f"{ROOT}/collisions/links/{k}"
            pos, quat, scale = np.zeros((T, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (T, 1)), np.ones((T, 3))
            visible = np.zeros(T, bool)
            for t, cs in enumerate(coll):
                if k < len(cs):
                    c = cs[k]
                    a, b = R[t, c.robot_sphere, :3], others[c.other][t, c.other_sphere, :3]
                    d = b - a
                    length = float(np.linalg.norm(d))
                    if length > 1e-6:
                        Rm = _rotation_y_to(d / length)
                        quat[t] = matrix_to_quat(Rm)[[1, 2, 3, 0]]
                    pos[t], scale[t, 1], visible[t] = (a + b) / 2, max(length, 1e-4), True
            geom = {"uuid": ids("geom"), "type": "CylinderGeometry", "radiusTop": 0.005, "radiusBottom": 0.005,
                    "height": 1.0, "radialSegments": 8}
            cmds.append(_set_object(path, _object(ids, geom, red())))
            cmds.append(_set_property(path, "visible", bool(visible[0])))
            clip(path, [_vec_track("position", pos), _vec_track("quaternion", quat, "quaternion"),
                        _vec_track("scale", scale), _bool_track("visible", visible)])
        legend.append(("colliding sphere pairs", hex_color(COLORS["collision"])))

    # --- the animation (last, once every animated node exists)
    if T > 1:  # a one-step episode is a still: the initial transforms show it
        cmds.append({"type": "set_animation", "animations": clips,
                     "options": {"play": bool(opts.autoplay), "repetitions": float("inf") if opts.loop else 1},
                     "path": ""})

    minc = view.min_clearance
    steps = [{"phase": view.phase_name(t), "collisions": len(coll[t]),
              "clearance": None if not np.isfinite(minc[t]) else round(float(minc[t]), 4)} for t in range(T)]
    if view.step_notes is not None:
        for t, note in enumerate(view.step_notes):
            steps[t]["note"] = note
    curves = {k: [None if not np.isfinite(x) else round(float(x), 5) for x in c] for k, c in view.clearance_curves.items()}
    stats = {"n_commands": len(cmds), "n_animated_nodes": len(clips), "n_collision_pairs": n_coll,
             "colliding_steps": int(sum(1 for c in coll if c)),
             "mesh_triangles": int(sum(len(m.faces) for m in meshes))}
    return Scene(cmds, legend, steps, view.dt, fps, view.title, dict(view.info), ghost_mode, sphere_mode, T, stats,
                 list(view.notes), curves, view.clearance_margin, view.clearance_window)

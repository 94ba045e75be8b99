"""Scenes: pick and place areas, static obstacles, the ghost's placement and time offsets.

Everything here is data — frozen, validated dataclasses that :func:`dataclasses.replace`
modifies — plus seeded samplers. The actuated Panda stands at the world origin with identity
rotation; all coordinates are world coordinates in metres. See ``docs/scenes.md`` for why
every number is what it is.

Two scenes ship:

* :data:`GHOST_RECORDING_SCENE` — one Panda alone, pick area at ``y < 0``, place area mirrored
  at ``y > 0``, a static bar between them and a random sphere above the bar (thesis fig. 3.1).
* :data:`COLLISION_AVOIDANCE_SCENE` — smaller areas inside those, no static obstacles, the
  recorded ghost placed opposite (``"mirror_x"``: ``(x, y, z) -> (1 - x, y, z)``) and started
  at a random time offset (thesis fig. 3.2).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ._validate import SeedLike, as_array, check_choice, check_positive_int, check_range, rng_from
from .errors import InputError, OutOfRangeError, ShapeError
from .robot.limits import DATASHEET_LIMITS, DT, N_JOINTS, STEPS_PER_PHASE
from .robot.pose import yaw_down_quat

if TYPE_CHECKING:
    from .robot import RobotModel

__all__ = [
    "Area",
    "BoxRegion",
    "BoxObstacle",
    "SphereObstacle",
    "Scene",
    "GHOST_PLACEMENTS",
    "DEFAULT_YAW_RANGE",
    "GHOST_RECORDING_SCENE",
    "COLLISION_AVOIDANCE_SCENE",
    "SCENES",
    "get_scene",
    "sample_target",
    "sample_targets",
    "sample_episode_targets",
    "sample_static_sphere",
    "sample_ghost_offset",
    "ghost_step_index",
    "place_ghost_spheres",
    "home_ee_pose",
]

#: Placements of the recorded second robot (see :func:`hybrid_planner.robot.mesh_distance.apply_placement`).
GHOST_PLACEMENTS: tuple[str, ...] = ("mirror_x", "rotate_180")
#: Default yaw range (rad) of top-down targets: a parallel gripper is symmetric under yaw + pi.
DEFAULT_YAW_RANGE: tuple[float, float] = (-math.pi / 2, math.pi / 2)


def _finite(name: str, value) -> float:
    return check_range(name, value)


def _vec3(name: str, value) -> tuple[float, float, float]:
    a = as_array(name, value, (3,))
    return (float(a[0]), float(a[1]), float(a[2]))


def _check_interval(lo_name: str, lo: float, hi_name: str, hi: float) -> None:
    if not lo < hi:
        raise OutOfRangeError(hi_name, f"must be > {lo_name} = {lo}, got {hi}")


# ============================================================================ areas and regions
@dataclass(frozen=True)
class Area:
    """An axis-aligned rectangle of target positions at a fixed height.

    Attributes:
        x_min, x_max, y_min, y_max: bounds in the world frame, m (min < max).
        z: height of the targets (``panda_grasptarget``) above the table / robot base plane, m.
    """

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    z: float

    def __post_init__(self):
        for name in ("x_min", "x_max", "y_min", "y_max", "z"):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))
        _check_interval("x_min", self.x_min, "x_max", self.x_max)
        _check_interval("y_min", self.y_min, "y_max", self.y_max)

    def as_array(self) -> np.ndarray:
        """(4,) ``(x_min, x_max, y_min, y_max)`` m, the layout of thesis table 3.1."""
        return np.array([self.x_min, self.x_max, self.y_min, self.y_max])

    @property
    def center(self) -> np.ndarray:
        """(3,) m, the centre of the rectangle at height ``z``."""
        return np.array([(self.x_min + self.x_max) / 2, (self.y_min + self.y_max) / 2, self.z])

    def contains(self, xy: ArrayLike, tol: float = 0.0) -> np.ndarray | bool:
        """Whether points ``(..., 2)`` or ``(..., 3)`` m lie in the rectangle (closed; z ignored)."""
        p = as_array("xy", xy)
        if p.ndim < 1 or p.shape[-1] not in (2, 3):
            raise ShapeError("xy", f"expected shape (..., 2) or (..., 3) m, got {p.shape}")
        x, y = p[..., 0], p[..., 1]
        inside = (x >= self.x_min - tol) & (x <= self.x_max + tol) & (y >= self.y_min - tol) & (y <= self.y_max + tol)
        return bool(inside) if inside.ndim == 0 else inside

    def sample(self, rng: SeedLike, n: int) -> np.ndarray:
        """(n, 3) positions m, uniform in the rectangle, at height ``z``."""
        n = check_positive_int("n", n)
        g = rng_from(rng)
        xy = g.uniform([self.x_min, self.y_min], [self.x_max, self.y_max], size=(n, 2))
        return np.column_stack([xy, np.full(n, self.z)])


@dataclass(frozen=True)
class BoxRegion:
    """An axis-aligned box of positions, ``lo <= p <= hi`` (m), to sample from.

    Attributes:
        lo, hi: (3,) corners (x, y, z), m, as tuples; ``lo < hi`` on every axis.
    """

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def __post_init__(self):
        object.__setattr__(self, "lo", _vec3("lo", self.lo))
        object.__setattr__(self, "hi", _vec3("hi", self.hi))
        for k, axis in enumerate("xyz"):
            _check_interval(f"lo.{axis}", self.lo[k], f"hi.{axis}", self.hi[k])

    def contains(self, points: ArrayLike) -> np.ndarray | bool:
        """Whether points ``(..., 3)`` m lie in the box (closed)."""
        p = as_array("points", points)
        if p.ndim < 1 or p.shape[-1] != 3:
            raise ShapeError("points", f"expected shape (..., 3) m, got {p.shape}")
        inside = np.all((p >= np.array(self.lo)) & (p <= np.array(self.hi)), axis=-1)
        return bool(inside) if inside.ndim == 0 else inside

    def sample(self, rng: SeedLike, n: int) -> np.ndarray:
        """(n, 3) positions m, uniform in the box."""
        n = check_positive_int("n", n)
        return rng_from(rng).uniform(self.lo, self.hi, size=(n, 3))


# ============================================================================ obstacles
@dataclass(frozen=True)
class BoxObstacle:
    """A static axis-aligned box.

    Attributes:
        center: (3,) m, world frame.
        half_extents: (3,) m, each > 0.
        name: a label.
    """

    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    name: str = "box"

    def __post_init__(self):
        object.__setattr__(self, "center", _vec3("center", self.center))
        object.__setattr__(self, "half_extents", _vec3("half_extents", self.half_extents))
        if min(self.half_extents) <= 0:
            raise OutOfRangeError("half_extents", f"must be > 0 m on every axis, got {self.half_extents}")

    @property
    def lo(self) -> np.ndarray:
        """(3,) m, the minimum corner."""
        return np.array(self.center) - np.array(self.half_extents)

    @property
    def hi(self) -> np.ndarray:
        """(3,) m, the maximum corner."""
        return np.array(self.center) + np.array(self.half_extents)

    def corners(self) -> np.ndarray:
        """(8, 3) m, the box's corners."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        return np.array(self.center) + signs * np.array(self.half_extents)

    def contains(self, points: ArrayLike) -> np.ndarray | bool:
        """Whether points ``(..., 3)`` m lie in the box (closed)."""
        return BoxRegion(tuple(self.lo), tuple(self.hi)).contains(points)

    def grid_counts(self, radius: float) -> tuple[int, int, int]:
        """Cells per axis of :meth:`to_spheres`: the fewest whose cells fit in spheres of ``radius``.

        Starting from one cell per axis, the axis with the longest cell is split until the cell's
        half-diagonal is <= ``radius``.
        """
        r = check_range("radius", radius, 0.0, lo_open=True)
        full = 2.0 * np.array(self.half_extents)
        n = np.ones(3, dtype=int)
        while np.linalg.norm(full / n) / 2.0 > r:
            k = int(np.argmax(full / n))
            n[k] += 1
        return (int(n[0]), int(n[1]), int(n[2]))

    def to_spheres(self, radius: float) -> np.ndarray:
        """(N, 4) spheres (x, y, z, r) m whose union covers the box.

        The box is split into a grid of equal cells (:meth:`grid_counts`); one sphere of ``radius``
        sits at each cell centre. Each cell's half-diagonal is <= ``radius``, so every point of the
        box — corners included — lies in some sphere. The union sticks out of the box by less than
        ``radius`` (conservative for collision checking). Smaller radii give tighter, more spheres.
        """
        n = self.grid_counts(radius)
        axes = [self.lo[k] + (np.arange(n[k]) + 0.5) * (2.0 * self.half_extents[k] / n[k]) for k in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        return np.column_stack([grid, np.full(grid.shape[0], float(radius))])


@dataclass(frozen=True)
class SphereObstacle:
    """A static sphere: centre (x, y, z) m and radius r > 0 m."""

    x: float
    y: float
    z: float
    r: float
    name: str = "sphere"

    def __post_init__(self):
        for name in ("x", "y", "z"):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))
        object.__setattr__(self, "r", check_range("r", self.r, 0.0, lo_open=True))

    def as_array(self) -> np.ndarray:
        """(4,) ``(x, y, z, r)`` m, the layout of thesis table 3.1 (columns 278:282)."""
        return np.array([self.x, self.y, self.z, self.r])

    def to_spheres(self, radius: float | None = None) -> np.ndarray:
        """(1, 4) the sphere itself (``radius`` is ignored; same signature as :class:`BoxObstacle`)."""
        return self.as_array()[None]


# ============================================================================ scene
def _check_int_range(name: str, value) -> tuple[int, int]:
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise ShapeError(name, f"expected (min, max), got {value!r}") from None
    for v in (lo, hi):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise OutOfRangeError(name, f"expected integer steps, got {value!r}")
    if lo > hi:
        raise OutOfRangeError(name, f"min must be <= max, got {value!r}")
    return (int(lo), int(hi))


def _check_float_range(name: str, value, lo_bound: float | None = None, *, strict: bool = False) -> tuple[float, float]:
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise ShapeError(name, f"expected (min, max), got {value!r}") from None
    lo = check_range(f"{name}[0]", lo, lo_bound, lo_open=lo_bound is not None)
    hi = check_range(f"{name}[1]", hi)
    if hi < lo or (strict and hi == lo):
        raise OutOfRangeError(name, f"min must be {'<' if strict else '<='} max, got {value!r}")
    return (lo, hi)


def _default_home_q() -> tuple[float, ...]:
    from .robot import HOME_Q

    return tuple(float(v) for v in HOME_Q)


@dataclass(frozen=True)
class Scene:
    """A pick-and-place workspace for the Panda at the origin.

    Attributes:
        name: label (stored with datasets).
        pick_area, place_area: target rectangles (:class:`Area`).
        home_q: (7,) rad, where every episode starts and retract ends (:data:`~hybrid_planner.robot.HOME_Q`).
        static_obstacles: boxes and spheres present in every episode.
        sphere_region: where the random static sphere's centre is drawn (None: no random sphere).
        sphere_radius_range: (r_min, r_max) m of the random sphere.
        ghost_placement: None (no ghost) or one of :data:`GHOST_PLACEMENTS`.
        ghost_x_offset: m, the x shift of the ghost placement (thesis: 1 m).
        ghost_offset_range: (min, max) integer steps, inclusive: the ghost's delay, see :func:`ghost_step_index`.
        dt: s per trajectory step.
        steps_per_phase: steps of each of pick, place, retract.
        yaw_range: (min, max) rad of the sampled top-down target yaw.
    """

    name: str
    pick_area: Area
    place_area: Area
    home_q: tuple[float, ...] = field(default_factory=_default_home_q)
    static_obstacles: tuple = ()
    sphere_region: BoxRegion | None = None
    sphere_radius_range: tuple[float, float] = (0.05, 0.05)
    ghost_placement: str | None = None
    ghost_x_offset: float = 1.0
    ghost_offset_range: tuple[int, int] = (0, 0)
    dt: float = DT
    steps_per_phase: int = STEPS_PER_PHASE
    yaw_range: tuple[float, float] = DEFAULT_YAW_RANGE

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise InputError("name", f"expected a non-empty string, got {self.name!r}")
        for name in ("pick_area", "place_area"):
            if not isinstance(getattr(self, name), Area):
                raise InputError(name, f"expected an Area, got {type(getattr(self, name)).__name__}")
        q = as_array("home_q", self.home_q, (N_JOINTS,))
        DATASHEET_LIMITS.check_positions(q, "home_q")
        object.__setattr__(self, "home_q", tuple(float(v) for v in q))
        obstacles = tuple(self.static_obstacles)
        for k, ob in enumerate(obstacles):
            if not isinstance(ob, (BoxObstacle, SphereObstacle)):
                raise InputError(f"static_obstacles[{k}]", f"expected a BoxObstacle or SphereObstacle, got {type(ob).__name__}")
        object.__setattr__(self, "static_obstacles", obstacles)
        if self.sphere_region is not None and not isinstance(self.sphere_region, BoxRegion):
            raise InputError("sphere_region", f"expected a BoxRegion or None, got {type(self.sphere_region).__name__}")
        object.__setattr__(self, "sphere_radius_range", _check_float_range("sphere_radius_range", self.sphere_radius_range, 0.0))
        if self.ghost_placement is not None:
            check_choice("ghost_placement", self.ghost_placement, GHOST_PLACEMENTS)
        object.__setattr__(self, "ghost_x_offset", _finite("ghost_x_offset", self.ghost_x_offset))
        object.__setattr__(self, "ghost_offset_range", _check_int_range("ghost_offset_range", self.ghost_offset_range))
        object.__setattr__(self, "dt", check_range("dt", self.dt, 0.0, 10.0, lo_open=True))
        check_positive_int("steps_per_phase", self.steps_per_phase)
        object.__setattr__(self, "yaw_range", _check_float_range("yaw_range", self.yaw_range))
        lo, hi = self.yaw_range
        if lo < -math.pi or hi > math.pi:
            raise OutOfRangeError("yaw_range", f"must lie in [-pi, pi] rad, got {self.yaw_range}")

    # --------------------------------------------------------------- derived
    @property
    def n_phases(self) -> int:
        """Pick, place, retract."""
        return 3

    @property
    def n_steps_total(self) -> int:
        """Steps in one episode (102 by default)."""
        return self.n_phases * self.steps_per_phase

    @property
    def has_ghost(self) -> bool:
        return self.ghost_placement is not None

    @property
    def has_random_sphere(self) -> bool:
        return self.sphere_region is not None

    def static_obstacle_spheres(self, radius: float = 0.02) -> np.ndarray:
        """(N, 4) spheres m covering every static obstacle (boxes via :meth:`BoxObstacle.to_spheres`)."""
        parts = [ob.to_spheres(radius) for ob in self.static_obstacles]
        return np.concatenate(parts, axis=0) if parts else np.zeros((0, 4))

    def to_dict(self) -> dict:
        """JSON-ready description (stored next to datasets)."""
        def ob_dict(ob):
            if isinstance(ob, BoxObstacle):
                return {"type": "box", "name": ob.name, "center": list(ob.center), "half_extents": list(ob.half_extents)}
            return {"type": "sphere", "name": ob.name, "xyzr": ob.as_array().tolist()}

        return {
            "name": self.name,
            "pick_area": self.pick_area.as_array().tolist() + [self.pick_area.z],
            "place_area": self.place_area.as_array().tolist() + [self.place_area.z],
            "home_q": list(self.home_q),
            "static_obstacles": [ob_dict(ob) for ob in self.static_obstacles],
            "sphere_region": None if self.sphere_region is None else [list(self.sphere_region.lo), list(self.sphere_region.hi)],
            "sphere_radius_range": list(self.sphere_radius_range),
            "ghost_placement": self.ghost_placement,
            "ghost_x_offset": self.ghost_x_offset,
            "ghost_offset_range": list(self.ghost_offset_range),
            "dt": self.dt,
            "steps_per_phase": self.steps_per_phase,
            "yaw_range": list(self.yaw_range),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Scene":
        """Inverse of :meth:`to_dict`."""
        def area(v):
            if len(v) != 5:
                raise ShapeError("area", f"expected (x_min, x_max, y_min, y_max, z), got {v!r}")
            return Area(*v)

        def ob(o):
            if o.get("type") == "box":
                return BoxObstacle(o["center"], o["half_extents"], o.get("name", "box"))
            if o.get("type") == "sphere":
                return SphereObstacle(*o["xyzr"], name=o.get("name", "sphere"))
            raise InputError("static_obstacles", f"unknown obstacle type {o.get('type')!r}; valid: 'box', 'sphere'")

        region = d.get("sphere_region")
        return cls(
            name=d["name"], pick_area=area(d["pick_area"]), place_area=area(d["place_area"]),
            home_q=tuple(d["home_q"]), static_obstacles=tuple(ob(o) for o in d.get("static_obstacles", ())),
            sphere_region=None if region is None else BoxRegion(tuple(region[0]), tuple(region[1])),
            sphere_radius_range=tuple(d["sphere_radius_range"]), ghost_placement=d.get("ghost_placement"),
            ghost_x_offset=d.get("ghost_x_offset", 1.0), ghost_offset_range=tuple(d["ghost_offset_range"]),
            dt=d["dt"], steps_per_phase=d["steps_per_phase"], yaw_range=tuple(d["yaw_range"]),
        )


# ============================================================================ shipped scenes
#: Thesis fig. 3.1: one Panda, pick area (y < 0), place area mirrored (y > 0), a bar between them
#: standing on the table and a random sphere above the bar. Numbers: docs/scenes.md.
GHOST_RECORDING_SCENE = Scene(
    name="ghost_recording",
    pick_area=Area(x_min=0.25, x_max=0.50, y_min=-0.45, y_max=-0.20, z=0.15),
    place_area=Area(x_min=0.25, x_max=0.50, y_min=0.20, y_max=0.45, z=0.15),
    static_obstacles=(BoxObstacle(center=(0.375, 0.0, 0.15), half_extents=(0.16, 0.02, 0.15), name="bar"),),
    sphere_region=BoxRegion(lo=(0.40, -0.05, 0.38), hi=(0.50, 0.05, 0.46)),
    sphere_radius_range=(0.03, 0.06),
    ghost_placement=None,
)

#: Thesis fig. 3.2: smaller areas inside the recording scene's, no static obstacles, the recorded
#: ghost mirrored to stand opposite at x = 1 m and delayed by a random number of steps.
COLLISION_AVOIDANCE_SCENE = Scene(
    name="collision_avoidance",
    pick_area=Area(x_min=0.30, x_max=0.45, y_min=-0.40, y_max=-0.25, z=0.15),
    place_area=Area(x_min=0.30, x_max=0.45, y_min=0.25, y_max=0.40, z=0.15),
    ghost_placement="mirror_x",
    ghost_x_offset=1.0,
    ghost_offset_range=(-17, 17),
)

#: The shipped scenes by name.
SCENES = {s.name: s for s in (GHOST_RECORDING_SCENE, COLLISION_AVOIDANCE_SCENE)}


def get_scene(name: str) -> Scene:
    """A shipped scene by name (``"ghost_recording"`` or ``"collision_avoidance"``)."""
    return SCENES[check_choice("name", name, SCENES)]


# ============================================================================ samplers
def _yaw_bounds(yaw_range) -> tuple[float, float]:
    lo, hi = _check_float_range("yaw_range", yaw_range)
    if lo < -math.pi or hi > math.pi:
        raise OutOfRangeError("yaw_range", f"must lie in [-pi, pi] rad, got {yaw_range}")
    return lo, hi


def sample_targets(area: Area, rng: SeedLike, n: int, yaw_range: Sequence[float] = DEFAULT_YAW_RANGE) -> np.ndarray:
    """(n, 7) top-down target poses ``(x, y, z, w, i, j, k)``, uniform in ``area``, uniform yaw.

    The gripper's z axis points straight down; the yaw about world z is uniform in ``yaw_range``
    (rad). Quaternions are unit with ``w >= 0`` (:func:`~hybrid_planner.robot.pose.yaw_down_quat`).
    """
    if not isinstance(area, Area):
        raise InputError("area", f"expected an Area, got {type(area).__name__}")
    lo, hi = _yaw_bounds(yaw_range)
    g = rng_from(rng)
    xyz = area.sample(g, n)
    yaw = g.uniform(lo, hi, size=n)
    return np.column_stack([xyz, yaw_down_quat(yaw)])


def sample_target(area: Area, rng: SeedLike, yaw_range: Sequence[float] = DEFAULT_YAW_RANGE) -> np.ndarray:
    """(7,) one top-down target pose in ``area`` (see :func:`sample_targets`)."""
    return sample_targets(area, rng, 1, yaw_range)[0]


def home_ee_pose(robot: RobotModel | None = None, home_q: ArrayLike | None = None) -> np.ndarray:
    """(7,) end-effector pose at the home configuration (default :data:`~hybrid_planner.robot.HOME_Q`).

    For the Panda: ``(0.3069, 0, 0.4853)`` m, gripper pointing down, yaw 0.
    """
    from .robot import HOME_Q, load_panda

    robot = load_panda() if robot is None else robot
    return robot.ee_pose(HOME_Q if home_q is None else home_q)


def sample_episode_targets(scene: Scene, rng: SeedLike, robot: RobotModel | None = None) -> dict[str, np.ndarray]:
    """Targets of one episode: ``pick`` and ``place`` (7,) sampled in the scene's areas, and
    ``retract`` (7,), the end-effector pose at ``scene.home_q``. Pick is drawn before place."""
    g = rng_from(rng)
    pick = sample_target(scene.pick_area, g, scene.yaw_range)
    place = sample_target(scene.place_area, g, scene.yaw_range)
    return {"pick": pick, "place": place, "retract": home_ee_pose(robot, np.array(scene.home_q))}


def sample_static_sphere(scene: Scene, rng: SeedLike) -> np.ndarray:
    """(4,) ``(x, y, z, r)`` m: the random sphere, centre uniform in ``scene.sphere_region``,
    radius uniform in ``scene.sphere_radius_range``. Scenes without a region raise."""
    if scene.sphere_region is None:
        raise InputError("scene", f"scene {scene.name!r} has no random sphere (sphere_region is None)")
    g = rng_from(rng)
    c = scene.sphere_region.sample(g, 1)[0]
    r = g.uniform(*scene.sphere_radius_range)
    return np.array([c[0], c[1], c[2], r])


def sample_ghost_offset(scene: Scene, rng: SeedLike) -> int:
    """The ghost's delay in steps, uniform over the integers of ``scene.ghost_offset_range`` (inclusive)."""
    lo, hi = scene.ghost_offset_range
    return int(rng_from(rng).integers(lo, hi + 1))


def ghost_step_index(step: int | ArrayLike, offset: int, n_steps_total: int = 3 * STEPS_PER_PHASE) -> int | np.ndarray:
    """The ghost's recorded step shown at our global step ``step`` (0-based, over the whole episode).

    The ghost is delayed by ``offset`` steps (negative: it started earlier): it shows recorded step
    ``step - offset``, clamped to ``[0, n_steps_total - 1]``. Before its start it therefore holds its
    first recorded step (the home configuration), after its end its last one (back at home).

    Args:
        step: int or integer array of our global steps (>= 0).
        offset: int, the ghost's delay in steps.
        n_steps_total: recorded steps of a ghost episode (102).

    Returns:
        int, or an int array shaped like ``step``.
    """
    n = check_positive_int("n_steps_total", n_steps_total)
    if isinstance(offset, bool) or not isinstance(offset, (int, np.integer)):
        raise OutOfRangeError("offset", f"expected an integer number of steps, got {offset!r}")
    s = np.asarray(step)
    if not np.issubdtype(s.dtype, np.integer):
        raise OutOfRangeError("step", f"expected integer steps, got dtype {s.dtype}")
    if np.any(s < 0):
        raise OutOfRangeError("step", f"must be >= 0, got min {int(s.min())}")
    idx = np.clip(s - int(offset), 0, n - 1)
    return int(idx) if idx.ndim == 0 else idx


def place_ghost_spheres(scene: Scene, spheres: ArrayLike) -> np.ndarray:
    """Recorded spheres ``(..., N, 4)`` mapped to where the scene's ghost stands (radii kept).

    Uses :func:`hybrid_planner.robot.mesh_distance.apply_placement_spheres` with ``scene.ghost_placement``
    and ``scene.ghost_x_offset``; scenes without a ghost raise.
    """
    if scene.ghost_placement is None:
        raise InputError("scene", f"scene {scene.name!r} has no ghost (ghost_placement is None)")
    from .robot.mesh_distance import apply_placement_spheres

    return apply_placement_spheres(spheres, scene.ghost_placement, scene.ghost_x_offset)

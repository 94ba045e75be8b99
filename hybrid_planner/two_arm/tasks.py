"""Two-arm tasks: what each of the two real Pandas has to do, drawn from the scene areas, and checked.

Frames. Arm 0 stands at the world origin with identity rotation (the library's convention); arm 1 is
the same Panda (pybullet_data's URDF, the library's one robot model) standing at ``(d, 0, 0)`` turned
by 180 degrees about z — the ``rotate_180`` placement with ``x_offset = d`` (default 1 m):
``(x, y, z) -> (d - x, -y, z)``. The map is its own inverse, so each arm sees the other at
``rotate_180`` in its own base frame, and every task target is stored **in its arm's base frame**
(what that arm's :class:`~hybrid_planner.planner.Planner` takes).

Tasks. Each arm has its own list of phases (34 steps each, like the library's): by default pick
(the scene's pick area), place (its place area), retract (home), sampled in the arm's own frame.
Under ``rotate_180`` arm 1's pick area lies on arm 0's place side and vice versa, so the two arms
cross the middle of the table in opposite directions during their place phases. A task may also
name tasks of either arm that must be completed before it starts (``after``; a handover, say).

Checks (:func:`validate_tasks`, typed errors naming the field and the allowed range):
:class:`BasesTooCloseError` when the two Pandas at their start configurations are closer than
:data:`MIN_START_CLEARANCE_M` (sphere model) or their bases overlap; :class:`TargetOutOfReachError`
when a target lies outside the Panda's reach or its IK fails; :class:`TaskOrderError` when the
tasks cannot be ordered (a dependency cycle, or a reference to a task that does not exist).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .._validate import as_array, check_range, rng_from
from ..errors import InputError, OutOfRangeError, ShapeError
from ..robot.limits import N_JOINTS

if TYPE_CHECKING:
    from ..robot.model import RobotModel
    from ..scenes import Scene

__all__ = ["ArmTask", "TwoArmTasks", "sample_two_arm_tasks", "validate_tasks", "task_order", "BasesTooCloseError",
           "TargetOutOfReachError", "TaskOrderError", "MIN_START_CLEARANCE_M", "PANDA_REACH_M", "SHOULDER",
           "to_world", "placement_of"]

#: m: the two Pandas at their start configurations must be at least this far apart (sphere model).
MIN_START_CLEARANCE_M = 0.05
#: m: the Panda's reach from its shoulder (joint 2 axis at z = 0.333 m): 855 mm (datasheet).
PANDA_REACH_M = 0.855
#: m: the shoulder in the base frame.
SHOULDER = (0.0, 0.0, 0.333)
#: m: radius of a Panda's base footprint (link0's collision mesh, rounded up).
BASE_RADIUS_M = 0.15


class BasesTooCloseError(OutOfRangeError):
    """The two Pandas stand so close that their bases overlap or their start configurations collide."""


class TargetOutOfReachError(OutOfRangeError):
    """A task's target lies outside the Panda's reach, or no IK solution reaches it."""


class TaskOrderError(InputError):
    """The task lists cannot be ordered: a dependency cycle, or a dependency on a task that does not exist."""


@dataclass(frozen=True, eq=False)
class ArmTask:
    """One phase of one arm.

    Attributes:
        name: a label (``"pick"``, ``"place"``, ``"retract"``, ...).
        target: (7,) pose ``(x, y, z, w, i, j, k)`` in the arm's own base frame (m, unit quaternion).
        after: ``(arm, task index)`` pairs that must be completed before this task starts.
    """

    name: str
    target: np.ndarray
    after: tuple = ()

    def __post_init__(self):
        from ..robot.pose import validate_pose

        if not isinstance(self.name, str) or not self.name:
            raise InputError("name", f"expected a non-empty string, got {self.name!r}")
        object.__setattr__(self, "target", validate_pose("target", self.target).copy())
        deps = []
        for k, dep in enumerate(self.after):
            if (not isinstance(dep, (tuple, list)) or len(dep) != 2
                    or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in dep)):
                raise TaskOrderError(f"after[{k}]", f"expected an (arm, task index) pair of integers, got {dep!r}")
            deps.append((int(dep[0]), int(dep[1])))
        object.__setattr__(self, "after", tuple(deps))


@dataclass(frozen=True, eq=False)
class TwoArmTasks:
    """The tasks of one two-arm episode.

    Attributes:
        tasks: two tuples of :class:`ArmTask` (arm 0's, arm 1's), each in its arm's base frame.
        base_distance_m: m, arm 1's base stands at ``(base_distance_m, 0, 0)`` turned by 180 degrees.
        start_q: (2, 7) rad, where both arms start (default: both at :data:`~hybrid_planner.robot.HOME_Q`).
        episode_id: a label.
        seed: the seed the tasks were drawn with (None for hand-made tasks).
    """

    tasks: tuple
    base_distance_m: float = 1.0
    start_q: np.ndarray | None = None
    episode_id: int = 0
    seed: int | None = None

    def __post_init__(self):
        from ..robot import HOME_Q

        if not isinstance(self.tasks, (tuple, list)) or len(self.tasks) != 2:
            raise ShapeError("tasks", f"expected two task lists (arm 0, arm 1), got {type(self.tasks).__name__}"
                                      f"{'' if not hasattr(self.tasks, '__len__') else f' of length {len(self.tasks)}'}")
        lists = []
        for a, lst in enumerate(self.tasks):
            if not isinstance(lst, (tuple, list)) or not lst:
                raise ShapeError(f"tasks[{a}]", "expected a non-empty list of ArmTask")
            for k, t in enumerate(lst):
                if not isinstance(t, ArmTask):
                    raise InputError(f"tasks[{a}][{k}]", f"expected an ArmTask, got {type(t).__name__}")
            lists.append(tuple(lst))
        object.__setattr__(self, "tasks", tuple(lists))
        object.__setattr__(self, "base_distance_m", check_range("base_distance_m", self.base_distance_m, 0.0, 5.0))
        q = np.repeat(np.asarray(HOME_Q, float)[None], 2, axis=0) if self.start_q is None else \
            as_array("start_q", self.start_q, (2, N_JOINTS)).copy()
        from ..robot.limits import DATASHEET_LIMITS

        for a in range(2):
            DATASHEET_LIMITS.check_positions(q[a], f"start_q[{a}]")
        q.setflags(write=False)
        object.__setattr__(self, "start_q", q)

    @property
    def n_tasks(self) -> int:
        return sum(len(t) for t in self.tasks)


def placement_of(base_distance_m: float) -> np.ndarray:
    """(4, 4): arm 1's base frame in the world (``rotate_180`` shifted by ``base_distance_m``); also arm 0's
    base frame seen from arm 1 (the map is its own inverse)."""
    from ..robot.mesh_distance import placement_matrix

    return placement_matrix("rotate_180", base_distance_m)


def to_world(arm: int, points: np.ndarray, base_distance_m: float = 1.0) -> np.ndarray:
    """Points ``(..., 3)`` m in ``arm``'s base frame mapped to the world (arm 0: unchanged)."""
    from ..robot.mesh_distance import apply_placement

    P = as_array("points", points)
    return P.copy() if arm == 0 else apply_placement(P, "rotate_180", base_distance_m)


def sample_two_arm_tasks(rng: int | np.random.Generator, *, scene: Scene | None = None, base_distance_m: float = 1.0,
                         episode_id: int = 0) -> TwoArmTasks:
    """Pick, place and retract for both arms, each in its own frame from ``scene``'s areas
    (default :data:`~hybrid_planner.scenes.COLLISION_AVOIDANCE_SCENE`): arm 0's targets are drawn
    first, then arm 1's, from the one generator ``rng`` (a seed or a ``numpy.random.Generator``)."""
    from ..robot import load_panda
    from ..scenes import COLLISION_AVOIDANCE_SCENE, sample_episode_targets

    scene = COLLISION_AVOIDANCE_SCENE if scene is None else scene
    seed = int(rng) if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool) else None
    g = rng_from(rng)
    robot = load_panda()
    lists = []
    for _ in range(2):
        t = sample_episode_targets(scene, g, robot)
        lists.append(tuple(ArmTask(name, t[name]) for name in ("pick", "place", "retract")))
    return TwoArmTasks(tuple(lists), base_distance_m=base_distance_m, episode_id=episode_id, seed=seed)


def task_order(tasks: TwoArmTasks) -> list[tuple[int, int]]:
    """A deterministic order of all ``(arm, index)`` tasks that respects each arm's sequence and every
    ``after`` (Kahn's algorithm; ties: the lower index, then arm 0). Raises :class:`TaskOrderError`."""
    nodes = [(a, k) for a in range(2) for k in range(len(tasks.tasks[a]))]
    deps: dict[tuple[int, int], set[tuple[int, int]]] = {n: set() for n in nodes}
    for a, k in nodes:
        if k:
            deps[(a, k)].add((a, k - 1))
        for j, d in enumerate(tasks.tasks[a][k].after):
            if d not in deps:
                raise TaskOrderError(f"tasks[{a}][{k}].after[{j}]",
                                     f"names task {d}, which does not exist (arm 0 has {len(tasks.tasks[0])} tasks, "
                                     f"arm 1 {len(tasks.tasks[1])}; indices from 0)")
            if d == (a, k):
                raise TaskOrderError(f"tasks[{a}][{k}].after[{j}]", "a task cannot wait for itself")
            deps[(a, k)].add(d)
    order: list[tuple[int, int]] = []
    done: set[tuple[int, int]] = set()
    while len(order) < len(nodes):
        ready = sorted((n for n in nodes if n not in done and deps[n] <= done), key=lambda n: (n[1], n[0]))
        if not ready:
            left = sorted(n for n in nodes if n not in done)
            raise TaskOrderError("tasks", f"the tasks cannot be ordered: a dependency cycle among {left} "
                                          f"(each arm's tasks run in list order; 'after' adds the rest)")
        order.append(ready[0])
        done.add(ready[0])
    return order


def validate_tasks(tasks: TwoArmTasks, *, robot: RobotModel | None = None,
                   check_ik: bool = True) -> list[tuple[int, int]]:
    """Check a two-arm episode before it runs; returns :func:`task_order`.

    Raises:
        BasesTooCloseError: the bases overlap (closer than twice :data:`BASE_RADIUS_M`) or the arms at
            ``start_q`` are closer than :data:`MIN_START_CLEARANCE_M` (sphere model); field ``base_distance_m``.
        TargetOutOfReachError: a target further than :data:`PANDA_REACH_M` from its arm's shoulder, below
            the table (z < 0), or (with ``check_ik``) without an IK solution; field ``tasks[a][k].target``.
        TaskOrderError: see :func:`task_order`.
    """
    from ..robot import load_panda
    from ..robot.collision import min_clearance
    from ..robot.ik import solve_ik
    from ..robot.mesh_distance import apply_placement_spheres
    from ..robot.sphere_kinematics import sphere_positions
    from ..robot.spheres import load_sphere_model

    if not isinstance(tasks, TwoArmTasks):
        raise InputError("tasks", f"expected a TwoArmTasks, got {type(tasks).__name__}")
    robot = load_panda() if robot is None else robot
    start_q = tasks.start_q
    assert start_q is not None  # TwoArmTasks fills it in
    d = tasks.base_distance_m
    if d < 2 * BASE_RADIUS_M:
        raise BasesTooCloseError("base_distance_m", f"{d:.3f} m: the two bases overlap (need >= "
                                                    f"{2 * BASE_RADIUS_M:.2f} m, and clear start configurations)")
    model = load_sphere_model("panda")
    s0 = sphere_positions(robot, model, start_q[0], check_limits=False)
    s1 = apply_placement_spheres(sphere_positions(robot, model, start_q[1], check_limits=False), "rotate_180", d)
    clear = float(min_clearance(s0, s1))
    if clear < MIN_START_CLEARANCE_M:
        raise BasesTooCloseError("base_distance_m", f"{d:.3f} m: the arms at start_q are {clear * 100:.1f} cm apart "
                                                    f"(sphere model); need >= {MIN_START_CLEARANCE_M * 100:.0f} cm — "
                                                    f"move the bases apart (about >= 0.70 m at HOME_Q)")
    shoulder = np.asarray(SHOULDER)
    for a in range(2):
        for k, t in enumerate(tasks.tasks[a]):
            name = f"tasks[{a}][{k}].target"
            r = float(np.linalg.norm(t.target[:3] - shoulder))
            if r > PANDA_REACH_M:
                raise TargetOutOfReachError(name, f"{r:.3f} m from arm {a}'s shoulder {SHOULDER} (its base frame); "
                                                  f"the Panda reaches <= {PANDA_REACH_M} m")
            if t.target[2] < 0.0:
                raise TargetOutOfReachError(name, f"z = {t.target[2]:.3f} m is below the table (allowed z >= 0)")
            if check_ik:
                ik = solve_ik(t.target, seed_q=start_q[a], robot=robot, seed=0)
                if not ik.success:
                    raise TargetOutOfReachError(name, f"no IK solution ({ik.status}: {ik.message}; position error "
                                                      f"{ik.pos_error_m * 100:.1f} cm, angle "
                                                      f"{math.degrees(ik.ang_error_rad):.1f} deg)")
    return task_order(tasks)


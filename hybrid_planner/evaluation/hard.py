"""The hard benchmark: place phases whose straight joint path is blocked and whose detours fall
into two or more classes (issue 14, item 4).

Each :class:`HardProblem` is one place phase from rest: the arm starts at a pick configuration
(IK of a target in the collision-avoidance scene's pick area) and must reach a place target (its
place area, across y = 0). Three families of obstacles stand across the straight path:

* ``"ghost"``: the second Panda (``mirror_x``, 1 m away) **parked** with its hand in the crossing
  region (hand at x ∈ [0.38, 0.52], |y| <= 0.05, z ∈ [0.12, 0.28] m, pointing down);
* ``"bar"``: the thesis's bar (:data:`hybrid_planner.scenes.GHOST_RECORDING_SCENE`'s, x ∈ [0.215,
  0.535], |y| <= 0.02, z ∈ [0, 0.30] m) as :data:`BAR_RADIUS_M` spheres, the ghost parked at home;
* ``"gap"``: the bar and the ghost parked with its hand above it (x ∈ [0.30, 0.46], z ∈ [0.44, 0.52]
  m): the passage over the bar narrows to a gap.

Every problem is **verified** when it is generated:

1. the start and the straight path's goal (the IK the ``linear`` policy uses: seeded at the start,
   restart seed 0, obstacles ignored) are clear of the obstacles by the certificate's margin;
2. the straight joint path between them (what ``LinearInterpolationPolicy`` proposes; minimum-jerk
   timing does not change the path) **penetrates** the obstacles (least sphere clearance < 0 at
   :data:`CHECK_SAMPLES` joint-linear samples);
3. **witness detours in >= 2 classes**: for via poses on the plane y = 0 (a grid of hand positions,
   pointing down), collision-aware IK gives a via configuration; the two joint-linear segments
   start → via → goal are checked at :data:`CHECK_SAMPLES` samples each, clear by the margin. A clear
   witness is labelled by where its hand crosses y = 0 relative to the obstacle spheres in the slab
   around that plane (:func:`crossing_class`): ``"over"`` / ``"under"`` them, ``"inner"`` (between
   them and our base) / ``"outer"`` (beyond their far end), or ``"through"`` (between two of them:
   the gap). Different labels pass the blocking obstacles on different sides, so they are different
   homotopy classes of the hand's path in the punctured crossing plane (a witness-based label, not a
   proof for the whole arm). Candidates with fewer than two classes are rejected.

The problems are a pure function of their seeds (:data:`HARD_SPLITS`: validation and test use
disjoint seed ranges; settings may be chosen on ``validation`` only). They are shipped, small, as
``hybrid_planner/data/hard_benchmark.json`` (:func:`load_hard_problems`); ``python -m
hybrid_planner.evaluation.hard --write`` regenerates that file (about a minute), and
:func:`generate_problem` regenerates any single problem from its seed.

Units: metres, radians; poses (x, y, z, w, i, j, k).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .._validate import check_choice, check_int_in
from ..errors import FileFormatError, MissingFileError
from ..robot.limits import N_JOINTS, STEPS_PER_PHASE

if TYPE_CHECKING:
    from ..observation import Observation

__all__ = ["HardProblem", "HARD_FAMILIES", "HARD_SPLITS", "BAR_RADIUS_M", "CHECK_SAMPLES", "VIA_X", "VIA_Z",
           "HARD_DATA_PATH", "bar_spheres", "generate_problem", "generate_split", "load_hard_problems",
           "crossing_class", "point_class", "path_clearance", "straight_path", "hand_path", "FORMAT_VERSION"]

#: Obstacle families, in the order a seed cycles through them.
HARD_FAMILIES = ("ghost", "bar", "gap")
#: split -> (first seed, number of problems). Disjoint seed ranges; tune on ``validation`` only.
HARD_SPLITS = {"validation": (2_140_000, 12), "test": (2_150_000, 24)}
#: Radius of the bar's covering spheres (m): fewer spheres than the scene's 2 cm (the refinement's cost
#: grows with them); the union covers the bar and protrudes from it by less than this.
BAR_RADIUS_M = 0.03
#: Joint-linear samples per segment for the blocked / clear checks (34 steps x 4).
CHECK_SAMPLES = 4 * (STEPS_PER_PHASE - 1) + 1
#: The via grid on the plane y = 0 (hand positions, m).
VIA_X = (0.12, 0.22, 0.32, 0.42, 0.52, 0.62)
VIA_Z = (0.15, 0.30, 0.42, 0.55, 0.65)
#: The certificate's default margin (m): starts, goals and witnesses must clear the obstacles by it.
MARGIN_M = 0.01
#: The shipped problems.
HARD_DATA_PATH = Path(__file__).resolve().parent.parent / "data" / "hard_benchmark.json"
FORMAT_VERSION = "hybrid_planner/hard-benchmark/v1"
_PLACEMENT = "mirror_x"
_X_OFFSET = 1.0
_MAX_TRIES = 40  # candidates per seed before giving up (each try draws new targets / ghost pose)


@dataclass(frozen=True, eq=False)
class HardProblem:
    """One verified hard place phase.

    Attributes:
        problem_id: ``"<split>-<k>"``.
        split: ``"validation"`` or ``"test"``.
        family: one of :data:`HARD_FAMILIES`.
        seed: the seed it was generated from (:func:`generate_problem`).
        q_start: (7,) rad, where the arm starts (at rest).
        target: (7,) the place target pose.
        ghost_q: (7,) rad, the parked ghost's joints (placed ``mirror_x``, 1 m away).
        has_bar: the bar's spheres (:func:`bar_spheres`) are static obstacles.
        goal_q: (7,) rad, the straight path's goal (the linear policy's IK).
        straight_clearance_m: least clearance along the straight joint path (m, < 0: it penetrates).
        classes: the witness classes found (sorted, >= 2 of ``over, under, inner, outer, through``).
    """

    problem_id: str
    split: str
    family: str
    seed: int
    q_start: np.ndarray
    target: np.ndarray
    ghost_q: np.ndarray
    has_bar: bool
    goal_q: np.ndarray
    straight_clearance_m: float
    classes: tuple[str, ...]

    def observation(self) -> Observation:
        """The :class:`~hybrid_planner.observation.Observation` at t = 0: our joints, the target, the
        parked ghost, and its committed plan (it stays where it is: 34 + 1 rows of ``ghost_q``)."""
        from ..observation import Observation

        plan = np.repeat(self.ghost_q[None], STEPS_PER_PHASE + 1, axis=0)
        return Observation.from_state(self.q_start, self.target, self.ghost_q, placement=_PLACEMENT,
                                      x_offset=_X_OFFSET, other_plan_q=plan)

    def static_spheres(self) -> np.ndarray:
        """(K, 4) m static obstacle spheres (the bar's, or none): ``Planner(static_obstacles=...)``."""
        return bar_spheres() if self.has_bar else np.zeros((0, 4))

    def obstacles(self) -> np.ndarray:
        """(N, 4) m: the parked ghost's 61 spheres and the static spheres (constant over the phase)."""
        return np.vstack([_ghost_spheres(self.ghost_q), self.static_spheres()])

    def to_dict(self) -> dict:
        return {"problem_id": self.problem_id, "split": self.split, "family": self.family, "seed": int(self.seed),
                "q_start": self.q_start.tolist(), "target": self.target.tolist(), "ghost_q": self.ghost_q.tolist(),
                "has_bar": bool(self.has_bar), "goal_q": self.goal_q.tolist(),
                "straight_clearance_m": float(self.straight_clearance_m), "classes": list(self.classes)}

    @classmethod
    def from_dict(cls, d: dict) -> "HardProblem":
        def vec(key, n):
            v = np.asarray(d[key], dtype=float)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{key} must be {n} finite numbers")
            v.setflags(write=False)
            return v

        return cls(str(d["problem_id"]), str(d["split"]), str(d["family"]), int(d["seed"]), vec("q_start", N_JOINTS),
                   vec("target", 7), vec("ghost_q", N_JOINTS), bool(d["has_bar"]), vec("goal_q", N_JOINTS),
                   float(d["straight_clearance_m"]), tuple(str(c) for c in d["classes"]))


# ---------------------------------------------------------------------------- geometry helpers
@lru_cache(maxsize=1)
def _robot():
    from ..robot import load_panda

    return load_panda()


@lru_cache(maxsize=1)
def _checker():
    from ..config_check import ConfigurationChecker

    return ConfigurationChecker()


@lru_cache(maxsize=1)
def bar_spheres() -> np.ndarray:
    """(K, 4) m: the recording scene's bar covered by :data:`BAR_RADIUS_M` spheres (read-only)."""
    from ..scenes import GHOST_RECORDING_SCENE

    s = np.asarray(GHOST_RECORDING_SCENE.static_obstacle_spheres(BAR_RADIUS_M), dtype=float)
    s.setflags(write=False)
    return s


def _ghost_spheres(ghost_q: np.ndarray) -> np.ndarray:
    """(61, 4) m world spheres of the ghost at ``ghost_q`` (placed ``mirror_x``, 1 m)."""
    from ..robot.mesh_distance import placement_matrix
    from ..robot.sphere_kinematics import sphere_positions
    from ..robot.spheres import load_sphere_model

    g = sphere_positions(_robot(), load_sphere_model("panda"), np.asarray(ghost_q)[None], check_limits=False)[0]
    M = placement_matrix(_PLACEMENT, _X_OFFSET)
    g[:, :3] = g[:, :3] @ M[:3, :3].T + M[:3, 3]
    return g


def straight_path(q_a: np.ndarray, q_b: np.ndarray, samples: int = CHECK_SAMPLES) -> np.ndarray:
    """(samples, 7) rad, the joint-linear path from ``q_a`` to ``q_b`` (both ends included)."""
    w = np.linspace(0.0, 1.0, samples)[:, None]
    return (1.0 - w) * q_a + w * q_b


def path_clearance(q: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """(M,) m: least sphere clearance of the arm at each of ``q (M, 7)`` against ``obstacles (N, 4)``."""
    return np.asarray(_checker().min_clearance(np.ascontiguousarray(q), np.ascontiguousarray(obstacles),
                                               check_limits=False))


def hand_path(q: np.ndarray) -> np.ndarray:
    """(M, 3) m, the end effector's positions along ``q (M, 7)``."""
    return _robot().ee_pose(q, check_limits=False)[:, :3]


def crossing_class(q: np.ndarray, obstacles: np.ndarray, slab_m: float = 0.05) -> str | None:
    """Where the hand of the path ``q (M, 7)`` first crosses y = 0 (from y < 0 to y >= 0), relative to
    the obstacle spheres ``(N, 4)`` m that reach into the slab |y| <= ``slab_m`` (the blockers).

    Returns:
        ``"inner"`` / ``"outer"`` when no blocker's x-extent holds the crossing's x and it is nearer to /
        farther from our base than all of them; else ``"over"`` / ``"under"`` when the crossing is above
        / below every blocker whose x-extent holds it, ``"through"`` when between two of them; None when
        the hand never crosses y = 0 or nothing is in the slab.
    """
    p = hand_path(q)
    neg = p[:, 1] < 0
    idx = np.flatnonzero(neg[:-1] & ~neg[1:])
    ob = np.asarray(obstacles, dtype=float).reshape(-1, 4)
    ob = ob[np.abs(ob[:, 1]) - ob[:, 3] <= slab_m]
    if idx.size == 0 or ob.shape[0] == 0:
        return None
    i = int(idx[0])
    a = p[i, 1] / (p[i, 1] - p[i + 1, 1])
    c = (1 - a) * p[i] + a * p[i + 1]
    return point_class(float(c[0]), float(c[2]), ob, slab_m)


def point_class(x: float, z: float, obstacles: np.ndarray, slab_m: float = 0.05) -> str | None:
    """The class (see :func:`crossing_class`) of a crossing of y = 0 at ``(x, z)`` m past the obstacle
    spheres ``(N, 4)`` m that reach into the slab |y| <= ``slab_m``; None when none does."""
    ob = np.asarray(obstacles, dtype=float).reshape(-1, 4)
    ob = ob[np.abs(ob[:, 1]) - ob[:, 3] <= slab_m]
    if ob.shape[0] == 0:
        return None
    covers = ob[np.abs(ob[:, 0] - x) <= ob[:, 3]]
    if covers.shape[0] == 0:
        return "inner" if x < float((ob[:, 0] - ob[:, 3]).min()) else (
            "outer" if x > float((ob[:, 0] + ob[:, 3]).max()) else "through")
    if z > float((covers[:, 2] + covers[:, 3]).max()):
        return "over"
    if z < float((covers[:, 2] - covers[:, 3]).min()):
        return "under"
    return "through"


# ---------------------------------------------------------------------------- generation
def _ghost_pose(family: str, rng: np.random.Generator) -> np.ndarray:
    """(7,) the parked ghost's hand pose in its own (recorded) frame for ``family``."""
    from ..robot.pose import yaw_down_quat

    if family == "ghost":
        x, y, z = rng.uniform(0.38, 0.52), rng.uniform(-0.05, 0.05), rng.uniform(0.12, 0.28)
    else:  # gap: the hand above the bar
        x, y, z = rng.uniform(0.30, 0.46), rng.uniform(-0.03, 0.03), rng.uniform(0.44, 0.52)
    # mirror_x maps recorded (x, y, z) to world (1 - x, y, z)
    return np.concatenate([[_X_OFFSET - x, y, z], yaw_down_quat(rng.uniform(-np.pi / 2, np.pi / 2))])


def _witness(q_start, q_goal, p_start, p_goal, via_pose, obstacles, seed: int) -> np.ndarray | None:
    """A detour through ``via_pose`` (7,): start -> lifted start -> via -> lifted goal -> goal, each leg
    joint-linear (:data:`CHECK_SAMPLES` samples), the lifted poses the start's and the goal's hand
    (positions ``p_start``, ``p_goal`` (3,) m) raised to the via's height; every waypoint by
    collision-aware IK seeded at the previous one. Returns the path (M, 7) rad when it clears the
    obstacles by :data:`MARGIN_M` at every sample, else None."""
    from ..robot.ik import IKConfig, solve_ik

    cfg = IKConfig(max_restarts=4)
    z = via_pose[2]
    poses = []
    if z > p_start[2] + 0.02:
        poses.append(np.concatenate([[p_start[0], p_start[1], z], via_pose[3:]]))
    poses.append(via_pose)
    if z > p_goal[2] + 0.02:
        poses.append(np.concatenate([[p_goal[0], p_goal[1], z], via_pose[3:]]))
    way = [q_start]
    for pose in poses:
        ik = solve_ik(pose, seed_q=way[-1], robot=_robot(), obstacle_spheres=obstacles, seed=seed, config=cfg)
        if not ik.success:
            return None
        way.append(ik.q)
    way.append(q_goal)
    path = np.vstack([way[0][None]] + [straight_path(a, b)[1:] for a, b in zip(way[:-1], way[1:])])
    if path_clearance(path, obstacles).min() < MARGIN_M:
        return None
    return path


def _try(family: str, rng: np.random.Generator, seed: int):
    """One candidate: (q_start, target, ghost_q, goal_q, straight clearance, classes), or None if rejected."""
    from ..robot.ik import solve_ik
    from ..robot.model import HOME_Q
    from ..robot.pose import yaw_down_quat
    from ..scenes import COLLISION_AVOIDANCE_SCENE, sample_target

    scene = COLLISION_AVOIDANCE_SCENE
    pick = sample_target(scene.pick_area, rng)
    target = sample_target(scene.place_area, rng)
    robot = _robot()
    if family in ("ghost", "gap"):
        gik = solve_ik(_ghost_pose(family, rng), seed_q=HOME_Q, robot=robot, seed=seed)
        if not gik.success:
            return None
        ghost_q = gik.q
    else:
        ghost_q = np.array(HOME_Q, dtype=float)
    obstacles = _ghost_spheres(ghost_q)
    if family in ("bar", "gap"):
        obstacles = np.vstack([obstacles, bar_spheres()])
    start = solve_ik(pick, seed_q=HOME_Q, robot=robot, obstacle_spheres=obstacles, seed=seed)
    if not start.success:
        return None
    goal = solve_ik(target, seed_q=start.q, robot=robot, seed=0)  # what LinearInterpolationPolicy solves
    if not goal.success:
        return None
    ends = path_clearance(np.vstack([start.q, goal.q]), obstacles)
    if ends.min() < MARGIN_M:
        return None
    straight = straight_path(start.q, goal.q)
    d_straight = float(path_clearance(straight, obstacles).min())
    if d_straight >= 0.0:
        return None
    quat = yaw_down_quat(0.5 * (_yaw(pick) + _yaw(target)))
    found: dict[str, bool] = {}
    for z in VIA_Z:
        for x in VIA_X:
            via = np.concatenate([[x, 0.0, z], quat])
            if point_class(x, z, obstacles) in found:
                continue  # a witness of this class is known already
            path = _witness(start.q, goal.q, pick[:3], target[:3], via, obstacles, seed)
            if path is None:
                continue
            label = crossing_class(path, obstacles)
            if label is not None:
                found[label] = True
    classes = tuple(sorted(found))
    if len(classes) < 2:
        return None
    return start.q, target, ghost_q, goal.q, d_straight, classes


def _yaw(pose: np.ndarray) -> float:
    """The yaw (rad, in [-pi/2, pi/2)) of a top-down pose: yaw_down_quat(yaw) is (0, cos(yaw/2), sin(yaw/2), 0)
    up to sign, and the gripper is symmetric under yaw + pi."""
    y = 2.0 * math.atan2(pose[5], pose[4])
    return (y + math.pi / 2) % math.pi - math.pi / 2


def generate_problem(split: str, k: int) -> HardProblem:
    """Problem ``k`` of ``split`` (:data:`HARD_SPLITS`), regenerated from its seed (first seed + k).

    The family cycles with ``k`` (:data:`HARD_FAMILIES`); a seeded generator draws candidates (pick
    and place targets, the ghost's parking pose) until one passes every check of the module docstring.

    Raises:
        UnknownNameError: unknown split.  OutOfRangeError: ``k`` outside the split.
        RuntimeError: no candidate passed within the tries (does not happen for the shipped seeds).
    """
    check_choice("split", split, tuple(HARD_SPLITS))
    first, n = HARD_SPLITS[split]
    k = check_int_in("k", k, 0, n - 1)
    family = HARD_FAMILIES[k % len(HARD_FAMILIES)]
    seed = first + k
    rng = np.random.default_rng(seed)
    for _ in range(_MAX_TRIES):
        got = _try(family, rng, seed)
        if got is None:
            continue
        q_start, target, ghost_q, goal_q, d, classes = got
        return HardProblem(f"{split}-{k}", split, family, seed, _ro(q_start), _ro(target), _ro(ghost_q),
                           family in ("bar", "gap"), _ro(goal_q), d, classes)
    raise RuntimeError(f"no verified {family} problem from seed {seed} within {_MAX_TRIES} candidates")


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


def generate_split(split: str, progress: bool = False) -> list[HardProblem]:
    """Every problem of ``split``, regenerated (see :func:`generate_problem`)."""
    import sys

    check_choice("split", split, tuple(HARD_SPLITS))
    out = []
    for k in range(HARD_SPLITS[split][1]):
        out.append(generate_problem(split, k))
        if progress:
            print(f"  {split} {k + 1}/{HARD_SPLITS[split][1]}: {out[-1].family} {out[-1].classes}", file=sys.stderr)
    return out


def load_hard_problems(split: str = "test", path: str | os.PathLike | None = None) -> list[HardProblem]:
    """The shipped problems of ``split`` (``"validation"``, ``"test"`` or ``"all"``) from
    :data:`HARD_DATA_PATH` (or ``path``).

    Raises:
        UnknownNameError: unknown split.  MissingFileError: no such file.
        FileFormatError: not a hard-benchmark file of :data:`FORMAT_VERSION`, or a damaged entry.
    """
    check_choice("split", split, tuple(HARD_SPLITS) + ("all",))
    p = Path(HARD_DATA_PATH if path is None else path)
    if not p.is_file():
        raise MissingFileError("path", p, "no hard-benchmark file (python -m hybrid_planner.evaluation.hard --write)")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FileFormatError("path", p, f"not readable JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT_VERSION or not isinstance(data.get("problems"), list):
        raise FileFormatError("path", p, f"expected a {FORMAT_VERSION!r} file with a 'problems' list")
    try:
        probs = [HardProblem.from_dict(d) for d in data["problems"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise FileFormatError("path", p, f"a damaged problem entry ({exc!r})") from None
    return [pr for pr in probs if split == "all" or pr.split == split]


def write_hard_problems(path: str | os.PathLike | None = None, progress: bool = True) -> Path:
    """Regenerate every split and write the file (:data:`HARD_DATA_PATH` by default)."""
    from .._atomic import atomic_open

    probs = [p for s in HARD_SPLITS for p in generate_split(s, progress=progress)]
    data = {"format": FORMAT_VERSION, "splits": {s: list(v) for s, v in HARD_SPLITS.items()},
            "bar_radius_m": BAR_RADIUS_M, "margin_m": MARGIN_M, "check_samples": CHECK_SAMPLES,
            "problems": [p.to_dict() for p in probs]}
    out = Path(HARD_DATA_PATH if path is None else path)
    with atomic_open(out, "w") as fh:
        fh.write(json.dumps(data, indent=1) + "\n")
    return out


def _main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m hybrid_planner.evaluation.hard", description=__doc__.split("\n")[0])
    ap.add_argument("--write", action="store_true", help=f"regenerate every split and write {HARD_DATA_PATH.name}")
    ap.add_argument("--out", default=None, help="write here instead of the shipped file")
    args = ap.parse_args(argv)
    if not args.write:
        for s in HARD_SPLITS:
            probs = load_hard_problems(s)
            print(s, len(probs), [f"{p.family}:{'/'.join(p.classes)}" for p in probs])
        return 0
    print(write_hard_problems(args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())

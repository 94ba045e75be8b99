"""One refinement problem: its inputs validated, its budget, and what is known about it before any QP.

:func:`make_problem` turns the arguments of :meth:`Refiner.refine <hybrid_planner.refinement.scp.Refiner.refine>`
into a frozen :class:`Problem`: the arrays checked, the target mode, the collision horizon, the end of
the time budget, the occupied-target bound and a goal conflict. The input checks here are shared with
``certify`` and ``build_refinement_qp``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .._validate import as_array, check_cap
from ..errors import OutOfRangeError, ShapeError
from ..robot.limits import N_JOINTS
from ..robot.pose import validate_pose
from .certificate import Certificate, _target_error, certify_trajectory, target_clearance_bound
from .config import RefineConfig
from .geometry import PathEvaluation, SphereGeometry

if TYPE_CHECKING:
    from ..robot import RobotModel
    from .scp import Refiner

__all__ = ["Problem", "make_problem", "MAX_OBSTACLE_SPHERES", "check_obstacles", "check_problem", "check_deadline",
           "check_horizon", "target_mode", "unchecked_certificate"]

#: Most obstacle spheres per step that :func:`refine` / :func:`certify` accept. It bounds time and
#: memory (the path evaluation is linear in it: 5,000 spheres took 34 s per call). The planner's
#: largest use is the motion-library forecast with its terminal hold, 2 x 183 = 366 spheres, plus
#: the static obstacles; more raises :class:`~hybrid_planner.errors.CapExceededError`.
MAX_OBSTACLE_SPHERES = 2048


# ---------------------------------------------------------------------------- input validation
def check_obstacles(obstacles: ArrayLike, T: int) -> np.ndarray:
    """``obstacles`` as a contiguous (T, N, 4) float array (an (N, 4) one broadcast over the T steps)."""
    arr = as_array("obstacles", obstacles, ndim_options=(2, 3))
    if arr.shape[-1] != 4:
        raise ShapeError("obstacles", f"expected (T, N, 4) or (N, 4) spheres (x, y, z, r) m, got {arr.shape}")
    check_cap("obstacles", arr.shape[-2], "MAX_OBSTACLE_SPHERES", MAX_OBSTACLE_SPHERES, "obstacle spheres per step")
    if arr.ndim == 2:
        arr = np.broadcast_to(arr, (T,) + arr.shape)
    elif arr.shape[0] != T:
        raise ShapeError("obstacles", f"expected {T} steps like the proposal, got shape {arr.shape}")
    if arr.size and np.any(arr[..., 3] < 0):
        raise OutOfRangeError("obstacles", f"radii (column 3) must be >= 0 m, got min {arr[..., 3].min():.6g}")
    return np.ascontiguousarray(arr, dtype=float)


def _check_executed(robot: RobotModel, q_executed: ArrayLike | None, prop: np.ndarray) -> np.ndarray:
    """The executed steps as (n, 7) rad, 1 <= n <= T - 1 (default: the proposal's first row)."""
    T = prop.shape[0]
    if q_executed is None:
        return prop[:1].copy()
    qe = as_array("q_executed", q_executed, ndim_options=(1, 2))
    if qe.ndim == 1:
        qe = qe[None]
    if qe.shape[1] != N_JOINTS or not 1 <= qe.shape[0] <= T - 1:
        raise ShapeError("q_executed", f"expected (n, 7) rad with 1 <= n <= {T - 1} executed steps, got {qe.shape}")
    robot.limits.check_positions(qe, "q_executed")
    return qe


def check_problem(robot: RobotModel, proposal: ArrayLike, obstacles: ArrayLike, q_executed: ArrayLike | None,
                  target_pose: ArrayLike | None, goal_q: ArrayLike | None, *, name: str = "proposal",
                  check_position_limits: bool = True
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Validated ``(proposal (T, 7), q_executed (n, 7), obstacles (T, N, 4), target_pose (7,) | None,
    goal_q (7,) | None)``; raises :class:`~hybrid_planner.errors.InputError` subclasses."""
    prop = as_array(name, proposal, (None, N_JOINTS))
    T = prop.shape[0]
    if T < 2:
        raise ShapeError(name, f"needs at least 2 steps, got shape {prop.shape}")
    if check_position_limits:
        robot.limits.check_positions(prop, name)
    qe = _check_executed(robot, q_executed, prop)
    obs = check_obstacles(obstacles, T)
    tp = None if target_pose is None else validate_pose("target_pose", target_pose)
    gq = None
    if goal_q is not None:
        gq = as_array("goal_q", goal_q, (N_JOINTS,))
        robot.limits.check_positions(gq, "goal_q")
    return prop, qe, obs, tp, gq


def check_deadline(deadline: float) -> None:
    """Raise :class:`OutOfRangeError` unless ``deadline`` is a finite ``time.perf_counter()`` value (s)."""
    ok = not isinstance(deadline, bool) and isinstance(deadline, (int, float, np.integer, np.floating))
    try:
        ok = ok and math.isfinite(float(deadline))
    except OverflowError:  # an int too large for a float
        ok = False
    if not ok:
        raise OutOfRangeError("deadline", f"expected a finite time.perf_counter() value in seconds, got {deadline!r}")


def check_horizon(horizon: int | None, n_fixed: int, T: int) -> int | None:
    """The last step whose collisions are checked (None: the last one, ``T - 1``)."""
    if horizon is None:
        return None
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or not n_fixed <= horizon:
        raise OutOfRangeError("collision_horizon", f"expected an integer step >= {n_fixed} (the first planned step) "
                                                   f"or None, got {horizon!r}")
    return None if horizon >= T - 1 else int(horizon)


def target_mode(target_pose: ArrayLike | None, goal_q: ArrayLike | None) -> str:
    """How the target enters the QP: ``"joint"`` (a joint goal), ``"pose"``, or ``"none"``."""
    return "joint" if goal_q is not None else ("pose" if target_pose is not None else "none")


def unchecked_certificate(geometry: SphereGeometry, q: np.ndarray, obstacles: np.ndarray, n_fixed: int,
                          target_pose: np.ndarray | None, cfg: RefineConfig,
                          goal_q: np.ndarray | None) -> Certificate:
    """The certificate of ``q`` when the budget ran out before its path could be evaluated: limits,
    target and joint goal are checked as always; the collision is *not* checked, so it is neither
    collision-free nor certified (and ranks below every checked trajectory)."""
    e = np.zeros(0)
    ei = np.zeros(0, dtype=int)
    empty = PathEvaluation(e, ei, e, np.zeros((0, N_JOINTS)), np.zeros((0, geometry.n_spheres, 4)),
                           np.zeros((0, obstacles.shape[1], 4)), e, e, ei, ei, ei, e, float("nan"), float("nan"),
                           float("nan"), False, float(cfg.activation_distance_m), True)
    cert, _ = certify_trajectory(geometry, q, obstacles, n_fixed, target_pose, cfg, empty, goal_q=goal_q)
    reasons = ("collision not checked: the time budget (max_time_s or deadline) ran out before the path could "
               "be evaluated",) + tuple(r for r in cert.reasons if not r.startswith(("clearance", "proven path")))
    return replace(cert, certified=False, collision_free=False, reasons=reasons, violation=float("inf"), n_samples=0)


# ---------------------------------------------------------------------------- the problem
@dataclass(frozen=True, slots=True)
class Problem:
    """One validated refinement problem and its budget (read-only for every step of the pipeline).

    Attributes:
        proposal: (T, 7) rad, as given (validated).
        q_executed: (n_fixed, 7) rad, the executed steps held fixed (row ``n_fixed - 1`` is now).
        obstacles: (T, N, 4) world spheres (x, y, z, r) m per step.
        target_pose: (7,) the pose target, or None.  goal_q: (7,) rad, the joint goal, or None.
        target_pose_cert: the pose the certificate checks (``target_pose``, else the pose of ``goal_q``).
        mode: ``"pose"``, ``"joint"`` or ``"none"`` (:data:`~hybrid_planner.refinement.config.TARGET_MODES`).
        until: the last step whose collisions are checked (None: every step).
        t_start: the call's start (``time.perf_counter()`` s).  t_end: the end of its budget (s; inf: none).
        bound: the occupied-target bound (m; None when not computed).  blocked: ``bound < margin_m``
            (None when not computed).
        conflict: the message tail when ``goal_q`` and ``target_pose`` disagree, else None.
        settle_blocked: a provably occupied target (``blocked``) ends the search at its first safe plan
            (``RefineConfig.stop_when_blocked_safe``, or the call's override).
        x0: (T, 7) rad, the proposal with the executed prefix.
    """

    proposal: np.ndarray
    q_executed: np.ndarray
    obstacles: np.ndarray
    target_pose: np.ndarray | None
    goal_q: np.ndarray | None
    target_pose_cert: np.ndarray | None
    mode: str
    until: int | None
    t_start: float
    t_end: float
    bound: float | None
    blocked: bool | None
    conflict: str | None
    settle_blocked: bool
    x0: np.ndarray

    @property
    def T(self) -> int:
        """Steps of the phase."""
        return int(self.proposal.shape[0])

    @property
    def n_fixed(self) -> int:
        """Executed steps held fixed."""
        return int(self.q_executed.shape[0])

    @property
    def budget(self) -> bool:
        """Whether the call has a finite time budget (then the cost estimates are read)."""
        return bool(np.isfinite(self.t_end))

    @property
    def end_checked(self) -> bool:
        """Whether the collisions are checked up to the last step."""
        return self.until is None

    def in_time(self) -> bool:
        """Whether the budget's end has not been reached yet (always True without one)."""
        return time.perf_counter() < self.t_end


def _target_bound(refiner: Refiner, tp_cert: np.ndarray | None, obstacles: np.ndarray, end_checked: bool, t_end: float) -> float | None:
    """The occupied-target bound at the last step, when there is a target, the last step is checked and
    (under a budget) it likely fits; else None."""
    n_obs = obstacles.shape[1]
    budget = bool(np.isfinite(t_end))
    if tp_cert is None or not end_checked:
        return None
    if budget and not time.perf_counter() + refiner.costs("bound", n_obs) <= t_end:
        return None
    t0 = time.perf_counter()
    bound = target_clearance_bound(refiner.geometry, tp_cert, obstacles[-1], refiner.config)
    refiner.costs.note("bound", time.perf_counter() - t0, n_obs)
    return bound


def _goal_conflict(robot: RobotModel, cfg: RefineConfig, tp: np.ndarray | None,
                   gq: np.ndarray | None) -> str | None:
    """The message tail when both goals are given and the pose of ``gq`` misses ``tp``; else None."""
    if tp is None or gq is None:
        return None
    pe, ae = _target_error(robot, gq, tp)
    if not (pe > cfg.target_tol_pos_m or ae > cfg.target_tol_ang_rad):
        return None
    return (f"; goal_q and target_pose disagree: the pose of goal_q is {pe * 100:.2f} cm / "
            f"{np.degrees(ae):.2f} deg from target_pose (tolerance {cfg.target_tol_pos_m * 100:.2f} cm / "
            f"{np.degrees(cfg.target_tol_ang_rad):.2f} deg), so no plan can be certified for both; the "
            f"plan pursues goal_q")


def make_problem(refiner: Refiner, proposal: ArrayLike, obstacles: ArrayLike, q_executed: ArrayLike | None,
                 target_pose: ArrayLike | None, goal_q: ArrayLike | None, t_start: float, t_end: float,
                 horizon: int | None, settle_blocked: bool | None = None) -> Problem:
    """Validate the arguments of a refinement and compute what is known before any QP (see :class:`Problem`).
    ``settle_blocked`` None: ``RefineConfig.stop_when_blocked_safe``.

    Raises:
        InputError: as :func:`~hybrid_planner.refine.refine` documents.
    """
    cfg = refiner.config
    prop, qe, obs, tp, gq = check_problem(refiner.robot, proposal, obstacles, q_executed, target_pose, goal_q)
    until = check_horizon(horizon, qe.shape[0], prop.shape[0])  # None: collisions checked to the last step
    tp_cert = tp if tp is not None else (refiner.robot.ee_pose(gq, check_limits=False) if gq is not None else None)
    bound = _target_bound(refiner, tp_cert, obs, until is None, t_end)
    x0 = prop.copy()
    x0[:qe.shape[0]] = qe
    return Problem(proposal=prop, q_executed=qe, obstacles=obs, target_pose=tp, goal_q=gq, target_pose_cert=tp_cert,
                   mode=target_mode(tp, gq), until=until, t_start=t_start, t_end=t_end, bound=bound,
                   blocked=None if bound is None else bool(bound < cfg.margin_m),
                   conflict=_goal_conflict(refiner.robot, cfg, tp, gq),
                   settle_blocked=cfg.stop_when_blocked_safe if settle_blocked is None else bool(settle_blocked), x0=x0)

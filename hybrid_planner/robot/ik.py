"""Inverse kinematics: damped least squares (Levenberg–Marquardt) on the SE(3) log error.

One attempt iterates, from a start configuration ``q``,

    e      = log6(T_ee(q)^-1 T_target)          (6,) body-frame twist error (m, rad), E = |e|^2 / 2
    J_e    = Jlog6((T_ee^-1 T_target)^-1) J_local(q)     (6, 7), so that e(q + dq) ~ e - J_e dq
    lambda = error_damping * E + damping        (error-dependent LM damping, Sugihara 2011)
    dq     = J_e^T (J_e J_e^T + lambda I)^-1 e  +  g N (q_pref - q)
    q      <- clip(q + dq * min(1, max_step / |dq|_inf), q_min + margin, q_max - margin)

``N = I - J_e^T (J_e J_e^T + eps I)^-1 J_e`` (eps = 1e-8) is the null-space projector of the task
Jacobian, so the pull towards the preferred configuration ``q_pref`` (the seed by default)
leaves the pose unchanged to first order; its gain ``g = nullspace_gain * min(1, |p error| /
nullspace_fade)`` fades out near convergence so that it cannot hold a second-order drift.
Projection onto the joint limits is part of the algorithm (a projected Gauss–Newton step), not
clipping of user input: user configurations outside the limits raise.

The first attempt starts at the seed; when it fails (no convergence within
``max_iterations``, a stall, or a converged solution closer than ``collision_margin`` to an
obstacle sphere) the next one starts from a uniformly random configuration within the limits
drawn from the passed seed / Generator, up to ``max_restarts`` times. A target outside the
arm's reach sphere (a proven upper bound on the distance from joint 1's origin) is reported
``unreachable`` after a single attempt that returns the closest configuration found.

Frames: targets and the end-effector pose are in the world frame (the robot base), poses
``(x, y, z, w, i, j, k)``, unit quaternion, ``w >= 0``.
"""

from __future__ import annotations

import math
import threading
import time
import weakref
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike
from scipy.linalg.lapack import dposv as _dposv  # Cholesky solve of a 6x6 SPD system

from .._validate import SeedLike, as_array, check_int_in, check_positive_int, check_range, rng_from
from ..errors import OutOfRangeError, ShapeError
from .pose import transform_from_pose, validate_pose

if TYPE_CHECKING:
    from .model import RobotModel
    from .spheres import SphereModel

__all__ = [
    "IKConfig",
    "IKResult",
    "IKTrajectoryResult",
    "IK_STATUSES",
    "solve_ik",
    "solve_ik_batch",
    "solve_ik_trajectory",
    "reach_radius",
]

#: Regularisation (m^2) of J J^T in the null-space projector (keeps it finite at singularities).
_NULL_EPS = 1e-8

#: Every status an :class:`IKResult` can carry.
IK_STATUSES = ("converged", "unreachable", "max_iterations", "in_collision")


@dataclass(frozen=True)
class IKConfig:
    """Settings of :func:`solve_ik` (validated on construction).

    Attributes:
        max_iterations: LM iterations per attempt (>= 1).
        max_restarts: random restarts after the seeded attempt (>= 0).
        damping: constant part of the LM damping ``lambda = error_damping * E + damping`` (> 0).
        error_damping: weight of the error energy ``E = |e|^2 / 2`` in the damping (>= 0; Sugihara's 1).
        tolerance_pos: position tolerance, m (success needs |p - p_target| <= this).
        tolerance_ang: orientation tolerance, rad (success needs the rotation angle <= this).
        max_step: largest joint change per iteration, rad (inf-norm; the step is scaled down).
        nullspace_gain: gain (1/iteration) of the null-space pull towards the preferred configuration.
        nullspace_fade: m; the pull is scaled by ``min(1, pos_error / nullspace_fade)`` so that it
            fades out while the iteration converges (> 0).
        stall_iterations: an attempt stops early when the error has not halved in this many iterations.
        perturb_every: every this-many-th restart perturbs the best iterate so far instead of drawing a
            uniform configuration (0: never).
        perturb_std: rad, standard deviation of that perturbation.
        collision_margin: m; with obstacle spheres, a solution whose robot spheres come closer than
            this to any obstacle sphere (surface to surface) is rejected.
        limit_margin: rad kept inside the joint limits by the iteration and the restarts (>= 0).
        check_reach: report targets beyond :func:`reach_radius` as ``unreachable`` after one attempt.
    """

    max_iterations: int = 150
    max_restarts: int = 40
    damping: float = 1e-5
    error_damping: float = 0.1
    tolerance_pos: float = 1e-5
    tolerance_ang: float = 1e-4
    max_step: float = 0.4
    nullspace_gain: float = 0.2
    nullspace_fade: float = 0.01
    stall_iterations: int = 30
    perturb_every: int = 3
    perturb_std: float = 0.3
    collision_margin: float = 0.01
    limit_margin: float = 1e-4
    check_reach: bool = True

    def __post_init__(self):
        check_positive_int("max_iterations", self.max_iterations)
        check_int_in("max_restarts", self.max_restarts, 0)
        check_range("damping", self.damping, 0.0, lo_open=True)
        check_range("error_damping", self.error_damping, 0.0)
        check_range("tolerance_pos", self.tolerance_pos, 0.0, 0.1, lo_open=True)
        check_range("tolerance_ang", self.tolerance_ang, 0.0, math.pi, lo_open=True)
        check_range("max_step", self.max_step, 0.0, 2 * math.pi, lo_open=True)
        check_range("nullspace_gain", self.nullspace_gain, 0.0, 1.0)
        check_range("nullspace_fade", self.nullspace_fade, 0.0, lo_open=True)
        check_positive_int("stall_iterations", self.stall_iterations)
        check_int_in("perturb_every", self.perturb_every, 0)
        check_range("perturb_std", self.perturb_std, 0.0, lo_open=True)
        check_range("collision_margin", self.collision_margin, -1.0, 1.0)
        check_range("limit_margin", self.limit_margin, 0.0, 0.5)
        if not isinstance(self.check_reach, bool):
            raise OutOfRangeError("check_reach", f"expected a bool, got {self.check_reach!r}")


@dataclass(frozen=True)
class IKResult:
    """Outcome of :func:`solve_ik`.

    Attributes:
        q: (7,) rad, the solution — or the best configuration found when ``success`` is False
            (smallest pose error; among collision-rejected ones, the largest clearance).
        success: pose within tolerance, joints within limits, and (with obstacles) clearance >= margin.
        status: one of :data:`IK_STATUSES`.
        message: a human-readable explanation.
        pos_error_m: |p(q) - p_target|, m.
        ang_error_rad: rotation angle between the end-effector and target orientation, rad.
        iterations: LM iterations over all attempts.
        restarts: random restarts used (attempts - 1).
        time_s: wall time, s.
        min_clearance_m: smallest robot-sphere to obstacle-sphere surface distance of ``q``, m
            (None when no obstacles were given).
    """

    q: np.ndarray
    success: bool
    status: str
    message: str
    pos_error_m: float
    ang_error_rad: float
    iterations: int
    restarts: int
    time_s: float
    min_clearance_m: float | None = None


@dataclass(frozen=True)
class IKTrajectoryResult:
    """Outcome of :func:`solve_ik_trajectory` for T poses.

    Attributes:
        q: (T, 7) rad, one solution (or best configuration) per pose.
        success: (T,) bool.
        pos_error_m: (T,) m.
        ang_error_rad: (T,) rad.
        joint_step_rad: (T,) rad, inf-norm of q[t] - q[t-1] (q[-1] = q0), to spot branch jumps.
        results: the T :class:`IKResult`.
        time_s: total wall time, s.
    """

    q: np.ndarray
    success: np.ndarray
    pos_error_m: np.ndarray
    ang_error_rad: np.ndarray
    joint_step_rad: np.ndarray
    results: tuple = field(repr=False)
    time_s: float

    @property
    def all_success(self) -> bool:
        """True when every pose was reached."""
        return bool(np.all(self.success))


# ---------------------------------------------------------------------------- helpers
def reach_radius(robot: RobotModel) -> float:
    """Upper bound (m) on the distance from joint 1's origin to the end effector.

    The sum of the lengths of the joint placements after joint 1 and of the end-effector
    frame's placement (triangle inequality): a target farther away cannot be reached by any
    configuration. For the Panda with ``panda_grasptarget`` this is 1.091 m.
    """
    model = robot.model
    fid = robot.ee_frame_id
    frame = model.frames[fid]
    total = float(np.linalg.norm(frame.placement.translation))
    j = frame.parentJoint
    while j > 1:
        total += float(np.linalg.norm(model.jointPlacements[j].translation))
        j = model.parents[j]
    return total


class _RobotCache:
    """Per-thread, per-robot scratch: Pinocchio data (creating one costs ~0.5 ms) and reach bounds."""

    _local = threading.local()

    @classmethod
    def get(cls, robot) -> dict:
        store = getattr(cls._local, "store", None)
        if store is None:
            store = cls._local.store = weakref.WeakKeyDictionary()
        entry = store.get(robot)
        if entry is None or entry["model"] is not robot.model:
            entry = {"model": robot.model, "data": robot.model.createData(),
                     "reach_radius": reach_radius(robot), "reach_origin": _reach_origin(robot)}
            store[robot] = entry
        return entry


def _reach_origin(robot) -> np.ndarray:
    """World position (3,) m of joint 1's origin (the centre of the reach sphere)."""
    model = robot.model
    j = model.frames[robot.ee_frame_id].parentJoint
    while model.parents[j] > 0:
        j = model.parents[j]
    return np.array(model.jointPlacements[j].translation)


def _default_robot(robot):
    if robot is None:
        from .model import load_panda

        return load_panda()
    return robot


def _obstacle_spheres(obstacle_spheres) -> np.ndarray | None:
    if obstacle_spheres is None:
        return None
    obs = as_array("obstacle_spheres", obstacle_spheres, (None, 4))
    if np.any(obs[:, 3] < 0):
        raise OutOfRangeError("obstacle_spheres", "radii (column 3) must be >= 0 m")
    return obs if obs.shape[0] else None


class _ClearanceFn:
    """Smallest surface distance (m) between the robot's spheres at ``q`` and the obstacles."""

    def __init__(self, robot, sphere_model, obstacles: np.ndarray):
        from .collision import min_clearance
        from .sphere_kinematics import sphere_positions
        from .spheres import load_sphere_model

        self._robot = robot
        self._spheres = load_sphere_model("panda") if sphere_model is None else sphere_model
        self._positions = sphere_positions
        self._min_clearance = min_clearance
        self._obstacles = obstacles

    def __call__(self, q: np.ndarray) -> float:
        world = self._positions(self._robot, self._spheres, q)
        return float(self._min_clearance(world, self._obstacles))


@dataclass
class _Attempt:
    q: np.ndarray
    pos_err: float
    ang_err: float
    iterations: int
    converged: bool


def _lm_attempt(model, data, fid: int, oMdes: pin.SE3, q_start: np.ndarray, q_pref: np.ndarray,
                lo: np.ndarray, hi: np.ndarray, cfg: IKConfig) -> _Attempt:
    """One projected LM descent from ``q_start``; returns the best iterate.

    ``pos_err`` and ``ang_err`` of the result are exact: ``|iMd.translation| = |p - p_target|`` and
    ``|log3(R^T R_target)|`` is the rotation angle.
    """
    q = q_start.copy()
    best = _Attempt(q.copy(), math.inf, math.inf, 0, False)
    best_E = math.inf
    stall_ref_E, stall_ref_it = math.inf, 0
    tol_p, tol_a = cfg.tolerance_pos, cfg.tolerance_ang
    gain, fade = cfg.nullspace_gain, cfg.nullspace_fade
    it = 0
    for it in range(cfg.max_iterations + 1):
        pin.computeJointJacobians(model, data, q)
        oMf = pin.updateFramePlacement(model, data, fid)
        iMd = oMf.actInv(oMdes)
        err = pin.log6(iMd).vector
        t = iMd.translation
        pos_err = math.sqrt(float(t @ t))
        w = err[3:]
        ang_err = math.sqrt(float(w @ w))
        E = 0.5 * float(err @ err)
        if E < best_E:
            best_E = E
            best = _Attempt(q.copy(), pos_err, ang_err, it, False)
        if pos_err <= tol_p and ang_err <= tol_a:
            return _Attempt(q.copy(), pos_err, ang_err, it, True)
        if it == cfg.max_iterations:
            break
        if best_E < 0.25 * stall_ref_E:
            stall_ref_E, stall_ref_it = best_E, it
        elif it - stall_ref_it >= cfg.stall_iterations:
            break
        # oMf(q + dq) = oMf exp(J_local dq), so e(q + dq) ~ e - Jlog6(iMd^-1) J_local dq.
        J = pin.Jlog6(iMd.inverse()) @ pin.getFrameJacobian(model, data, fid, pin.LOCAL)
        JJt = J @ J.T
        M = JJt.copy()
        M.flat[::7] += cfg.error_damping * E + cfg.damping
        _, x, info = _dposv(M, err)
        dq = J.T @ (x if info == 0 else np.linalg.solve(M, err))
        # Null-space pull, faded out near convergence: the projection is exact only to first order,
        # so a large null-space motion would otherwise keep a second-order pose drift alive.
        g = gain * min(1.0, pos_err / fade)
        if g > 1e-6:
            z = q_pref - q
            JJt.flat[::7] += _NULL_EPS
            _, y, info = _dposv(JJt, J @ z)
            if info == 0:  # skipped at exact singularities
                dq += g * (z - J.T @ y)
        step = float(np.max(np.abs(dq)))
        if step > cfg.max_step:
            dq *= cfg.max_step / step
        q = np.minimum(np.maximum(q + dq, lo), hi)
    best.iterations = it
    return best


def _restart_start(attempt: int, q_seed: np.ndarray, best_fail: "_Attempt | None", lo: np.ndarray,
                   hi: np.ndarray, rng: np.random.Generator | None, cfg: IKConfig) -> np.ndarray:
    """Start (7,) rad of attempt ``attempt``: the seed, then random configurations within the limits.

    Every ``cfg.perturb_every``-th restart instead perturbs the best non-converged iterate so far
    (normal noise of ``cfg.perturb_std`` rad), which rescues targets near the joint limits where a
    uniform draw rarely lands in the right basin.
    """
    if attempt == 0:
        return np.clip(q_seed, lo, hi)
    assert rng is not None  # made before the first restart
    if cfg.perturb_every and best_fail is not None and attempt % cfg.perturb_every == 0:
        return np.clip(best_fail.q + rng.normal(0.0, cfg.perturb_std, size=lo.shape), lo, hi)
    return rng.uniform(lo, hi)


def _validated_seed(robot, seed_q) -> np.ndarray:
    from .model import HOME_Q

    if seed_q is None:
        return np.array(HOME_Q, dtype=np.float64)
    q = robot.check_q(seed_q, "seed_q")
    if q.shape != (robot.nq,):
        raise ShapeError("seed_q", f"expected shape ({robot.nq},) rad, got {q.shape}")
    return np.array(q, dtype=np.float64)


# ---------------------------------------------------------------------------- solve_ik's steps
@dataclass
class _Problem:
    """One :func:`solve_ik` call's validated inputs and what its attempts share (see :func:`_prepare`)."""

    cfg: IKConfig
    robot: object
    fid: int  # the frame placed
    q_seed: np.ndarray  # (7,) rad, the first attempt's start
    q_pref: np.ndarray  # (7,) rad, the null-space pull target
    clearance_fn: _ClearanceFn | None  # None without obstacle spheres
    seed: object  # the caller's seed: the restarts' Generator is made from it on the first restart
    model: object
    data: object
    lo: np.ndarray  # (7,) rad, the joint limits less cfg.limit_margin
    hi: np.ndarray
    oMdes: pin.SE3  # the target
    dist: float  # m, target position to joint 1's origin
    radius: float  # m, the reach bound (inf for another frame than the end effector)
    out_of_reach: bool
    n_attempts: int  # planned attempts: 1 when out of reach, else cfg.max_restarts + 1


@dataclass
class _Search:
    """The attempts' running state (see :func:`_search`)."""

    rng: np.random.Generator | None  # None until the first restart needs it (unless passed)
    n_attempts: int  # attempts made when the deadline stopped the search, else as planned
    best_fail: _Attempt | None = None  # smallest error among non-converged attempts
    best_coll: tuple[_Attempt, float] | None = None  # largest clearance among converged, colliding ones
    iterations: int = 0  # over all attempts
    timed_out: bool = False
    solution: tuple[_Attempt, int, float | None] | None = None  # accepted: attempt, its index, clearance


def _check_config(config) -> IKConfig:
    """``config`` or the default :class:`IKConfig`; anything else raises."""
    cfg = IKConfig() if config is None else config
    if not isinstance(cfg, IKConfig):
        raise OutOfRangeError("config", f"expected an IKConfig, got {type(cfg).__name__}")
    return cfg


def _check_seed(seed) -> None:
    """Raise the typed error naming ``seed`` for what no Generator can be made from (not made here)."""
    if not (seed is None or isinstance(seed, (int, np.integer, np.random.Generator))) or isinstance(seed, bool):
        rng_from(seed)  # raises the typed error naming ``seed``


def _check_deadline(deadline) -> None:
    """``deadline`` must be None or a finite ``time.perf_counter()`` value (s)."""
    if deadline is not None and (isinstance(deadline, bool) or not isinstance(deadline, (int, float, np.floating))
                                 or not math.isfinite(deadline)):
        raise OutOfRangeError("deadline", f"expected a finite time.perf_counter() value in seconds, got {deadline!r}")


def _prepare(target_pose, seed_q, robot, config, seed, obstacle_spheres, sphere_model, ee_frame,
             q_preferred) -> _Problem:
    """Validate :func:`solve_ik`'s inputs (config, target, seed_q, q_preferred, ee_frame,
    obstacle_spheres, seed: the first bad one raises) and set up the problem: the Pinocchio data,
    the limits less the margin, the target transform and the reach test."""
    cfg = _check_config(config)
    robot = _default_robot(robot)
    target = validate_pose("target_pose", target_pose)
    q_seed = _validated_seed(robot, seed_q)
    q_pref = q_seed if q_preferred is None else _validated_seed(robot, q_preferred).copy()
    fid = robot.ee_frame_id if ee_frame is None else robot.frame_id(ee_frame)
    obstacles = _obstacle_spheres(obstacle_spheres)
    clearance_fn = _ClearanceFn(robot, sphere_model, obstacles) if obstacles is not None else None
    _check_seed(seed)

    cache = _RobotCache.get(robot)
    model, data = robot.model, cache["data"]
    lo = robot.limits.q_min + cfg.limit_margin
    hi = robot.limits.q_max - cfg.limit_margin
    T = transform_from_pose(target)
    oMdes = pin.SE3(T[:3, :3], T[:3, 3])
    dist = float(np.linalg.norm(target[:3] - cache["reach_origin"]))
    radius = cache["reach_radius"] if fid == robot.ee_frame_id else math.inf
    out_of_reach = cfg.check_reach and dist > radius
    n_attempts = 1 if out_of_reach else cfg.max_restarts + 1
    return _Problem(cfg, robot, fid, q_seed, q_pref, clearance_fn, seed, model, data, lo, hi, oMdes,
                    dist, radius, out_of_reach, n_attempts)


def _search(p: _Problem, deadline: float | None) -> _Search:
    """Run the attempts — the seed first, then the restarts — until one is accepted (:func:`_accept`),
    all planned ones ran, or (from the second on) ``deadline`` has passed before one starts."""
    s = _Search(p.seed if isinstance(p.seed, np.random.Generator) else None, p.n_attempts)
    for attempt in range(p.n_attempts):
        if attempt and deadline is not None and time.perf_counter() >= deadline:
            s.n_attempts, s.timed_out = attempt, True
            break
        if attempt == 1 and s.rng is None:
            s.rng = rng_from(p.seed)
        q_start = _restart_start(attempt, p.q_seed, s.best_fail, p.lo, p.hi, s.rng, p.cfg)
        res = _lm_attempt(p.model, p.data, p.fid, p.oMdes, q_start, p.q_pref, p.lo, p.hi, p.cfg)
        s.iterations += res.iterations
        if _accept(p, s, res, attempt):
            break
    return s


def _accept(p: _Problem, s: _Search, res: _Attempt, attempt: int) -> bool:
    """The collision-aware acceptance of attempt ``attempt``'s result ``res``.

    A converged result with (given obstacles) clearance >= ``collision_margin`` is accepted: it is
    stored as ``s.solution`` with its clearance. A rejected one is kept when it is the best so far:
    a non-converged one as ``s.best_fail`` (smallest ``pos_err + 0.1 * ang_err``), a colliding one
    as ``s.best_coll`` (largest clearance).
    """
    if not res.converged:
        if s.best_fail is None or (res.pos_err + 0.1 * res.ang_err) < (s.best_fail.pos_err + 0.1 * s.best_fail.ang_err):
            s.best_fail = res
        return False
    clearance = p.clearance_fn(res.q) if p.clearance_fn is not None else None
    if clearance is not None and clearance < p.cfg.collision_margin:
        if s.best_coll is None or clearance > s.best_coll[1]:
            s.best_coll = (res, clearance)
        return False
    s.solution = (res, attempt, clearance)
    return True


def _result(p: _Problem, s: _Search, t0: float) -> IKResult:
    """The :class:`IKResult` of the search: the accepted solution, else the best colliding solution
    (``in_collision``), else the best failure (``unreachable`` or ``max_iterations``)."""
    if s.solution is not None:
        res, attempt, clearance = s.solution
        return IKResult(res.q, True, "converged", f"converged in {s.iterations} iterations after {attempt} restarts",
                        res.pos_err, res.ang_err, s.iterations, attempt, time.perf_counter() - t0, clearance)
    restarts = s.n_attempts - 1
    if s.best_coll is not None:
        res, clearance = s.best_coll
        status = "in_collision"
        message = (f"every solution found came closer than collision_margin={p.cfg.collision_margin} m to the "
                   f"obstacles (best clearance {clearance:.4f} m) after {restarts} restarts")
    else:
        assert s.best_fail is not None  # no solution, so at least one failed attempt
        res = s.best_fail
        clearance = p.clearance_fn(res.q) if p.clearance_fn is not None else None
        status, message = _failure_message(p, s.iterations, restarts)
    if s.timed_out:
        message += f" (stopped at the deadline after {restarts} restarts)"
    return IKResult(res.q, False, status, message, res.pos_err, res.ang_err, s.iterations, restarts,
                    time.perf_counter() - t0, clearance)


def _failure_message(p: _Problem, iterations: int, restarts: int) -> tuple[str, str]:
    """Status and message when no attempt converged: ``unreachable`` (beyond the reach bound) or
    ``max_iterations``."""
    if p.out_of_reach:
        return "unreachable", (f"target position is {p.dist:.3f} m from the arm's base joint, beyond its reach of "
                               f"{p.radius:.3f} m; returning the closest configuration found")
    return "max_iterations", (f"no solution within tolerance_pos={p.cfg.tolerance_pos} m and tolerance_ang="
                              f"{p.cfg.tolerance_ang} rad after {restarts} restarts ({iterations} iterations); "
                              f"the target may be unreachable within the joint limits")


# ---------------------------------------------------------------------------- public API
def solve_ik(target_pose: ArrayLike, *, seed_q: ArrayLike | None = None, robot: RobotModel | None = None,
             config: IKConfig | None = None, seed: SeedLike = 0, obstacle_spheres: ArrayLike | None = None,
             sphere_model: SphereModel | None = None, ee_frame: str | None = None, q_preferred: ArrayLike | None = None,
             deadline: float | None = None) -> IKResult:
    """Joint configuration that puts the end effector at ``target_pose``.

    Args:
        target_pose: (7,) ``(x, y, z, w, i, j, k)`` in the world frame, m, unit quaternion.
        seed_q: (7,) rad within the joint limits: the first attempt's start and the default preferred
            configuration (default :data:`~hybrid_planner.robot.HOME_Q`).
        robot: a :class:`~hybrid_planner.robot.RobotModel` (default :func:`~hybrid_planner.robot.load_panda`).
        config: :class:`IKConfig` (default ``IKConfig()``).
        seed: int, numpy Generator, or None for fresh entropy: randomness of the restarts (same seed,
            same result; the default 0 makes every call reproducible).
        obstacle_spheres: (N, 4) world spheres (x, y, z, r), m, or None. Solutions closer than
            ``config.collision_margin`` to them are rejected.
        sphere_model: the robot's sphere model (default ``spheres.load_sphere_model("panda")``).
        ee_frame: frame to place (default the robot's end effector, ``panda_grasptarget``).
        q_preferred: (7,) rad, the null-space pull target (default ``seed_q``).
        deadline: ``time.perf_counter()`` seconds after which no further restart starts (the first
            attempt always runs); None: no bound. The message says when it stopped the search.

    Returns:
        :class:`IKResult`. Unreachable or unsolved targets give ``success=False`` and a status; they
        never raise. Bad inputs (shape, NaN, unnormalised quaternion, seed outside limits) raise a
        :class:`~hybrid_planner.errors.InputError` naming the field.
    """
    t0 = time.perf_counter()
    p = _prepare(target_pose, seed_q, robot, config, seed, obstacle_spheres, sphere_model, ee_frame, q_preferred)
    _check_deadline(deadline)
    return _result(p, _search(p, deadline), t0)


def solve_ik_batch(target_poses: ArrayLike, *, seed_q: ArrayLike | None = None, seed: SeedLike = 0,
                   **kwargs: Any) -> list[IKResult]:
    """:func:`solve_ik` for each of ``target_poses: (N, 7)``, all from the same ``seed_q``.

    The restarts of all targets draw from one Generator made from ``seed`` (deterministic).
    ``kwargs`` are passed to :func:`solve_ik`.
    """
    targets = validate_pose("target_poses", target_poses, batch=True)
    rng = rng_from(seed)
    return [solve_ik(t, seed_q=seed_q, seed=rng, **kwargs) for t in targets]


def solve_ik_trajectory(poses: ArrayLike, q0: ArrayLike, *, seed: SeedLike = 0, **kwargs: Any) -> IKTrajectoryResult:
    """IK along a pose path, each step warm-started from the previous solution.

    Args:
        poses: (T, 7) world poses ``(x, y, z, w, i, j, k)``, unit quaternions.
        q0: (7,) rad within limits: the configuration before the first pose (seed of step 0).
        seed: randomness of restarts (one Generator for the whole path).
        kwargs: passed to :func:`solve_ik` (``robot``, ``config``, ``obstacle_spheres``, ...).
            The preferred configuration of each step is its seed (the previous solution), which keeps
            the path on one IK branch.

    Returns:
        :class:`IKTrajectoryResult`. A failed step still seeds the next one with its best configuration.
    """
    t0 = time.perf_counter()
    targets = validate_pose("poses", poses, batch=True)
    robot = _default_robot(kwargs.pop("robot", None))
    q_prev = _validated_seed(robot, q0)
    if "seed_q" in kwargs or "q_preferred" in kwargs:
        raise OutOfRangeError("kwargs", "seed_q / q_preferred are set per step by solve_ik_trajectory; pass q0")
    rng = rng_from(seed)
    q0_arr = q_prev.copy()
    results = []
    for t in range(targets.shape[0]):
        res = solve_ik(targets[t], seed_q=q_prev, robot=robot, seed=rng, **kwargs)
        results.append(res)
        q_prev = res.q
    Q = np.array([r.q for r in results]).reshape(-1, robot.nq)
    prev = np.vstack([q0_arr[None], Q[:-1]]) if len(results) else np.zeros((0, robot.nq))
    return IKTrajectoryResult(
        q=Q,
        success=np.array([r.success for r in results], dtype=bool),
        pos_error_m=np.array([r.pos_error_m for r in results]),
        ang_error_rad=np.array([r.ang_error_rad for r in results]),
        joint_step_rad=np.max(np.abs(Q - prev), axis=1) if len(results) else np.zeros(0),
        results=tuple(results),
        time_s=time.perf_counter() - t0,
    )

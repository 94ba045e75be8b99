"""The expert optimiser: collision-aware IK for the goal, then a smooth 34-step trajectory.

It stands in for cuRobo (which needs an NVIDIA GPU). For one phase it

1. solves collision-aware IK for the target pose (:func:`hybrid_planner.robot.ik.solve_ik`), against
   the obstacles as they stand at the phase's last step;
2. solves, by sequential convex programming (SCP, TrajOpt-style) with OSQP,

   .. code-block:: text

       min_q   w_acc * sum |a_t|^2 + w_jerk * sum |j_t|^2            (finite differences, dt)
       s.t.    q_0 = q_start, q_{T-1} = q_goal, at rest before and after (rest padding)
               q_min <= q_t <= q_max, |v| <= v_max, |a| <= a_max, |j| <= j_max   (PLANNING_LIMITS)
               d_{s,o}(q(tau)) >= margin      for robot sphere s, obstacle sphere o, sample tau

   where ``tau`` runs over the 34 steps and ``substeps - 1`` interpolated points between
   consecutive steps (the joints and, in ``time_indexed`` mode, the obstacles interpolated
   linearly), and ``d`` is the surface-to-surface distance of two spheres. The collision rows
   are linearised with the sphere Jacobians of :func:`hybrid_planner.robot.sphere_kinematics.sphere_jacobians`
   around the current iterate, only for pairs within ``activation_distance`` (the union of
   pairs seen along all iterates is kept, so rows never flicker), given ℓ1-penalised slacks
   so that no QP is infeasible, and a trust box on the joints shrinks when the true merit
   (cost + penalty x violation) improves less than a tenth of what the model predicted.

The cost and the limit rows are exactly linear-quadratic, so only the collision rows are
approximated; the first iterate is the collision-free optimum (the "ghost-unaware" plan).

Obstacle modes (:data:`OBSTACLE_MODES`):

* ``static_initial`` — the moving obstacles frozen where they stand at the phase's first step
  (what cuRobo did for the thesis, which then threw away trajectories that collided);
* ``time_indexed`` — the moving obstacles' recorded positions at every step (and linearly
  interpolated between steps).

Static obstacles (the ghost-recording scene's bar and sphere) are the same in both modes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from .._validate import SeedLike, as_array, check_choice, check_positive_int, check_range, rng_from
from ..errors import OutOfRangeError
from ..robot.limits import DT, N_JOINTS, PLANNING_LIMITS, STEPS_PER_PHASE, JointLimits
from ..robot.pose import pose_error, validate_pose
from ..smoothness import LimitReport, check_limits, difference_matrix
from ..solvers.base import QPSOLVERS_NAMES, resolve_qpsolvers_solver, tolerance_options

if TYPE_CHECKING:
    from ..robot.model import RobotModel
    from ..robot.spheres import SphereModel

__all__ = [
    "OBSTACLE_MODES",
    "EXPERT_STATUSES",
    "ExpertConfig",
    "ExpertResult",
    "plan_phase",
    "plan_joint_goal",
    "obstacle_schedule",
    "min_clearance_profile",
]

#: How moving obstacles enter the optimisation.
OBSTACLE_MODES = ("static_initial", "time_indexed")

#: QP solvers the SCP can use (through qpsolvers; the names of :data:`~hybrid_planner.solvers.base.QPSOLVERS_NAMES`).
QP_SOLVERS = ("auto", *QPSOLVERS_NAMES)
#: The expert's (tolerance, iteration limit) per solver, mapped to each solver's keywords by
#: :func:`~hybrid_planner.solvers.base.tolerance_options` (None: the solver's default limit); tighter
#: than the refinement's, since the datasets are made from these plans. Other solvers run at their defaults.
EXPERT_QP_TOLERANCES: dict[str, tuple[float, int | None]] = {"piqp": (1e-8, None), "clarabel": (1e-10, None),
                                                             "osqp": (1e-7, 20000)}

#: Every status an :class:`ExpertResult` can carry (``success`` is True only for ``"converged"``).
EXPERT_STATUSES = ("converged", "ik_failed", "start_in_collision", "collision", "limits", "goal_error",
                   "solver_failed")


@dataclass(frozen=True)
class ExpertConfig:
    """Settings of the expert (validated on construction).

    Attributes:
        n_steps: steps per phase (34).
        dt: step duration, s.
        limits: limits enforced (default cuRobo's :data:`~hybrid_planner.robot.limits.PLANNING_LIMITS`).
        limit_safety: the QP enforces ``limit_safety`` x the velocity/acceleration/jerk limits, so that
            solver tolerances never push a result over the true limits (checked afterwards).
        w_acc, w_jerk: weights of the summed squared acceleration (rad/s^2)^2 and jerk (rad/s^3)^2.
        margin: m, surface-to-surface clearance kept from every obstacle sphere at every sample.
        activation_distance: m, sphere pairs closer than this along an iterate get a collision row.
        max_pairs_per_sphere: at most this many nearest obstacle spheres per robot sphere and sample.
        substeps: samples per step interval for the collision rows (1: steps only; 2: also midpoints).
        check_substeps: samples per interval of the final clearance check.
        max_iterations: SCP iterations.
        trust_radius: initial trust box half-width, rad.
        min_trust_radius: the SCP gives up shrinking below this, rad.
        penalty: ℓ1 penalty per metre of collision-row violation (in the scaled cost).
        max_penalty_increases: times the penalty is multiplied by 10 when violations remain.
        tol_violation: m, the largest margin violation accepted at the samples.
        tol_step: rad, the SCP stops when the step's inf-norm falls below this (and no violation).
        goal_tol_pos, goal_tol_ang: the final end-effector pose must be within these (m, rad) of the target.
        ik_config: an :class:`~hybrid_planner.robot.ik.IKConfig` or None (default).
        ik_margin: m, the IK rejects goals closer than this to the goal-time obstacles.
        via_seeds: extra initial guesses tried when the collision-free optimum penetrates the obstacles
            by more than ``seed_violation_threshold`` (m, deepest pair): each is the smoothness optimum
            forced through a via configuration at mid-phase (``"home"`` = :data:`~hybrid_planner.robot.HOME_Q`,
            or a (7,) tuple of rad), like cuRobo's retract-configuration seed. The guess with the least
            merit starts the SCP.
        tol_cost: the SCP stops once the margin holds and an accepted step improves the merit by less
            than this fraction.
        qp_solver: one of :data:`QP_SOLVERS`; ``"auto"`` takes the first installed of PIQP, Clarabel,
            OSQP (PIQP is ~60x faster than OSQP here; measured in ``benchmarks/bench_expert.py``).
    """

    n_steps: int = STEPS_PER_PHASE
    dt: float = DT
    limits: JointLimits = PLANNING_LIMITS
    limit_safety: float = 0.98
    w_acc: float = 1.0
    w_jerk: float = 0.01
    margin: float = 0.01
    activation_distance: float = 0.05
    max_pairs_per_sphere: int = 2
    substeps: int = 2
    check_substeps: int = 4
    max_iterations: int = 25
    trust_radius: float = 0.5
    min_trust_radius: float = 1e-4
    penalty: float = 1e3
    max_penalty_increases: int = 3
    tol_violation: float = 5e-4
    tol_step: float = 1e-3
    goal_tol_pos: float = 1e-3
    goal_tol_ang: float = np.deg2rad(0.1)
    ik_config: object = None
    ik_margin: float = 0.015
    qp_solver: str = "auto"
    via_seeds: tuple = ("home",)
    seed_violation_threshold: float = 0.02
    tol_cost: float = 1e-3

    def __post_init__(self):
        check_positive_int("n_steps", self.n_steps)
        if self.n_steps < 4:
            raise OutOfRangeError("n_steps", f"must be >= 4, got {self.n_steps}")
        check_range("dt", self.dt, 0.0, 10.0, lo_open=True)
        if not isinstance(self.limits, JointLimits):
            raise OutOfRangeError("limits", f"expected a JointLimits, got {type(self.limits).__name__}")
        check_range("limit_safety", self.limit_safety, 0.5, 1.0)
        check_range("w_acc", self.w_acc, 0.0)
        check_range("w_jerk", self.w_jerk, 0.0)
        if self.w_acc + self.w_jerk <= 0:
            raise OutOfRangeError("w_acc", "w_acc + w_jerk must be > 0")
        check_range("margin", self.margin, -0.1, 0.5)
        check_range("activation_distance", self.activation_distance, 0.0, 2.0, lo_open=True)
        check_positive_int("max_pairs_per_sphere", self.max_pairs_per_sphere)
        check_positive_int("substeps", self.substeps)
        check_positive_int("check_substeps", self.check_substeps)
        check_positive_int("max_iterations", self.max_iterations)
        check_range("trust_radius", self.trust_radius, 0.0, 10.0, lo_open=True)
        check_range("min_trust_radius", self.min_trust_radius, 0.0, self.trust_radius, lo_open=True)
        check_range("penalty", self.penalty, 0.0, lo_open=True)
        if not isinstance(self.max_penalty_increases, (int, np.integer)) or self.max_penalty_increases < 0:
            raise OutOfRangeError("max_penalty_increases", f"expected an integer >= 0, got {self.max_penalty_increases!r}")
        check_range("tol_violation", self.tol_violation, 0.0, 0.1)
        check_range("tol_step", self.tol_step, 0.0, 1.0, lo_open=True)
        check_range("goal_tol_pos", self.goal_tol_pos, 0.0, 0.1, lo_open=True)
        check_range("goal_tol_ang", self.goal_tol_ang, 0.0, np.pi, lo_open=True)
        check_range("ik_margin", self.ik_margin, -0.1, 0.5)
        check_choice("qp_solver", self.qp_solver, QP_SOLVERS)
        seeds = tuple(self.via_seeds)
        for k, v in enumerate(seeds):
            if isinstance(v, str):
                check_choice(f"via_seeds[{k}]", v, ("home",))
            else:
                PLANNING_LIMITS.check_positions(as_array(f"via_seeds[{k}]", v, (N_JOINTS,)), f"via_seeds[{k}]")
        object.__setattr__(self, "via_seeds", tuple(v if isinstance(v, str) else tuple(float(x) for x in v) for v in seeds))
        check_range("seed_violation_threshold", self.seed_violation_threshold, 0.0)
        check_range("tol_cost", self.tol_cost, 0.0, 1.0)

    def to_dict(self) -> dict:
        out = {}
        for k, v in self.__dict__.items():
            if isinstance(v, JointLimits):
                v = v.to_dict()
            elif k == "ik_config":
                v = None if v is None else {kk: vv for kk, vv in v.__dict__.items()}
            out[k] = v
        return out


@dataclass(frozen=True)
class ExpertResult:
    """Outcome of :func:`plan_phase`.

    Attributes:
        q: (n_steps, 7) rad, the trajectory (the last iterate when not successful; None if IK failed).
        success: converged, collision-free against the optimiser's obstacle model (margin at the
            samples, clearance >= 0 at the check sub-steps), within ``config.limits`` at rest at both
            ends, and the final pose within the goal tolerances.
        status: one of :data:`EXPERT_STATUSES`.
        message: human-readable explanation.
        obstacle_mode: the mode used.
        q_goal: (7,) the IK goal (None when IK failed).
        iterations: SCP iterations.
        n_collision_rows: collision rows in the last QP.
        min_clearance_m: smallest surface distance to the obstacle model over the check sub-steps
            (inf without obstacles).
        goal_pos_error_m, goal_ang_error_rad: final end-effector pose against the target.
        limit_report: :class:`~hybrid_planner.smoothness.LimitReport` against ``config.limits``.
        time_ik_s, time_opt_s: wall times, s.
        ik_status: the IK's status.
    """

    q: np.ndarray | None
    success: bool
    status: str
    message: str
    obstacle_mode: str
    q_goal: np.ndarray | None
    iterations: int
    n_collision_rows: int
    min_clearance_m: float
    goal_pos_error_m: float
    goal_ang_error_rad: float
    limit_report: LimitReport | None
    time_ik_s: float
    time_opt_s: float
    ik_status: str = ""

    @property
    def time_s(self) -> float:
        return self.time_ik_s + self.time_opt_s


# ============================================================================ obstacles
def obstacle_schedule(n_steps: int, static_obstacles: ArrayLike | None = None,
                      moving_obstacles: ArrayLike | None = None, mode: str = "time_indexed") -> np.ndarray:
    """The obstacle spheres the optimiser sees at each step: (n_steps, N, 4) m.

    Args:
        static_obstacles: (N_s, 4) world spheres (x, y, z, r) or None.
        moving_obstacles: (n_steps, N_m, 4) world spheres per step (e.g. the ghost) or None.
        mode: ``"time_indexed"`` uses ``moving_obstacles[t]`` at step t; ``"static_initial"``
            uses ``moving_obstacles[0]`` at every step.
    """
    check_choice("obstacle_mode", mode, OBSTACLE_MODES)
    parts = []
    if static_obstacles is not None:
        s = as_array("static_obstacles", static_obstacles, (None, 4))
        if np.any(s[:, 3] <= 0):
            raise OutOfRangeError("static_obstacles", "every radius (column 3) must be > 0 m")
        parts.append(np.broadcast_to(s[None], (n_steps,) + s.shape))
    if moving_obstacles is not None:
        m = as_array("moving_obstacles", moving_obstacles, (n_steps, None, 4))
        if np.any(m[..., 3] <= 0):
            raise OutOfRangeError("moving_obstacles", "every radius (column 3) must be > 0 m")
        if mode == "static_initial":
            m = np.broadcast_to(m[:1], m.shape)
        parts.append(m)
    if not parts:
        return np.zeros((n_steps, 0, 4))
    return np.ascontiguousarray(np.concatenate(parts, axis=1))


def _interp(x: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sub-step samples of a per-step array x (T, ...): (samples, step index i, weight alpha) with
    sample = (1 - alpha) x_i + alpha x_{i+1}; the last step is sample alpha = 0 of index T-1."""
    T = x.shape[0]
    idx_l: list[int] = []
    al_l: list[float] = []
    for i in range(T - 1):
        for j in range(k):
            idx_l.append(i)
            al_l.append(j / k)
    idx_l.append(T - 1)
    al_l.append(0.0)
    idx, al = np.array(idx_l), np.array(al_l)
    nxt = np.minimum(idx + 1, T - 1)
    shape = (-1,) + (1,) * (x.ndim - 1)
    xs = (1 - al).reshape(shape) * x[idx] + al.reshape(shape) * x[nxt]
    return xs, idx, al


def _surface_distances(robot_spheres: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """(M, S, N) surface-to-surface distances of robot (M, S, 4) and obstacle (M, N, 4) spheres."""
    diff = robot_spheres[:, :, None, :3] - obstacles[:, None, :, :3]
    return np.linalg.norm(diff, axis=-1) - robot_spheres[:, :, None, 3] - obstacles[:, None, :, 3]


def min_clearance_profile(q: ArrayLike, obstacles: ArrayLike, *, substeps: int = 4, robot: RobotModel | None = None,
                          sphere_model: SphereModel | None = None) -> np.ndarray:
    """Smallest robot-to-obstacle surface distance at each sample of ``q: (T, 7)``.

    ``obstacles: (T, N, 4)`` are interpolated with the joints (``substeps`` samples per interval).
    Returns ((T - 1) * substeps + 1,) m (inf where there are no obstacles).
    """
    from ..robot import load_panda
    from ..robot.sphere_kinematics import sphere_positions
    from ..robot.spheres import load_sphere_model

    robot = robot or load_panda()
    sphere_model = sphere_model or load_sphere_model("panda")
    q = as_array("q", q, (None, N_JOINTS))
    obs = as_array("obstacles", obstacles, (q.shape[0], None, 4))
    qs, _, _ = _interp(q, substeps)
    if obs.shape[1] == 0:
        return np.full(qs.shape[0], np.inf)
    os_, _, _ = _interp(obs, substeps)
    rs = sphere_positions(robot, sphere_model, qs, check_limits=False)
    return _surface_distances(rs, os_).reshape(qs.shape[0], -1).min(axis=1)


# ============================================================================ the SCP
class _Problem:
    """Fixed parts of the QP for one (config, start, goal)."""

    def __init__(self, cfg: ExpertConfig, q_start: np.ndarray, q_goal: np.ndarray):
        T, n = cfg.n_steps, N_JOINTS
        self.cfg, self.T, self.n, self.nx = cfg, T, n, T * n
        dt = cfg.dt
        # differences in rad (dt = 1) keep the rows well scaled; bounds carry dt^k
        self.D = [difference_matrix(T, k, 1.0, rest_start=True, rest_end=True) for k in (1, 2, 3)]
        lim = cfg.limits
        s = cfg.limit_safety
        self.bounds = [np.tile(lim.v_max * s * dt, self.D[0].shape[0] // n),
                       np.tile(lim.a_max * s * dt**2, self.D[1].shape[0] // n),
                       np.tile(lim.j_max * s * dt**3, self.D[2].shape[0] // n)]
        # cost scaled by dt^4: w_acc |D2 q|^2 + (w_jerk / dt^2) |D3 q|^2
        D2, D3 = self.D[1], self.D[2]
        self.P = (2.0 * (cfg.w_acc * (D2.T @ D2) + (cfg.w_jerk / dt**2) * (D3.T @ D3))).tocsc()
        self.qmin = np.tile(lim.q_min, T)
        self.qmax = np.tile(lim.q_max, T)
        self.q_start, self.q_goal = q_start, q_goal
        self.A_lim = sp.vstack(self.D, format="csc")
        self.l_lim = -np.concatenate(self.bounds)
        self.u_lim = np.concatenate(self.bounds)

    def cost(self, x: np.ndarray) -> float:
        return 0.5 * float(x @ (self.P @ x))

    def var_bounds(self, x_ref: np.ndarray | None, radius: float, via: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.qmin.copy(), self.qmax.copy()
        if x_ref is not None:
            lo = np.maximum(lo, x_ref - radius)
            hi = np.minimum(hi, x_ref + radius)
        n = self.n
        lo[:n] = hi[:n] = self.q_start
        lo[-n:] = hi[-n:] = self.q_goal
        if via is not None:
            k = (self.T // 2) * n
            lo[k:k + n] = hi[k:k + n] = via
        return lo, hi


def _solve_qp(prob: _Problem, rows: sp.csc_matrix | None, rhs: np.ndarray | None, penalty: float,
              x_ref: np.ndarray | None, radius: float, x_warm: np.ndarray | None, via: np.ndarray | None = None):
    """One QP; collision rows ``rows @ x + s >= rhs`` with slack s >= 0 penalised by ``penalty``.

    Solved by an interior-point method (PIQP by default, through qpsolvers): OSQP needed
    thousands of ADMM iterations on this badly conditioned cost (third differences)."""
    import qpsolvers

    nx, n = prob.nx, prob.n
    m = 0 if rows is None else rows.shape[0]
    lo, hi = prob.var_bounds(x_ref, radius, via)
    # fixed start / goal (/ via): equality rows (interior-point solvers dislike lb == ub)
    fixed = np.r_[np.arange(n), np.arange(nx - n, nx)]
    if via is not None:
        fixed = np.r_[fixed, (prob.T // 2) * n + np.arange(n)]
    free_lo, free_hi = lo.copy(), hi.copy()
    free_lo[fixed], free_hi[fixed] = -np.inf, np.inf
    Aeq = sp.csc_matrix((np.ones(len(fixed)), (np.arange(len(fixed)), fixed)), shape=(len(fixed), nx + m))
    beq = lo[fixed]
    if m:
        assert rows is not None and rhs is not None
        P = sp.block_diag([prob.P, sp.identity(m) * 1e-8], format="csc")
        G = sp.bmat([[prob.A_lim, None], [-prob.A_lim, None], [-rows, -sp.identity(m)]], format="csc")
        h = np.concatenate([prob.u_lim, -prob.l_lim, -rhs])
        lb, ub = np.r_[free_lo, np.zeros(m)], np.r_[free_hi, np.full(m, np.inf)]
    else:
        P = prob.P
        G = sp.vstack([prob.A_lim, -prob.A_lim], format="csc")
        h = np.concatenate([prob.u_lim, -prob.l_lim])
        lb, ub = free_lo, free_hi
    qv = np.concatenate([np.zeros(nx), np.full(m, penalty)])
    problem = qpsolvers.Problem(P, qv, G, h, Aeq, beq, lb, ub)
    solver = resolve_qpsolvers_solver(prob.cfg.qp_solver)
    tol = EXPERT_QP_TOLERANCES.get(solver)
    options = {} if tol is None else tolerance_options(solver, *tol)
    try:
        sol = qpsolvers.solve_problem(problem, solver=solver, **options)
    except Exception as exc:  # a solver error is a failed iteration, never a crash
        return None, f"{solver} raised {type(exc).__name__}: {exc}"
    if not sol.found or sol.x is None or not np.all(np.isfinite(sol.x)):
        return None, f"{solver}: not found"
    return sol.x[:nx], "solved"


class _Collision:
    """Collision rows and true violations for a fixed obstacle model."""

    def __init__(self, cfg: ExpertConfig, robot, sphere_model, obstacles: np.ndarray):
        self.cfg, self.robot, self.spheres = cfg, robot, sphere_model
        self.obstacles = obstacles  # (T, N, 4)
        self.has = obstacles.shape[1] > 0
        if self.has:
            self.obs_s, self.idx, self.alpha = _interp(obstacles, cfg.substeps)
        self.pairs: set = set()  # (sample, robot sphere, obstacle sphere): this and the previous iterate's
        self._prev: set = set()
        self._val: Any = None  # the last _distances_uncached result, for the iterate with bytes _key

    def _distances(self, X: np.ndarray):
        key = X.tobytes()
        if getattr(self, "_key", None) == key:
            return self._val
        self._val = self._distances_uncached(X)
        self._key = key
        return self._val

    def _distances_uncached(self, X: np.ndarray):
        from ..robot.sphere_kinematics import sphere_positions

        qs = (1 - self.alpha)[:, None] * X[self.idx] + self.alpha[:, None] * X[np.minimum(self.idx + 1, X.shape[0] - 1)]
        rs = sphere_positions(self.robot, self.spheres, qs, check_limits=False)
        return qs, rs, _surface_distances(rs, self.obs_s)

    def violation(self, X: np.ndarray) -> float:
        """Sum over all sample/pair of max(0, margin - d) (the merit's penalty term)."""
        if not self.has:
            return 0.0
        _, _, d = self._distances(X)
        return float(np.maximum(0.0, self.cfg.margin - d).sum())

    def max_penetration(self, X: np.ndarray) -> float:
        """Deepest margin violation over all samples and pairs, m (0 when clear)."""
        return self.max_violation(X)

    def max_violation(self, X: np.ndarray) -> float:
        if not self.has:
            return 0.0
        _, _, d = self._distances(X)
        return float(max(0.0, (self.cfg.margin - d).max()))

    def linearise(self, X: np.ndarray, nx: int):
        """Rows (m, nx) and rhs (m,) with rows @ x >= rhs ~ d(x) >= margin, for active pairs."""
        from ..robot.sphere_kinematics import sphere_jacobians

        if not self.has:
            return None, None
        cfg = self.cfg
        qs, rs, d = self._distances(X)
        k = min(cfg.max_pairs_per_sphere, d.shape[2])
        near = np.argpartition(d, k - 1, axis=2)[:, :, :k] if k < d.shape[2] else np.broadcast_to(
            np.arange(d.shape[2]), d.shape).copy()
        dn = np.take_along_axis(d, near, axis=2)
        sel = np.argwhere(dn < cfg.activation_distance)
        cur = {(int(m_), int(s_), int(near[m_, s_, j_])) for m_, s_, j_ in sel}
        self.pairs = cur | self._prev
        self._prev = cur
        if not self.pairs:
            return None, None
        pairs = np.array(sorted(self.pairs))
        M, S, O = pairs[:, 0], pairs[:, 1], pairs[:, 2]
        samples = np.unique(M)
        J = sphere_jacobians(self.robot, self.spheres, qs[samples], check_limits=False)  # (ms, S, 3, 7)
        pos = {int(s): i for i, s in enumerate(samples)}
        Jm = J[[pos[int(m)] for m in M], S]  # (m, 3, 7)
        diff = rs[M, S, :3] - self.obs_s[M, O, :3]
        dist = np.linalg.norm(diff, axis=1)
        nrm = diff / np.maximum(dist, 1e-9)[:, None]
        nrm[dist < 1e-9] = np.array([0.0, 0.0, 1.0])
        g = np.einsum("mi,mij->mj", nrm, Jm)  # (m, 7) d(dist)/d(q_sample)
        dval = d[M, S, O]
        n = N_JOINTS
        i0, al = self.idx[M], self.alpha[M]
        i1 = np.minimum(i0 + 1, X.shape[0] - 1)
        rr, cc, vv = [], [], []
        cols = np.arange(n)
        for r in range(len(M)):
            rr.append(np.full(n, r))
            cc.append(i0[r] * n + cols)
            vv.append((1 - al[r]) * g[r])
            if al[r] > 0:
                rr.append(np.full(n, r))
                cc.append(i1[r] * n + cols)
                vv.append(al[r] * g[r])
        rows = sp.csc_matrix((np.concatenate(vv), (np.concatenate(rr), np.concatenate(cc))), shape=(len(M), nx))
        # d(x) ~ dval + g (q_s(x) - q_s(X)) >= margin  <=>  rows x >= margin - dval + rows X
        rhs = cfg.margin - dval + rows @ X.ravel()
        return rows, rhs


def _default_models(robot: RobotModel | None, sphere_model: SphereModel | None) -> tuple[RobotModel, SphereModel]:
    from ..robot import load_panda
    from ..robot.spheres import load_sphere_model

    return robot or load_panda(), sphere_model or load_sphere_model("panda")


def plan_joint_goal(q_start: ArrayLike, q_goal: ArrayLike, obstacles: ArrayLike | None = None, *,
                    config: ExpertConfig | None = None, robot: RobotModel | None = None,
                    sphere_model: SphereModel | None = None, target_pose: ArrayLike | None = None,
                    obstacle_mode: str = "time_indexed") -> ExpertResult:
    """The trajectory part of :func:`plan_phase` for a given joint goal.

    Args:
        q_start, q_goal: (7,) rad within the joint limits.
        obstacles: (n_steps, N, 4) obstacle spheres per step as the optimiser should see them
            (see :func:`obstacle_schedule`), or None.
        target_pose: (7,) pose the goal must reach within the goal tolerances (default: FK of q_goal).
    """
    t0 = time.perf_counter()
    cfg = ExpertConfig() if config is None else config
    robot, sphere_model = _default_models(robot, sphere_model)
    q_start = robot.check_q(as_array("q_start", q_start, (N_JOINTS,)), "q_start")
    q_goal = robot.check_q(as_array("q_goal", q_goal, (N_JOINTS,)), "q_goal")
    T = cfg.n_steps
    obs = np.zeros((T, 0, 4)) if obstacles is None else as_array("obstacles", obstacles, (T, None, 4))
    prob = _Problem(cfg, q_start, q_goal)
    coll = _Collision(cfg, robot, sphere_model, obs)
    target = robot.ee_pose(q_goal) if target_pose is None else validate_pose("target_pose", target_pose)

    def finish(X, status, message, iters, nrows):
        if X is None:
            return ExpertResult(None, False, status, message, obstacle_mode, q_goal, iters, nrows, float("nan"),
                                float("nan"), float("nan"), None, 0.0, time.perf_counter() - t0)
        clear = min_clearance_profile(X, obs, substeps=cfg.check_substeps, robot=robot, sphere_model=sphere_model)
        mc = float(clear.min())
        rep = check_limits(X, cfg.limits, cfg.dt, rest_start=True, rest_end=True)
        pe, ae = pose_error(robot.ee_pose(X[-1], check_limits=False), target)
        if status == "converged":
            if coll.max_violation(X) > cfg.tol_violation or mc < 0.0:
                status, message = "collision", f"clearance {mc:.4f} m after {iters} iterations (margin {cfg.margin} m)"
            elif not rep.within:
                status, message = "limits", (f"limit ratios v {rep.ratio_v.max():.3f}, a {rep.ratio_a.max():.3f}, "
                                             f"j {rep.ratio_j.max():.3f} against {cfg.limits.name}")
            elif pe > cfg.goal_tol_pos or ae > cfg.goal_tol_ang:
                status, message = "goal_error", f"final pose error {pe * 1e3:.3f} mm, {np.rad2deg(ae):.4f} deg"
        return ExpertResult(X, status == "converged", status, message, obstacle_mode, q_goal, iters, nrows, mc,
                            float(pe), float(ae), rep, 0.0, time.perf_counter() - t0)

    # the start itself must be clear of the obstacles at step 0 (nothing can fix it)
    if coll.has:
        from ..robot.sphere_kinematics import sphere_positions
        d0 = _surface_distances(sphere_positions(robot, sphere_model, q_start[None], check_limits=False), obs[:1])
        if d0.min() < 0.0:
            return finish(None, "start_in_collision",
                          f"the start configuration penetrates an obstacle by {-d0.min():.4f} m at step 0", 0, 0)

    # iterate 0: the collision-free optimum
    x, st = _solve_qp(prob, None, None, cfg.penalty, None, 0.0, None)
    if x is None:
        return finish(None, "solver_failed", f"OSQP failed on the unconstrained-by-obstacles QP ({st})", 0, 0)
    X = x.reshape(T, N_JOINTS)
    if not coll.has:
        return finish(X, "converged", "no obstacles: the smoothness optimum", 1, 0)

    penalty, radius = cfg.penalty, cfg.trust_radius
    merit = prob.cost(X.ravel()) + penalty * coll.violation(X)
    if cfg.via_seeds and coll.max_violation(X) > cfg.seed_violation_threshold:
        from ..robot import HOME_Q
        for v in cfg.via_seeds:
            via = np.array(HOME_Q if isinstance(v, str) else v, dtype=float)
            xv, _ = _solve_qp(prob, None, None, cfg.penalty, None, 0.0, None, via=via)
            if xv is None:
                continue
            Xv = xv.reshape(T, N_JOINTS)
            mv = prob.cost(xv) + penalty * coll.violation(Xv)
            if mv < merit:
                X, merit = Xv, mv
    iters, nrows, increases = 1, 0, 0
    status, message = "collision", ""
    while iters < cfg.max_iterations:
        rows, rhs = coll.linearise(X, prob.nx)
        if rows is None:  # nothing within activation distance
            status, message = "converged", f"no sphere pair within {cfg.activation_distance} m"
            break
        nrows = rows.shape[0]
        improved, step, actual = False, np.inf, np.inf
        while radius >= cfg.min_trust_radius and iters < cfg.max_iterations:
            iters += 1
            x, st = _solve_qp(prob, rows, rhs, penalty, X.ravel(), radius, X.ravel())
            if x is None:
                radius *= 0.5
                continue
            pred_viol = float(np.maximum(0.0, rhs - rows @ x).sum())
            model_merit = prob.cost(x) + penalty * pred_viol
            Xn = x.reshape(T, N_JOINTS)
            new_merit = prob.cost(x) + penalty * coll.violation(Xn)
            predicted = merit - model_merit
            actual = merit - new_merit
            step = float(np.abs(x - X.ravel()).max())
            if predicted <= 1e-12 * max(1.0, abs(merit)) or step < 1e-9:
                break  # the model sees no progress from here
            if actual >= 0.1 * predicted:
                X, merit, improved = Xn, new_merit, True
                if actual >= 0.75 * predicted:
                    radius = min(2.0 * radius, cfg.trust_radius * 4)
                break
            radius *= 0.3
        viol = coll.max_violation(X)
        if not improved:
            if viol <= cfg.tol_violation:
                status, message = "converged", f"converged in {iters} iterations"
                break
            if increases < cfg.max_penalty_increases:
                penalty *= 10.0
                increases += 1
                merit = prob.cost(X.ravel()) + penalty * coll.violation(X)
                radius = max(radius, 0.05)
                continue
            status, message = "collision", f"stuck with margin violation {viol:.4f} m after {iters} iterations"
            break
        if viol <= cfg.tol_violation and (step < cfg.tol_step or actual < cfg.tol_cost * max(abs(merit), 1e-12)):
            status, message = "converged", f"converged in {iters} iterations"
            break
    else:
        viol = coll.max_violation(X)
        if viol <= cfg.tol_violation:
            status, message = "converged", f"reached max_iterations={cfg.max_iterations} with the margin kept"
        else:
            status, message = "collision", f"max_iterations={cfg.max_iterations} with margin violation {viol:.4f} m"
    return finish(X, status, message, iters, nrows)


def plan_phase(q_start: ArrayLike, target_pose: ArrayLike, *, static_obstacles: ArrayLike | None = None,
               moving_obstacles: ArrayLike | None = None, obstacle_mode: str = "time_indexed",
               config: ExpertConfig | None = None, ik_seed_q: ArrayLike | None = None, seed: SeedLike = None, robot: RobotModel | None = None,
               sphere_model: SphereModel | None = None) -> ExpertResult:
    """Plan one phase: collision-aware IK for ``target_pose``, then the smooth trajectory.

    Args:
        q_start: (7,) rad, the phase's start (at rest).
        target_pose: (7,) (x, y, z, w, i, j, k) world pose for the end effector at the last step.
        static_obstacles: (N_s, 4) world spheres that never move, or None.
        moving_obstacles: (n_steps, N_m, 4) world spheres per step (the ghost), or None.
        obstacle_mode: ``"time_indexed"`` or ``"static_initial"`` (see the module docstring).
        config: :class:`ExpertConfig`.
        ik_seed_q: (7,) rad, the IK's first seed (default ``q_start``).
        seed: int / Generator for the IK's random restarts.

    Returns:
        :class:`ExpertResult`; failures (IK, solver, collision, limits) come back with
        ``success=False`` and a status, never raise. Bad inputs raise an ``InputError``.
    """
    from ..robot.ik import solve_ik

    t0 = time.perf_counter()
    cfg = ExpertConfig() if config is None else config
    if not isinstance(cfg, ExpertConfig):
        raise OutOfRangeError("config", f"expected an ExpertConfig, got {type(cfg).__name__}")
    check_choice("obstacle_mode", obstacle_mode, OBSTACLE_MODES)
    robot, sphere_model = _default_models(robot, sphere_model)
    q_start = robot.check_q(as_array("q_start", q_start, (N_JOINTS,)), "q_start")
    target = validate_pose("target_pose", target_pose)
    obs = obstacle_schedule(cfg.n_steps, static_obstacles, moving_obstacles, obstacle_mode)
    rng = rng_from(seed)
    ik_kwargs: dict[str, Any] = {} if cfg.ik_config is None else {"config": cfg.ik_config}
    if obs.shape[1] > 0 and cfg.ik_config is None:
        from ..robot.ik import IKConfig
        ik_kwargs["config"] = IKConfig(collision_margin=cfg.ik_margin)
    ik = solve_ik(target, seed_q=q_start if ik_seed_q is None else ik_seed_q, seed=rng,
                  obstacle_spheres=obs[-1] if obs.shape[1] else None, sphere_model=sphere_model, robot=robot,
                  **ik_kwargs)
    t_ik = time.perf_counter() - t0
    if not ik.success:
        return ExpertResult(None, False, "ik_failed", f"IK: {ik.status}: {ik.message}", obstacle_mode, None, 0, 0,
                            float("nan"), float(ik.pos_error_m), float(ik.ang_error_rad), None, t_ik, 0.0, ik.status)
    res = plan_joint_goal(q_start, ik.q, obs, config=cfg, robot=robot, sphere_model=sphere_model,
                          target_pose=target, obstacle_mode=obstacle_mode)
    return ExpertResult(res.q, res.success, res.status, res.message, obstacle_mode, res.q_goal, res.iterations,
                        res.n_collision_rows, res.min_clearance_m, res.goal_pos_error_m, res.goal_ang_error_rad,
                        res.limit_report, t_ik, res.time_opt_s, ik.status)

"""Sequential convex programming around a proposal (TrajOpt-style ℓ1 penalties, trust box).

Loop (one QP solve per iteration)::

    x0 = executed prefix + proposal;  certify(x0)  -> done if certified (iterations = 0)
    if x0 breaks an exactly linear row (limits, joint goal): restoration QP without trust box
    repeat: linearise collision (+ target) rows at x_k; solve with box |x - x_k| <= Δ
            certify the candidate; ratio = true merit decrease / predicted decrease
            accept if ratio >= accept_ratio (or the candidate is certified and no worse);
            Δ *= shrink if ratio < 0.25, Δ *= grow if ratio > 0.75
    until certified (stop_when_certified), converged, Δ < Δ_min or max_iterations

Merit: smooth cost + w_collision_slack Σ max(0, m - d) over the worst pair of every row candidate
(robot link or sphere) in every interval — the units the QP's rows are made of — + w_target_slack |r|₁. The best iterate is kept (certified first, then the least
violation) and returned with its certificate, which never comes from the solver.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import replace

import numpy as np

from .._validate import as_array, check_cap
from ..errors import OutOfRangeError, ShapeError
from ..limits import N_JOINTS
from ..pose import validate_pose
from ..robot import RobotModel, load_panda
from ..solvers.base import make_backend
from ..spheres import SphereModel, load_sphere_model
from .certificate import Certificate, certify_trajectory, planned_limits, target_clearance_bound
from .config import RefineConfig, RefineResult
from .geometry import PathEvaluation, SphereGeometry
from ..smoothness import min_jerk
from .qp import Linearization, QPStructure, RefinementQP, candidate_key, linearize

__all__ = ["Refiner", "refine", "certify", "build_refinement_qp", "get_refiner", "MAX_OBSTACLE_SPHERES"]

#: Most obstacle spheres per step that :func:`refine` / :func:`certify` accept. It bounds time and
#: memory (the path evaluation is linear in it: 5,000 spheres took 34 s per call). The planner's
#: largest use is the motion-library forecast with its terminal hold, 2 x 183 = 366 spheres, plus
#: the static obstacles; more raises :class:`~hybrid_planner.errors.CapExceededError`.
MAX_OBSTACLE_SPHERES = 2048


# ---------------------------------------------------------------------------- input validation
def _check_obstacles(obstacles, T: int) -> np.ndarray:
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


def _check_problem(robot: RobotModel, proposal, obstacles, q_executed, target_pose, goal_q, *, name="proposal",
                   check_position_limits=True):
    prop = as_array(name, proposal, (None, N_JOINTS))
    T = prop.shape[0]
    if T < 2:
        raise ShapeError(name, f"needs at least 2 steps, got shape {prop.shape}")
    if check_position_limits:
        robot.limits.check_positions(prop, name)
    if q_executed is None:
        qe = prop[:1].copy()
    else:
        qe = as_array("q_executed", q_executed, ndim_options=(1, 2))
        if qe.ndim == 1:
            qe = qe[None]
        if qe.shape[1] != N_JOINTS or not 1 <= qe.shape[0] <= T - 1:
            raise ShapeError("q_executed", f"expected (n, 7) rad with 1 <= n <= {T - 1} executed steps, got {qe.shape}")
        robot.limits.check_positions(qe, "q_executed")
    obs = _check_obstacles(obstacles, T)
    tp = None if target_pose is None else validate_pose("target_pose", target_pose)
    gq = None
    if goal_q is not None:
        gq = as_array("goal_q", goal_q, (N_JOINTS,))
        robot.limits.check_positions(gq, "goal_q")
    return prop, qe, obs, tp, gq


def _ik_verdict(goal, complete: bool) -> bool | None:
    """``RefineResult.target_ik_clear`` of a terminal-goal search: True (found), False (searched in
    full, nothing clear), None (cut short by the budget: no verdict)."""
    if goal is not None:
        return True
    return False if complete else None


class _Costs:
    """Running estimates of what the steps of a refinement cost, per unit of work, so that a call with
    a budget starts no step it would likely finish after its end (``max_time_s`` / ``deadline`` as a
    hard bound). The estimate of a step is a high quantile (the 90th percentile) of its last 32
    measured rates: it follows the slow calls, not the mean, and one-off costs such as the first
    call's compilation of the numba kernels do not stick. Measured on every call, read only under a
    finite budget, so a call without one does exactly what it did before.

    Keys and units: ``eval`` a path evaluation per :func:`_eval_units`; ``structure`` building the
    QP structure of a new problem shape, ``setup`` OSQP's setup (factorisation) of one, ``prep`` the
    linearisation and update of one SCP iteration, each per step of the problem; ``ik`` one IK attempt
    (restart); ``bound`` the occupied-target bound per obstacle sphere. ``eval`` and ``prep`` are also
    kept per size class (the obstacle count's power of two): their cost per unit differs with it, and
    a class's own estimate is used once it has 3 measurements.
    """

    #: seconds per unit before the first measurement (measured on a loaded 2-core machine, rounded up)
    PRIORS = {"eval": 4e-7, "structure": 4e-4, "setup": 1e-4, "prep": 1e-4, "ik": 3e-3, "bound": 2e-6}
    WINDOW = 32
    QUANTILE = 0.9

    #: reads of an estimate without a new measurement (the step was skipped) before the prior is
    #: noted in its place: a one-off outlier (a JIT compilation, a preemption) that made a step look
    #: too slow to fit any budget would otherwise stop it from ever running — and being measured — again
    STALE_READS = 3

    def __init__(self):
        self.samples: dict[str, list[float]] = {}
        self.rate: dict[str, float] = {}
        self.unmeasured_reads: dict = {}

    def _add(self, k, r: float) -> None:
        w = self.samples.setdefault(k, [])
        w.append(r)
        del w[:-self.WINDOW]
        srt = sorted(w)
        self.rate[k] = srt[int(self.QUANTILE * (len(srt) - 1))]
        self.unmeasured_reads[k] = 0

    def note(self, key: str, seconds: float, units: float = 1.0, size: int | None = None) -> None:
        r = float(seconds) / max(float(units), 1.0)
        for k in (key,) if size is None else (key, (key, _size_class(size))):
            self._add(k, r)

    def __call__(self, key: str, units: float = 1.0, size: int | None = None) -> float:
        k = None if size is None else (key, _size_class(size))
        use = k if k is not None and len(self.samples.get(k, ())) >= 3 else key
        if use in self.rate:
            n = self.unmeasured_reads.get(use, 0) + 1
            self.unmeasured_reads[use] = n
            if n > self.STALE_READS:  # skipped again and again: let the prior speak for it once more
                self._add(use, min(self.rate[use], self.PRIORS[key]))
        rate = self.rate.get(use, self.PRIORS[key])
        return rate * max(float(units), 1.0)


def _size_class(n: int) -> int:
    return int(n).bit_length()


#: the least time (s) worth giving one QP solve under a budget; with less left no iteration starts
MIN_SOLVE_S = 1e-3
#: what certifying and ranking a candidate costs after its path evaluation (s), reserved under a budget
POST_SOLVE_S = 5e-4


def _eval_units(n_samples: int, n_obstacles: int, n_steps: int, n_spheres: int = 61) -> float:
    """Work of a path evaluation: samples x (obstacle + robot spheres), the per-step bounds of the
    obstacles, and a fixed part (kinematics, set-up)."""
    return float(n_samples * (n_obstacles + n_spheres) + n_steps * n_obstacles + 4000)


def _unchecked_certificate(geometry, q, obstacles, n_fixed, target_pose, cfg, goal_q) -> Certificate:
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


def _check_deadline(deadline) -> None:
    ok = not isinstance(deadline, bool) and isinstance(deadline, (int, float, np.integer, np.floating))
    try:
        ok = ok and math.isfinite(float(deadline))
    except OverflowError:  # an int too large for a float
        ok = False
    if not ok:
        raise OutOfRangeError("deadline", f"expected a finite time.perf_counter() value in seconds, got {deadline!r}")


def _check_horizon(horizon, n_fixed: int, T: int) -> int | None:
    """The last step whose collisions are checked (None: the last one, ``T - 1``)."""
    if horizon is None:
        return None
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or not n_fixed <= horizon:
        raise OutOfRangeError("collision_horizon", f"expected an integer step >= {n_fixed} (the first planned step) "
                                                   f"or None, got {horizon!r}")
    return None if horizon >= T - 1 else int(horizon)


def _config_key(cfg: RefineConfig) -> tuple:
    out = []
    for k, v in cfg.__dict__.items():
        if hasattr(v, "to_dict"):
            d = v.to_dict()
            v = tuple((kk, tuple(vv) if isinstance(vv, list) else vv) for kk, vv in d.items())
        out.append((k, v))
    return tuple(out)


def _without_goal(cert: Certificate) -> Certificate:
    """``cert`` without its joint-goal check (for a goal the refiner chose itself, e.g. from IK)."""
    if cert.goal_reached is None:
        return cert
    reasons = tuple(r for r in cert.reasons if not r.startswith("joint goal missed"))
    certified = bool(cert.collision_free and cert.within_limits and cert.target_reached is not False)
    return replace(cert, certified=certified, reasons=reasons, goal_reached=None, goal_err_rad=float("nan"),
                   violation=0.0 if certified else cert.violation)


_GEOMETRIES: OrderedDict = OrderedDict()


def _geometry(robot: RobotModel, spheres: SphereModel, backend: str) -> SphereGeometry:
    """The :class:`SphereGeometry` of a robot and sphere model, shared by the refiners of every
    configuration (it holds no per-call state; building one takes ~5 ms, which a first call with a
    new ``max_time_s`` would otherwise pay inside its budget)."""
    key = (id(robot), hash(spheres), backend)
    g = _GEOMETRIES.get(key)
    if g is None or g.robot is not robot or g.spheres is not spheres:
        g = SphereGeometry(robot, spheres, backend)
        _GEOMETRIES[key] = g
        while len(_GEOMETRIES) > 8:
            _GEOMETRIES.popitem(last=False)
    return g


# ---------------------------------------------------------------------------- the refiner
class Refiner:
    """Refines proposals with one configuration; keeps a QP workspace per problem shape.

    The OSQP workspace for a shape ``(T, n_fixed, mode)`` is set up on first use and afterwards
    only updated in place (same sparsity pattern), so repeated calls pay no setup. Each call
    starts its solves from its own data only (warm start from the proposal, zero duals, rho
    reset), so the result does not depend on earlier calls.

    Args:
        config: :class:`RefineConfig` (default ``RefineConfig()``).
        robot: :class:`~hybrid_planner.robot.RobotModel` (default the Panda).
        spheres: :class:`~hybrid_planner.spheres.SphereModel` of the robot (default ``"panda"``).
    """

    def __init__(self, config: RefineConfig | None = None, robot: RobotModel | None = None,
                 spheres: SphereModel | None = None):
        cfg = RefineConfig() if config is None else config
        if not isinstance(cfg, RefineConfig):
            raise OutOfRangeError("config", f"expected a RefineConfig, got {type(cfg).__name__}")
        self.config = cfg
        self.robot = load_panda() if robot is None else robot
        self.spheres = load_sphere_model("panda") if spheres is None else spheres
        self.geometry = _geometry(self.robot, self.spheres, cfg.geometry_backend)
        self._workspaces: OrderedDict = OrderedDict()
        #: running cost estimates of the budgeted steps (see :class:`_Costs`)
        self.costs = _Costs()

    # ------------------------------------------------------------------ helpers
    def _mode(self, target_pose, goal_q) -> str:
        return "joint" if goal_q is not None else ("pose" if target_pose is not None else "none")

    def _workspace(self, T: int, n_fixed: int, mode: str, consts_for_setup=None):
        key = (T, n_fixed, mode)
        ws = self._workspaces.get(key)
        if ws is None:
            t0 = time.perf_counter()
            ws = {"structure": QPStructure(T, n_fixed, self.config.pairs_per_interval, mode, self.config),
                  "backend": None}
            self.costs.note("structure", time.perf_counter() - t0, T)
            self._workspaces[key] = ws
            while len(self._workspaces) > 64:
                self._workspaces.popitem(last=False)
        else:
            self._workspaces.move_to_end(key)
        return ws

    def _backend(self, ws, qp_data):
        cfg = self.config
        if ws["backend"] is None:
            t0 = time.perf_counter()
            ws["backend"] = make_backend(cfg.solver, tolerance=cfg.tolerance, max_iter=cfg.solver_max_iter,
                                         polish=cfg.polish, reset_rho=cfg.reset_rho)
            ws["backend"].setup(qp_data)
            self.costs.note("setup", time.perf_counter() - t0, ws["structure"].T)
            return ws["backend"], True
        return ws["backend"], False

    def _evaluate(self, q, obstacles, n_fixed, until=None, *, full: bool = False, t_end: float = np.inf):
        """The path evaluation of ``q`` from step ``n_fixed - 1`` to step ``until`` (None: the last);
        ``full``: without stopping at the first sample below the margin (for reports). With a finite
        ``t_end`` (``time.perf_counter()`` s) it is not started when its first round of samples would
        likely end after ``t_end``, and it stops at ``t_end``: None when it could not measure every
        step (nothing proven), else ``out_of_time`` says the bisection was cut short."""
        cfg = self.config
        end = q.shape[0] if until is None else int(until) + 1
        budget = bool(np.isfinite(t_end))
        if budget and not self._eval_fits(obstacles.shape[1], end, n_fixed, t_end, 4.0 if full else 1.0):
            return None
        t0 = time.perf_counter()
        ev = self.geometry.evaluate(q[:end], obstacles[:end], n_fixed, threshold=cfg.activation_distance_m,
                                    resolve_lb=cfg.path_margin_m, spacing=cfg.spacing_m,
                                    min_substeps=cfg.min_substeps, max_bisections=cfg.max_bisections,
                                    stop_below=-np.inf if full else cfg.margin_m,
                                    deadline=float(t_end) if budget else None)
        if ev is not None and not ev.out_of_time:
            self.costs.note("eval", time.perf_counter() - t0,
                            _eval_units(ev.n_samples, obstacles.shape[1], end, self.geometry.n_spheres),
                            size=obstacles.shape[1])
        return ev

    def _eval_fits(self, n_obstacles: int, end: int, n_fixed: int, t_end: float, factor: float = 1.0) -> bool:
        """Whether ``factor`` times the first round of a path evaluation (every step from ``n_fixed - 1``
        to ``end - 1``) likely ends by ``t_end``."""
        if not np.isfinite(t_end):
            return True
        samples = (end - n_fixed) * self.config.min_substeps + 1
        need = factor * self.costs("eval", _eval_units(samples, n_obstacles, end, self.geometry.n_spheres),
                                   size=n_obstacles)
        return time.perf_counter() + need <= t_end

    def _merit(self, st: QPStructure, q, x_prop, ev: PathEvaluation, target_pose, mode, scale: float = 1.0) -> float:
        cfg = self.config
        m = cfg.margin_m + cfg.plan_margin_extra_m
        viol = 0.0
        sel = (ev.pair_clearance < m) & (ev.time[ev.pair_sample] > st.n_fixed - 1 + 1e-12)
        if np.any(sel):
            key = candidate_key(self.geometry, cfg, ev.interval[ev.pair_sample[sel]], ev.pair_robot[sel])
            uk, inv = np.unique(key, return_inverse=True)
            worst = np.full(uk.size, np.inf)
            np.minimum.at(worst, inv, ev.pair_clearance[sel])
            viol = float(np.sum(m - worst))
        merit = st.cost(q, x_prop) + cfg.w_collision_slack * viol
        if mode == "pose":
            from .qp import target_residual

            r, _ = target_residual(self.robot, q[-1], target_pose, jacobian=False)
            merit += scale * cfg.w_target_slack * float(np.abs(r).sum())
        return merit

    def _terminal_goal(self, q_end: np.ndarray, target_pose: np.ndarray, obstacles_last: np.ndarray,
                       deadline: float = np.inf):
        """A joint goal for ``target_pose`` clear of ``obstacles_last`` by the QP margin, or None.

        Two deterministic searches of 20 restarts each: the first pulls every solution's null space
        towards ``q_end`` (a goal near the proposal's end is preferred); when all of those collide,
        the second has no pull, so its random restarts land on other IK branches and elbow angles
        (with the pull, every restart slid back to the same blocked self-motion). Under a finite
        ``deadline`` (``time.perf_counter()`` seconds) no search and no restart starts that would likely
        end after it.

        Returns:
            (goal or None, whether both searches ran in full).
        """
        from ..ik import IKConfig, solve_ik

        cfg = self.config
        if obstacles_last.shape[0] == 0:
            return None, True
        seed_q = np.clip(q_end, self.robot.limits.q_min, self.robot.limits.q_max)
        ik_cfg = IKConfig(collision_margin=cfg.margin_m + cfg.plan_margin_extra_m, max_restarts=20,
                          tolerance_pos=min(1e-4, cfg.target_tol_pos_m), tolerance_ang=min(1e-3, cfg.target_tol_ang_rad))
        budget = bool(np.isfinite(deadline))
        for c in (ik_cfg, replace(ik_cfg, nullspace_gain=0.0)):
            # the first attempt of a search always runs; later restarts stop one attempt before the end
            if time.perf_counter() >= deadline or (budget and time.perf_counter() + self.costs("ik") > deadline):
                return None, False
            t0 = time.perf_counter()
            ik = solve_ik(target_pose, seed_q=seed_q, robot=self.robot, sphere_model=self.spheres,
                          obstacle_spheres=obstacles_last, seed=0, config=c,
                          deadline=deadline - self.costs("ik") if budget else None)
            self.costs.note("ik", time.perf_counter() - t0, ik.restarts + 1)
            if ik.success:
                return ik.q, True
            if ik.restarts < c.max_restarts and ik.status != "unreachable":  # cut short by the deadline
                return None, False
        return None, True

    def _bend(self, x0: np.ndarray, goal: np.ndarray, n_fixed: int) -> np.ndarray:
        """``x0 (T, 7)`` bent smoothly (minimum-jerk weights) so that its last step is ``goal``; rows
        before ``n_fixed`` unchanged, joints kept within their position limits."""
        T = x0.shape[0]
        w = min_jerk(np.zeros(N_JOINTS), np.ones(N_JOINTS), T - n_fixed + 1)[1:]
        x = x0.copy()
        x[n_fixed:] += w * (goal - x0[-1])
        x[n_fixed:] = np.clip(x[n_fixed:], self.robot.limits.q_min, self.robot.limits.q_max)
        return x

    def _model_at(self, st: QPStructure, q, x_prop, lin: Linearization, mode, scale: float = 1.0) -> float:
        """The QP's merit model at its own linearisation point (slacks at their least feasible values)."""
        cfg = self.config
        m = cfg.margin_m + cfg.plan_margin_extra_m
        val = st.cost(q, x_prop) + cfg.w_collision_slack * float(np.maximum(m - lin.clearance, 0.0).sum())
        if mode == "pose" and lin.target_residual is not None:
            val += scale * cfg.w_target_slack * float(np.abs(lin.target_residual).sum())
        return val

    # ------------------------------------------------------------------ public
    def certify(self, q, obstacles, *, n_fixed: int = 1, target_pose=None, goal_q=None,
                collision_horizon: int | None = None, deadline: float | None = None) -> Certificate:
        """The certificate of any finite trajectory ``q (T, 7)`` (see :func:`certify`)."""
        arr = as_array("q", q, (None, N_JOINTS))
        if arr.shape[0] < 2:
            raise ShapeError("q", f"needs at least 2 steps, got shape {arr.shape}")
        if isinstance(n_fixed, bool) or not isinstance(n_fixed, (int, np.integer)) or not 1 <= n_fixed < arr.shape[0]:
            raise OutOfRangeError("n_fixed", f"expected an integer in [1, {arr.shape[0] - 1}], got {n_fixed!r}")
        obs = _check_obstacles(obstacles, arr.shape[0])
        tp = None if target_pose is None else validate_pose("target_pose", target_pose)
        gq = None if goal_q is None else as_array("goal_q", goal_q, (N_JOINTS,))
        if tp is None and gq is not None:
            tp = self.robot.ee_pose(gq, check_limits=False)
        until = _check_horizon(collision_horizon, int(n_fixed), arr.shape[0])
        if deadline is not None:
            _check_deadline(deadline)
            ev = self._evaluate(arr, obs, int(n_fixed), until, full=True, t_end=float(deadline))
            if ev is None or ev.out_of_time:  # not checked in full by the deadline: nothing claimed
                return _unchecked_certificate(self.geometry, arr, obs, int(n_fixed), tp, self.config, gq)
        else:
            ev = None if until is None else self._evaluate(arr, obs, int(n_fixed), until, full=True)
        cert, _ = certify_trajectory(self.geometry, arr, obs, int(n_fixed), tp, self.config, ev, goal_q=gq)
        return cert

    def build_qp(self, proposal, obstacles, *, q_executed=None, target_pose=None, goal_q=None, iterate=None,
                 trust_region_rad: float | None = None) -> RefinementQP:
        """The QP of one SCP iteration linearised at ``iterate`` (default: the proposal), for inspection."""
        prop, qe, obs, tp, gq = _check_problem(self.robot, proposal, obstacles, q_executed, target_pose, goal_q)
        T, n_fixed = prop.shape[0], qe.shape[0]
        mode = self._mode(tp, gq)
        x = prop.copy()
        if iterate is not None:
            x = as_array("iterate", iterate, prop.shape).copy()
        x[:n_fixed] = qe
        st = QPStructure(T, n_fixed, self.config.pairs_per_interval, mode, self.config)
        consts = st.call_constants(prop, qe)
        ev = self._evaluate(x, obs, n_fixed)
        lin = linearize(self.geometry, ev, n_fixed, st.K, self.config, x, tp, mode, obs)
        trust = self.config.trust_region_rad if trust_region_rad is None else float(trust_region_rad)
        Ax, l, u = st.values(consts, x, trust, lin, gq)
        return RefinementQP(st.qp(consts, Ax, l, u), dict(st.var), dict(st.rows), n_fixed, st.K, mode, x, trust, lin,
                            qe.copy(), st)

    def refine(self, proposal, obstacles, *, q_executed=None, target_pose=None, goal_q=None,
               deadline: float | None = None, collision_horizon: int | None = None,
               _t_start: float | None = None) -> RefineResult:
        """Refine ``proposal (T, 7)`` against ``obstacles (T, N, 4)`` (see :func:`refine`)."""
        t_start = time.perf_counter() if _t_start is None else _t_start  # max_time_s counts from here
        if deadline is not None:
            _check_deadline(deadline)
        t_end = np.inf if deadline is None else float(deadline)
        if self.config.max_time_s is not None:
            t_end = min(t_end, t_start + self.config.max_time_s)
        return self._refine(proposal, obstacles, q_executed, target_pose, goal_q, t_start, t_end, collision_horizon)

    def _refine(self, proposal, obstacles, q_executed, target_pose, goal_q, t_start: float,
                t_end: float = np.inf, horizon: int | None = None) -> RefineResult:
        """:meth:`refine` with the call's start time and end of budget (a nested re-plan shares its
        caller's budget)."""
        cfg = self.config
        prop, qe, obs, tp, gq = _check_problem(self.robot, proposal, obstacles, q_executed, target_pose, goal_q)
        T, n_fixed = prop.shape[0], qe.shape[0]
        until = _check_horizon(horizon, n_fixed, T)  # None: collisions checked to the last step
        end_checked = until is None
        mode = self._mode(tp, gq)
        tp_cert = tp if tp is not None else (self.robot.ee_pose(gq, check_limits=False) if gq is not None else None)
        # a finite budget is a hard bound: no step starts that would likely end after t_end (the
        # estimates are self.costs), the path evaluations and OSQP's solves stop at it, and the best
        # trajectory checked so far is returned with out_of_time=True; nothing is certified unchecked
        budget = bool(np.isfinite(t_end))
        n_obs = obs.shape[1]
        bound = None
        if tp_cert is not None and end_checked and (not budget or time.perf_counter() + self.costs("bound", n_obs) <= t_end):
            t0 = time.perf_counter()
            bound = target_clearance_bound(self.geometry, tp_cert, obs[-1], cfg)
            self.costs.note("bound", time.perf_counter() - t0, n_obs)
        blocked = None if bound is None else bool(bound < cfg.margin_m)
        conflict = None  # both goals given and no configuration meets both
        if tp is not None and gq is not None:
            from .certificate import _target_error

            pe, ae = _target_error(self.robot, gq, tp)
            if pe > cfg.target_tol_pos_m or ae > cfg.target_tol_ang_rad:
                conflict = (f"; goal_q and target_pose disagree: the pose of goal_q is {pe * 100:.2f} cm / "
                            f"{np.degrees(ae):.2f} deg from target_pose (tolerance {cfg.target_tol_pos_m * 100:.2f} cm / "
                            f"{np.degrees(cfg.target_tol_ang_rad):.2f} deg), so no plan can be certified for both; the "
                            f"plan pursues goal_q")
        x0 = prop.copy()
        x0[:n_fixed] = qe
        ev0 = self._evaluate(x0, obs, n_fixed, until, t_end=t_end)
        if ev0 is None:  # the budget ran out before the proposal's path could be checked
            cert0 = _unchecked_certificate(self.geometry, x0, obs, n_fixed, tp_cert, cfg, gq)
            message = ("; ".join(cert0.reasons) + " (0 QP solves); the proposal is returned unchecked; stopped by the "
                       "time budget (max_time_s or deadline)")
            return self._result(x0, cert0, "uncertified_collision", message, 0, t_start, [], [], False, n_fixed, [],
                                blocked, None, True)
        cert0, _ = certify_trajectory(self.geometry, x0, obs, n_fixed, tp_cert, cfg, ev0, goal_q=gq)
        goal_ok = gq is None or np.max(np.abs(x0[-1] - gq)) <= 1e-9
        if cert0.certified and cfg.stop_when_certified and goal_ok:
            return self._result(x0, cert0, "certified", "the proposal is already certified; returned unchanged", 0,
                                t_start, [], [], True, n_fixed, [], blocked)
        # the QP structure of a new problem shape costs several ms to build (then it is kept)
        skip = budget and (T, n_fixed, mode) not in self._workspaces and \
            time.perf_counter() + self.costs("structure", T) + self.costs("setup", T) + MIN_SOLVE_S > t_end
        ws = None if skip else self._workspace(T, n_fixed, mode)
        st: QPStructure | None = None if skip else ws["structure"]

        consts = None if skip else st.call_constants(prop, qe)
        ctx = dict(st=st, ws=ws, consts=consts, prop=prop, qe=qe, obs=obs, tp=tp, gq=gq, tp_cert=tp_cert, mode=mode,
                   n_fixed=n_fixed, t_start=t_start, t_end=t_end, until=until)
        # A proposal whose last configuration is blocked at the last step (a forecast, or the true
        # ghost, standing where the arm must end) cannot be repaired locally: the pose target pins the
        # end to one IK branch. Then a collision-aware IK goal for the target is sought and the proposal
        # is bent smoothly towards it before the SCP starts.
        start_note, new_goal = "", None
        ik_clear = None  # whether collision-aware IK found a configuration at the target clear of the last step
        x_start, ev_start, cert_start = x0, ev0, cert0
        if tp is not None and gq is None and cfg.terminal_ik and end_checked and not skip:
            end_clear = ev0.sample_lb[ev0.time >= T - 1 - 1e-9]
            if end_clear.size and end_clear.min() < cfg.margin_m + cfg.plan_margin_extra_m:
                # under a budget the search may use a third of what is left: the SCP that follows is
                # what makes the plan safe, the goal only helps it reach the target
                now = time.perf_counter()
                ik_end = t_end if not np.isfinite(t_end) else now + (t_end - now) / 3.0
                new_goal, complete = self._terminal_goal(x0[-1], tp, obs[-1], ik_end)
                ik_clear = _ik_verdict(new_goal, complete)
                ev_bent = None
                if new_goal is not None:
                    x_bent = self._bend(x0, new_goal, n_fixed)
                    ev_bent = self._evaluate(x_bent, obs, n_fixed, until, t_end=t_end)
                    skip = ev_bent is None  # out of time: the proposal stands
                if ev_bent is not None:
                    x_start, ev_start = x_bent, ev_bent
                    cert_start, _ = certify_trajectory(self.geometry, x_start, obs, n_fixed, tp_cert, cfg, ev_start,
                                                       outer=False, goal_q=gq)
                    start_note = (" (the proposal's end was blocked at the last step: bent towards a collision-aware "
                                  "IK goal)")
                    # the bent proposal is the reference the cost stays near: the original end is unusable
                    ctx["prop"] = x_start
                    ctx["consts"] = st.call_constants(x_start, qe)
        if skip:
            best, log, solve_times, statuses, failure, out_of_time, n_iter = (x0, cert0, np.inf), [], [], [], None, True, 0
        else:
            run = self._scp(ctx, x_start, ev_start, cert_start, cfg.max_iterations)
            best, log, solve_times, statuses, failure, out_of_time, n_iter = run

        def extra_run(ctx_run, x, ev, cert, tag):
            """A further SCP run (its log entries tagged); returns its best iterate."""
            nonlocal n_iter, out_of_time
            b, lg, times, sts, _, oot, n = self._scp(ctx_run, x, ev, cert, cfg.max_iterations)
            log.extend({**e, tag: True} for e in lg)
            solve_times.extend(times)
            statuses.extend(sts)
            n_iter += n
            out_of_time = out_of_time or oot
            return b
        if not skip:
            m0 = self._merit(st, x0, ctx["prop"], ev0, tp, mode)
            if self._better(cert0, m0, best):
                best = (x0, cert0, m0)
        fallback_note = start_note

        def in_budget() -> bool:
            """Whether an optional further run may start: time is left and no run ended for time (the
            same budget would cut it short too; without a budget nothing ends for time)."""
            return not skip and not out_of_time and time.perf_counter() < t_end

        if (cfg.fallback_cold_start and not best[1].certified and failure is None and in_budget()
                and n_fixed < T - 1):
            # SCP is local: start once more from the joint-space interpolation to the proposal's end
            end = gq if gq is not None else (new_goal if new_goal is not None else prop[-1])
            x1 = np.vstack([qe, min_jerk(qe[-1], end, T - n_fixed + 1)[1:]])
        else:
            x1 = None
        if x1 is not None and np.max(np.abs(x1 - x_start)) > 1e-6:
            ev1 = self._evaluate(x1, obs, n_fixed, until, t_end=t_end)
            if ev1 is None:
                out_of_time = True
            else:
                cert1, _ = certify_trajectory(self.geometry, x1, obs, n_fixed, tp_cert, cfg, ev1, outer=False, goal_q=gq)
                b2 = extra_run(ctx, x1, ev1, cert1, "fallback")
            if ev1 is not None and self._better(b2[1], b2[2], best):
                best = b2
                fallback_note = (" (from the cold-start fallback: minimum-jerk path to the "
                                 + ("collision-aware IK goal)" if new_goal is not None and gq is None else "proposal's end)"))
        if (cfg.target_push > 1.0 and mode == "pose" and not best[1].certified and best[1].safe and failure is None
                and in_budget() and not blocked):
            # safe but off target: the l1 target penalty was not exact — staying near the proposal, or
            # the QP's extra clearance (plan_margin_extra_m) beyond the certified margin, outweighed
            # the last millimetres. Continue from the best iterate with the target slack weighted up;
            # the result is kept only if it is certified, or safe and closer to certified.
            xb, cb, _ = best
            q_scaled = ctx["consts"]["q"].copy()
            q_scaled[st.nx + st.ns:] *= cfg.target_push
            ctx3 = dict(ctx, consts=dict(ctx["consts"], q=q_scaled), target_scale=cfg.target_push)
            evb = self._evaluate(xb, obs, n_fixed, until, t_end=t_end)
            b3 = (xb, cb, np.inf) if evb is None else extra_run(ctx3, xb, evb, cb, "target_push")
            out_of_time = out_of_time or evb is None
            if b3[1].rank() < cb.rank():  # certified, or safe and closer to certified
                best = b3
                fallback_note += f" (then pushed to the target: target slack weight x{cfg.target_push:g})"
        if (tp is not None and gq is None and cfg.terminal_ik and not best[1].certified
                and best[1].target_reached is False and failure is None and in_budget() and obs.shape[1] > 0
                and n_fixed < T - 1 and not blocked):
            # The pose target was missed: look for a configuration at the target that is clear of the
            # last step's obstacles (maybe on another IK branch than the proposal's) and plan to it as a
            # joint goal, from the proposal bent towards it, then from the minimum-jerk path to it.
            if ik_clear is None:  # not searched at the start
                new_goal, complete = self._terminal_goal(best[0][-1], tp, obs[-1], t_end)
                ik_clear = _ik_verdict(new_goal, complete)
            goal = new_goal
            if goal is not None:
                for x_try in (self._bend(x0, goal, n_fixed), np.vstack([qe, min_jerk(qe[-1], goal, T - n_fixed + 1)[1:]])):
                    if not in_budget():
                        out_of_time = True
                        break
                    sub = self._refine(x_try, obs, qe, tp, goal, t_start, t_end, horizon)
                    out_of_time = out_of_time or sub.out_of_time
                    log.extend({**e, "ik_goal": True} for e in sub.log)
                    solve_times.extend(sub.solve_times_s)
                    statuses.extend(sub.qp_statuses)
                    n_iter += sub.iterations
                    c = _without_goal(sub.certificate)  # the IK goal is this call's own, not the caller's
                    if c.rank() < best[1].rank():  # certified, then safe, then closer to certified
                        best = (sub.q, c, np.inf)
                        fallback_note += " (then planned to a collision-aware IK goal for the target, held as a joint goal)"
                    if c.certified:
                        break
        q_best, cert_best, _ = best
        out_of_time = out_of_time or not in_budget()
        full = False
        if not cert_best.certified and not out_of_time:  # report failures at full sampling resolution
            # (under a budget only when it likely fits; a report cut short leaves the last certificate)
            evf = self._evaluate(q_best, obs, n_fixed, until, full=True, t_end=t_end)
            if evf is not None and not evf.out_of_time:
                cert_best, _ = certify_trajectory(self.geometry, q_best, obs, n_fixed, tp_cert, cfg, evf, goal_q=gq)
                full = True
            out_of_time = out_of_time or (evf is not None and evf.out_of_time)
        if not full and cert_best.outer_limit_report is cert_best.limit_report:  # add the outer-limit report
            outer = planned_limits(q_best, n_fixed, cfg.outer_limits, cfg)
            cert_best = replace(cert_best, outer_limit_report=outer, within_outer_limits=bool(outer.within))
        if failure is not None and not cert_best.certified:
            status, message = failure
            if status == "infeasible" and not cert0.limit_report.within and n_fixed > 1:
                message += "; the executed prefix may already move too fast to stop within the limits"
        elif cert_best.certified:
            status, message = "certified", f"certified after {n_iter} QP solves" + fallback_note
        else:
            status = ("uncertified_collision" if not cert_best.collision_free else
                      "uncertified_limits" if not cert_best.within_limits else "uncertified_target")
            message = "; ".join(cert_best.reasons) + f" (best of {n_iter} QP solves{fallback_note})"
            now = ev0.sample_lb[ev0.time <= n_fixed - 1 + 1e-12]
            if now.size and now.min() < cfg.margin_m:
                message += (f"; the current state (step {n_fixed - 1}) is already {now.min():.4f} m from the obstacles, "
                            f"inside the margin, so no plan from it can be certified")
            if q_best is x0:
                message += "; no QP solve improved on the proposal, which is returned"
            if out_of_time:
                message += "; stopped by the time budget (max_time_s or deadline)"
        if ik_clear is False and not cert_best.certified:
            message += ("; collision-aware IK (two searches of 20 restarts) found no configuration at the target that clears the "
                        "obstacles at the last step by the QP margin: the other robot probably stands where the arm "
                        "must end (a search, not a proof; see target_blocked)")
        if conflict is not None and not cert_best.certified:
            message += conflict
        if blocked and not cert_best.certified:
            message += (f"; the target is occupied at the last step: any configuration within the target tolerance "
                        f"is at most {bound:.4f} m from the obstacles (margin {cfg.margin_m} m), so no plan that "
                        f"reaches it can be certified")
        return self._result(q_best, cert_best, status, message, n_iter, t_start, solve_times, statuses,
                            cert0.certified, n_fixed, log, blocked, ik_clear, out_of_time)

    def _scp(self, ctx: dict, x0, ev0, cert0, max_iterations: int):
        """One SCP run from ``x0``; returns (best, log, solve_times, statuses, failure, out_of_time, n_iter)."""
        cfg = self.config
        st, ws, consts, prop, qe, obs = ctx["st"], ctx["ws"], ctx["consts"], ctx["prop"], ctx["qe"], ctx["obs"]
        tp, gq, tp_cert, mode, n_fixed, t_end = (ctx["tp"], ctx["gq"], ctx["tp_cert"], ctx["mode"], ctx["n_fixed"],
                                                 ctx["t_end"])
        scale = float(ctx.get("target_scale", 1.0))
        until = ctx["until"]
        restore = not st.linear_feasible(consts, x0, gq)
        xk, evk, certk = x0, ev0, cert0
        merit_k = self._merit(st, xk, prop, evk, tp, mode, scale)
        best = (x0, cert0, merit_k)
        trust = cfg.trust_region_rad
        y_warm = None
        ev_rejected = None  # the evaluation of the last rejected step: its new contacts get rows next time
        solve_times, statuses, log = [], [], []
        failure = None
        out_of_time = False
        n_iter = 0
        goal_ok = gq is None or np.max(np.abs(x0[-1] - gq)) <= 1e-9
        if cert0.certified and cfg.stop_when_certified and goal_ok:
            return best, log, solve_times, statuses, failure, out_of_time, n_iter
        budget = bool(np.isfinite(t_end))
        n_obs = obs.shape[1]
        end = st.T if until is None else int(until) + 1

        def after_solve() -> float:
            """What an iteration needs after its solve: the candidate's path evaluation and certificate."""
            first = (end - n_fixed) * cfg.min_substeps + 1
            return self.costs("eval", _eval_units(first, n_obs, end, self.geometry.n_spheres), size=n_obs) + POST_SOLVE_S

        t_loop = time.perf_counter()
        for it in range(max_iterations):
            now = time.perf_counter()
            # anytime: stop before an iteration that would likely end past the budget (its expected
            # cost is the mean of this run's iterations so far, and for the first one what its steps
            # cost in earlier calls); the best iterate so far is returned
            if now >= t_end or (it and now + (now - t_loop) / it > t_end):
                out_of_time = True
                break
            if budget:
                need = self.costs("prep", st.T, size=n_obs) + MIN_SOLVE_S + after_solve()
                if ws["backend"] is None:
                    need += self.costs("setup", st.T)
                if now + need > t_end:
                    out_of_time = True
                    break
            box = np.inf if restore else trust
            t_prep = time.perf_counter()
            lin = linearize(self.geometry, evk, n_fixed, st.K, cfg, xk, tp, mode, obs, extra=ev_rejected)
            Ax, l, u = st.values(consts, xk, box, lin, gq)
            backend, fresh = self._backend(ws, st.qp(consts, Ax, l, u))
            if not fresh:
                backend.update(q=consts["q"], l=l, u=u, Ax=Ax)
                self.costs.note("prep", time.perf_counter() - t_prep, st.T, size=n_obs)
            kw = {}
            if hasattr(backend, "reset_rho"):  # OSQP's own API: bound the solve by the budget too
                # (leaving what the candidate's evaluation and certificate will need)
                kw["time_limit_s"] = None if not budget else max(t_end - time.perf_counter() - after_solve(), 1e-4)
                if it == 0:
                    kw["reset_rho"] = True
            if it == 0:
                sol = backend.solve(st.warm_x(xk), np.zeros(st.m), **kw)
            else:
                sol = backend.solve(st.warm_x(xk), y_warm if y_warm is not None else np.zeros(st.m), **kw)
            n_iter += 1
            solve_times.append(sol.solve_time_s)
            statuses.append(sol.status)
            entry = {"iteration": it, "trust_region_rad": float(box), "restoration": bool(restore),
                     "qp_status": sol.status, "active_rows": int(lin.interval.size), "solve_time_s": sol.solve_time_s}
            if sol.time_limit_reached:  # the budget ended the solve: no candidate, no failure verdict
                log.append({**entry, "accepted": False, "time_limit": True})
                out_of_time = True
                break
            if not sol.ok:
                log.append({**entry, "accepted": False})
                if restore:
                    failure = ("infeasible" if sol.status == "infeasible" else "solver_failed",
                               f"the restoration QP (limits{', joint goal' if gq is not None else ''} and the executed "
                               f"prefix, no trust box) is {sol.status} ({sol.raw_status})")
                    break
                trust *= cfg.trust_shrink
                y_warm = None
                if trust < cfg.trust_region_min_rad:
                    break
                continue
            y_warm = sol.y
            x_new = st.trajectory(sol.x, qe)
            ev_new = self._evaluate(x_new, obs, n_fixed, until, t_end=t_end)
            if ev_new is None:  # the budget ran out before the candidate could be checked: dropped
                log.append({**entry, "accepted": False, "unchecked": True})
                out_of_time = True
                break
            cert_new, _ = certify_trajectory(self.geometry, x_new, obs, n_fixed, tp_cert, cfg, ev_new, outer=False,
                                             goal_q=gq)
            merit_new = self._merit(st, x_new, prop, ev_new, tp, mode, scale)
            z = sol.x
            predicted = st.cost(x_new, prop) + cfg.w_collision_slack * float(z[st.var["collision_slack"]].sum()) \
                + scale * cfg.w_target_slack * float(z[st.var["target_slack"]].sum())
            # the rows may include contacts that x_k's own samples missed (rows carried over from a
            # rejected step): measure x_k on the QP's model too, so the predicted decrease is not negative
            ref = max(merit_k, self._model_at(st, xk, prop, lin, mode, scale))
            dec_pred = ref - predicted
            dec_act = ref - merit_new
            ratio = dec_act / dec_pred if dec_pred > 1e-12 else (1.0 if dec_act >= -1e-12 else -1.0)
            step = float(np.max(np.abs(x_new - xk)))
            restore_step = restore
            if restore:
                accept = True
            else:
                accept = ratio >= cfg.accept_ratio or (cert_new.certified and dec_act >= -1e-9)
                if ratio < 0.25:  # shrink from the step actually taken, so the next QP differs
                    trust = min(trust, step) * cfg.trust_shrink
                elif ratio > 0.75 and step >= 0.99 * trust:
                    trust = min(trust * cfg.trust_grow, cfg.trust_region_max_rad)
            log.append({**entry, "accepted": bool(accept), "merit": merit_new, "merit_before": merit_k,
                        "predicted": predicted, "ratio": float(ratio), "step_rad": step,
                        "certified": cert_new.certified, "min_clearance_m": cert_new.min_clearance_m})
            if self._better(cert_new, merit_new, best):
                best = (x_new, cert_new, merit_new)
            if accept:
                xk, evk, certk, merit_k = x_new, ev_new, cert_new, merit_new
                restore = False
                ev_rejected = None
            else:
                ev_rejected = ev_new
            if cert_new.certified and cfg.stop_when_certified:
                break
            if accept and (step < cfg.step_tol_rad or (not restore_step and 0.0 <= dec_act <= 1e-4 * max(1.0, abs(merit_k)))):
                break  # converged: no move, or no real progress
            if trust < cfg.trust_region_min_rad:
                break
        return best, log, solve_times, statuses, failure, out_of_time, n_iter

    @staticmethod
    def _better(cert: Certificate, merit: float, best) -> bool:
        _, cb, mb = best
        k, kb = cert.rank(), cb.rank()  # certified, then safe (clear but off target), then violation
        if k[:2] != kb[:2]:
            return k[:2] < kb[:2]
        if not cert.certified and abs(cert.violation - cb.violation) > 1e-12:
            return cert.violation < cb.violation
        return merit < mb

    def _result(self, q, cert: Certificate, status, message, n_iter, t_start, solve_times, statuses, prop_cert,
                n_fixed, log, target_blocked=None, target_ik_clear=None, out_of_time=False) -> RefineResult:
        return RefineResult(
            q=np.array(q, copy=True), status=status, message=message, certified=cert.certified,
            collision_free=cert.collision_free, within_limits=cert.within_limits,
            within_outer_limits=cert.within_outer_limits, target_reached=cert.target_reached,
            min_clearance_m=cert.min_clearance_m, min_clearance_time=cert.min_clearance_time,
            path_clearance_lb_m=cert.path_clearance_lb_m, target_pos_err_m=cert.target_pos_err_m,
            target_ang_err_rad=cert.target_ang_err_rad, iterations=n_iter, time_s=time.perf_counter() - t_start,
            solve_times_s=tuple(solve_times), limit_report=cert.limit_report,
            outer_limit_report=cert.outer_limit_report, proposal_certified=bool(prop_cert), n_fixed=n_fixed,
            solver=self.config.solver, qp_statuses=tuple(statuses), log=tuple(log), certificate=cert,
            target_blocked=target_blocked, target_ik_clear=target_ik_clear, out_of_time=bool(out_of_time),
            goal_reached=cert.goal_reached)


# ---------------------------------------------------------------------------- module functions
_REFINERS: OrderedDict = OrderedDict()


def get_refiner(config: RefineConfig | None = None, robot: RobotModel | None = None,
                spheres: SphereModel | None = None) -> Refiner:
    """A cached :class:`Refiner` for this configuration, robot and sphere model (so workspaces are reused)."""
    cfg = RefineConfig() if config is None else config
    if not isinstance(cfg, RefineConfig):
        raise OutOfRangeError("config", f"expected a RefineConfig, got {type(cfg).__name__}")
    robot = load_panda() if robot is None else robot
    spheres = load_sphere_model("panda") if spheres is None else spheres
    key = (_config_key(cfg), id(robot), hash(spheres))
    r = _REFINERS.get(key)
    if r is None or r.robot is not robot:
        r = Refiner(cfg, robot, spheres)
        _REFINERS[key] = r
        while len(_REFINERS) > 8:
            _REFINERS.popitem(last=False)
    else:
        _REFINERS.move_to_end(key)
    return r


def refine(proposal, obstacles, *, q_executed=None, target_pose=None, goal_q=None, config: RefineConfig | None = None,
           robot: RobotModel | None = None, spheres: SphereModel | None = None,
           deadline: float | None = None, collision_horizon: int | None = None) -> RefineResult:
    """Make a proposal collision-free and executable by SCP, and say truthfully whether it is.

    Args:
        proposal: (T, 7) rad (T = 34 for a phase), within the joint position limits. Rows before
            ``len(q_executed)`` are replaced by the executed steps.
        obstacles: (T, N, 4) world spheres (x, y, z, r) m per step — observed rows and a forecast
            (:mod:`hybrid_planner.forecast`) for the rest — or (N, 4) for static ones.
        q_executed: (n, 7) rad, the steps already executed (row n-1 is the current state), held fixed;
            default the proposal's first row (n = 1, planning at the phase start).
        target_pose: (7,) (x, y, z, w, i, j, k): the terminal pose, linearised with the frame Jacobian.
        goal_q: (7,) rad: the last step equals this joint goal (e.g. from IK): the QP holds it as an
            equality and the certificate checks it (within ``config.goal_tol_rad``). With
            ``target_pose`` too, both are goals and a certified plan meets both; when the pose of
            ``goal_q`` is outside the target tolerance of ``target_pose`` the plan still pursues
            ``goal_q`` and is not certified (``status="uncertified_target"``, the message says they
            disagree).
        config: :class:`RefineConfig`.
        robot, spheres: the robot and its sphere model (default the Panda's).
        deadline: absolute end of the call's budget in ``time.perf_counter()`` seconds (with
            ``config.max_time_s`` the earlier one counts). A hard bound (measured by
            ``benchmarks/bench_deadline.py``: p99 overrun within 10 % of the budget + 5 ms): no
            step — path evaluation, QP set-up, iteration, IK restart, fallback, the final report —
            starts when it would likely end after it (running estimates of each step's cost, kept per
            refiner), the path evaluations and OSQP's solves stop at it, and the best trajectory
            checked so far is returned with ``out_of_time=True``. When not even the proposal's path
            could be checked in time, the proposal is returned with ``collision_free=False`` and a
            message saying so: nothing is certified that was not checked. Without a budget nothing of
            this runs: results are exactly those of a call with no deadline.
        collision_horizon: the last step (index) whose clearance is enforced and certified (>= the
            first planned step; None: every step to the end). A receding-horizon planner replans long
            before the far steps are reached; beyond the horizon the forecast is not trusted and the
            plan is free. The certificate's collision claim then covers the steps up to it only.

    Returns:
        :class:`RefineResult`. Its flags come from :func:`certify` on the returned trajectory, never
        from the solver; a failure returns the best iterate (or the proposal), flagged, with a message.

    Raises:
        InputError: wrong shapes, NaN, complex numbers, joints outside the position limits, negative
            radii; :class:`~hybrid_planner.errors.CapExceededError` for more than
            :data:`MAX_OBSTACLE_SPHERES` obstacle spheres per step.
    """
    t_start = time.perf_counter()  # max_time_s counts from the call, finding the refiner included
    return get_refiner(config, robot, spheres).refine(proposal, obstacles, q_executed=q_executed,
                                                      target_pose=target_pose, goal_q=goal_q, deadline=deadline,
                                                      collision_horizon=collision_horizon, _t_start=t_start)


def certify(q, obstacles, *, n_fixed: int = 1, target_pose=None, goal_q=None, config: RefineConfig | None = None,
            robot: RobotModel | None = None, spheres: SphereModel | None = None,
            collision_horizon: int | None = None, deadline: float | None = None) -> Certificate:
    """Independent certificate of a trajectory ``q (T, 7)`` (any finite joints; nothing raises for violations).

    Checks steps ``n_fixed - 1 .. T-1`` (and the finite differences involving steps >= n_fixed) for
    clearance >= ``config.margin_m`` against ``obstacles`` at the steps and adaptive samples between
    them, a proven clearance bound along the whole path, ``config.limits``, the terminal pose error
    against ``target_pose`` (or the pose of ``goal_q``), and, with ``goal_q``, the last configuration
    within ``config.goal_tol_rad`` of it: every goal given is checked. With ``collision_horizon`` the
    clearance is checked up to that step only (see :func:`refine`). At most
    :data:`MAX_OBSTACLE_SPHERES` obstacle spheres per step. With ``deadline`` (``time.perf_counter()``
    seconds) the check stops there: a path not evaluated in full by then gets a certificate that is not
    collision-free (its reasons say it was not checked), never one that claims more than was checked.
    """
    return get_refiner(config, robot, spheres).certify(q, obstacles, n_fixed=n_fixed, target_pose=target_pose,
                                                       goal_q=goal_q, collision_horizon=collision_horizon,
                                                       deadline=deadline)


def build_refinement_qp(proposal, obstacles, *, q_executed=None, target_pose=None, goal_q=None, iterate=None,
                        trust_region_rad: float | None = None, config: RefineConfig | None = None,
                        robot: RobotModel | None = None, spheres: SphereModel | None = None) -> RefinementQP:
    """The QP that :func:`refine` solves at one iterate (default: the proposal), for inspection.

    Same arguments as :func:`refine`, plus ``iterate (T, 7)`` (the linearisation point) and
    ``trust_region_rad`` (default ``config.trust_region_rad``; ``inf`` for none). Returns a
    :class:`~hybrid_planner.refinement.qp.RefinementQP` whose ``qp`` can be handed to any backend
    (:func:`hybrid_planner.solvers.make_backend`).
    """
    return get_refiner(config, robot, spheres).build_qp(proposal, obstacles, q_executed=q_executed,
                                                        target_pose=target_pose, goal_q=goal_q, iterate=iterate,
                                                        trust_region_rad=trust_region_rad)

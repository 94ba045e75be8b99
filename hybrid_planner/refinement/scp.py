"""The refiner: sequential convex programming around a proposal, with an honest certificate.

:class:`Refiner` holds one configuration's robot, sphere geometry, QP workspaces (one per problem
shape, set up once and updated in place) and the running cost estimates of its steps
(:class:`~hybrid_planner.refinement.budget.StepCosts`); :meth:`Refiner.refine` runs the refinement
pipeline (:mod:`hybrid_planner.refinement.pipeline`). The parts, one job each:

* :mod:`~hybrid_planner.refinement.problem` — the inputs validated, the budget, the occupied-target bound;
* :mod:`~hybrid_planner.refinement.scp_run` — one SCP run (linearise, solve, accept or reject, trust box);
* :mod:`~hybrid_planner.refinement.strategies` — the start repair and the fallbacks, one signature each;
* :mod:`~hybrid_planner.refinement.state` — what they hand each other, and the certificate ranking;
* :mod:`~hybrid_planner.refinement.pipeline` — the order they run in, under one deadline, and the report.

The module functions :func:`refine`, :func:`certify` and :func:`build_refinement_qp` use a cached
refiner per configuration (:func:`get_refiner`).
"""

from __future__ import annotations

import time
from collections import OrderedDict
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._validate import as_array, check_int_in
from ..errors import InputError, OutOfRangeError, ShapeError
from ..robot import RobotModel, load_panda
from ..robot.limits import N_JOINTS
from ..robot.pose import validate_pose
from ..robot.spheres import SphereModel, load_sphere_model
from ..solvers.base import QPBackend, QPData, make_backend
from .budget import StepCosts, eval_units
from .certificate import Certificate, certify_trajectory
from .config import RefineConfig, RefineResult
from .geometry import PathEvaluation, SphereGeometry
from .pipeline import refine_problem
from .problem import (
    MAX_OBSTACLE_SPHERES,
    check_deadline,
    check_horizon,
    check_obstacles,
    check_problem,
    target_mode,
    unchecked_certificate,
)
from .qp import QPStructure, RefinementQP, linearize

__all__ = ["Refiner", "refine", "certify", "build_refinement_qp", "get_refiner", "MAX_OBSTACLE_SPHERES"]


def _config_key(cfg: RefineConfig) -> tuple[tuple[str, Any], ...]:
    out = []
    for k, v in cfg.__dict__.items():
        if hasattr(v, "to_dict"):
            d = v.to_dict()
            v = tuple((kk, tuple(vv) if isinstance(vv, list) else vv) for kk, vv in d.items())
        out.append((k, v))
    return tuple(out)


_GEOMETRIES: OrderedDict[tuple[int, int, str], SphereGeometry] = OrderedDict()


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
        spheres: :class:`~hybrid_planner.robot.spheres.SphereModel` of the robot (default ``"panda"``).
    """

    def __init__(self, config: RefineConfig | None = None, robot: RobotModel | None = None,
                 spheres: SphereModel | None = None) -> None:
        cfg = RefineConfig() if config is None else config
        if not isinstance(cfg, RefineConfig):
            raise OutOfRangeError("config", f"expected a RefineConfig, got {type(cfg).__name__}")
        self.config = cfg
        self.robot = load_panda() if robot is None else robot
        self.spheres = load_sphere_model("panda") if spheres is None else spheres
        self.geometry = _geometry(self.robot, self.spheres, cfg.geometry_backend)
        self._workspaces: OrderedDict[tuple[int, int, str], dict[str, Any]] = OrderedDict()
        #: running cost estimates of the budgeted steps (see :class:`~hybrid_planner.refinement.budget.StepCosts`)
        self.costs = StepCosts()

    # ------------------------------------------------------------------ services of the pipeline
    def _mode(self, target_pose: np.ndarray | None, goal_q: np.ndarray | None) -> str:
        return target_mode(target_pose, goal_q)

    def _workspace(self, T: int, n_fixed: int, mode: str) -> dict[str, Any]:
        """The workspace ``{"structure": QPStructure, "backend": None | backend}`` of a problem shape
        (built on first use, at most 64 kept)."""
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

    def _backend(self, ws: dict[str, Any], qp_data: QPData) -> tuple[QPBackend, bool]:
        """The workspace's solver backend, set up with ``qp_data`` on first use. Returns (backend, fresh)."""
        cfg = self.config
        if ws["backend"] is None:
            t0 = time.perf_counter()
            backend = ws["backend"] = make_backend(cfg.solver, tolerance=cfg.tolerance, max_iter=cfg.solver_max_iter,
                                                   polish=cfg.polish, reset_rho=cfg.reset_rho)
            backend.setup(qp_data)
            self.costs.note("setup", time.perf_counter() - t0, ws["structure"].T)
            return backend, True
        return ws["backend"], False

    def _evaluate(self, q: np.ndarray, obstacles: np.ndarray, n_fixed: int, until: int | None = None, *,
                  full: bool = False, t_end: float = np.inf) -> PathEvaluation | None:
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
                            eval_units(ev.n_samples, obstacles.shape[1], end, self.geometry.n_spheres),
                            size=obstacles.shape[1])
        return ev

    def _eval_fits(self, n_obstacles: int, end: int, n_fixed: int, t_end: float, factor: float = 1.0) -> bool:
        """Whether ``factor`` times the first round of a path evaluation (every step from ``n_fixed - 1``
        to ``end - 1``) likely ends by ``t_end``."""
        if not np.isfinite(t_end):
            return True
        samples = (end - n_fixed) * self.config.min_substeps + 1
        need = factor * self.costs("eval", eval_units(samples, n_obstacles, end, self.geometry.n_spheres),
                                   size=n_obstacles)
        return time.perf_counter() + need <= t_end

    # ------------------------------------------------------------------ public
    def certify(self, q: ArrayLike, obstacles: ArrayLike, *, n_fixed: int = 1, target_pose: ArrayLike | None = None,
                goal_q: ArrayLike | None = None, collision_horizon: int | None = None,
                deadline: float | None = None) -> Certificate:
        """The certificate of any finite trajectory ``q (T, 7)`` (see :func:`certify`)."""
        arr = as_array("q", q, (None, N_JOINTS))
        if arr.shape[0] < 2:
            raise ShapeError("q", f"needs at least 2 steps, got shape {arr.shape}")
        check_int_in("n_fixed", n_fixed, 1, arr.shape[0] - 1)
        obs = check_obstacles(obstacles, arr.shape[0])
        tp = None if target_pose is None else validate_pose("target_pose", target_pose)
        gq = None if goal_q is None else as_array("goal_q", goal_q, (N_JOINTS,))
        if tp is None and gq is not None:
            tp = self.robot.ee_pose(gq, check_limits=False)
        until = check_horizon(collision_horizon, int(n_fixed), arr.shape[0])
        if deadline is not None:
            check_deadline(deadline)
            ev = self._evaluate(arr, obs, int(n_fixed), until, full=True, t_end=float(deadline))
            if ev is None or ev.out_of_time:  # not checked in full by the deadline: nothing claimed
                return unchecked_certificate(self.geometry, arr, obs, int(n_fixed), tp, self.config, gq)
        else:
            ev = None if until is None else self._evaluate(arr, obs, int(n_fixed), until, full=True)
        cert, _ = certify_trajectory(self.geometry, arr, obs, int(n_fixed), tp, self.config, ev, goal_q=gq)
        return cert

    def build_qp(self, proposal: ArrayLike, obstacles: ArrayLike, *, q_executed: ArrayLike | None = None,
                 target_pose: ArrayLike | None = None, goal_q: ArrayLike | None = None,
                 iterate: ArrayLike | None = None, trust_region_rad: float | None = None) -> RefinementQP:
        """The QP of one SCP iteration linearised at ``iterate`` (default: the proposal), for inspection."""
        prop, qe, obs, tp, gq = check_problem(self.robot, proposal, obstacles, q_executed, target_pose, goal_q)
        T, n_fixed = prop.shape[0], qe.shape[0]
        mode = self._mode(tp, gq)
        x = prop.copy()
        if iterate is not None:
            x = as_array("iterate", iterate, prop.shape).copy()
        x[:n_fixed] = qe
        st = QPStructure(T, n_fixed, self.config.pairs_per_interval, mode, self.config)
        consts = st.call_constants(prop, qe)
        ev = self._evaluate(x, obs, n_fixed)
        assert ev is not None  # no budget: every step is measured
        lin = linearize(self.geometry, ev, n_fixed, st.K, self.config, x, tp, mode, obs)
        trust = self.config.trust_region_rad if trust_region_rad is None else float(trust_region_rad)
        Ax, l, u = st.values(consts, x, trust, lin, gq)
        return RefinementQP(st.qp(consts, Ax, l, u), dict(st.var), dict(st.rows), n_fixed, st.K, mode, x, trust, lin,
                            qe.copy(), st)

    def refine(self, proposal: ArrayLike, obstacles: ArrayLike, *, q_executed: ArrayLike | None = None,
               target_pose: ArrayLike | None = None, goal_q: ArrayLike | None = None,
               deadline: float | None = None, collision_horizon: int | None = None,
               stop_when_blocked_safe: bool | None = None, _t_start: float | None = None) -> RefineResult:
        """Refine ``proposal (T, 7)`` against ``obstacles (T, N, 4)`` (see :func:`refine`);
        ``stop_when_blocked_safe`` overrides the config's for this call (None: the config's)."""
        t_start = time.perf_counter() if _t_start is None else _t_start  # max_time_s counts from here
        if deadline is not None:
            check_deadline(deadline)
        t_end = np.inf if deadline is None else float(deadline)
        if self.config.max_time_s is not None:
            t_end = min(t_end, t_start + self.config.max_time_s)
        if stop_when_blocked_safe is not None and not isinstance(stop_when_blocked_safe, (bool, np.bool_)):
            raise InputError("stop_when_blocked_safe", f"expected True, False or None, got {stop_when_blocked_safe!r}")
        return self._refine(proposal, obstacles, q_executed, target_pose, goal_q, t_start, t_end, collision_horizon,
                            stop_when_blocked_safe)

    def _refine(self, proposal: ArrayLike, obstacles: ArrayLike, q_executed: ArrayLike | None,
                target_pose: ArrayLike | None, goal_q: ArrayLike | None, t_start: float,
                t_end: float = np.inf, horizon: int | None = None,
                settle_blocked: bool | None = None) -> RefineResult:
        """:meth:`refine` with the call's start time and end of budget (a nested re-plan shares its
        caller's budget): the pipeline of :mod:`hybrid_planner.refinement.pipeline`."""
        return refine_problem(self, proposal, obstacles, q_executed, target_pose, goal_q, t_start, t_end, horizon,
                              settle_blocked)


# ---------------------------------------------------------------------------- module functions
_REFINERS: OrderedDict[tuple[tuple[tuple[str, Any], ...], int, int], Refiner] = OrderedDict()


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


def refine(proposal: ArrayLike, obstacles: ArrayLike, *, q_executed: ArrayLike | None = None,
           target_pose: ArrayLike | None = None, goal_q: ArrayLike | None = None, config: RefineConfig | None = None,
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


def certify(q: ArrayLike, obstacles: ArrayLike, *, n_fixed: int = 1, target_pose: ArrayLike | None = None,
            goal_q: ArrayLike | None = None, config: RefineConfig | None = None,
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


def build_refinement_qp(proposal: ArrayLike, obstacles: ArrayLike, *, q_executed: ArrayLike | None = None,
                        target_pose: ArrayLike | None = None, goal_q: ArrayLike | None = None,
                        iterate: ArrayLike | None = None, trust_region_rad: float | None = None,
                        config: RefineConfig | None = None, robot: RobotModel | None = None,
                        spheres: SphereModel | None = None) -> RefinementQP:
    """The QP that :func:`refine` solves at one iterate (default: the proposal), for inspection.

    Same arguments as :func:`refine`, plus ``iterate (T, 7)`` (the linearisation point) and
    ``trust_region_rad`` (default ``config.trust_region_rad``; ``inf`` for none). Returns a
    :class:`~hybrid_planner.refinement.qp.RefinementQP` whose ``qp`` can be handed to any backend
    (:func:`hybrid_planner.solvers.make_backend`).
    """
    return get_refiner(config, robot, spheres).build_qp(proposal, obstacles, q_executed=q_executed,
                                                        target_pose=target_pose, goal_q=goal_q, iterate=iterate,
                                                        trust_region_rad=trust_region_rad)

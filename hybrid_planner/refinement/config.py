"""Settings and result of the QP refinement."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Generic, TypeVar, overload

import numpy as np

from .._validate import check_choice, check_int_in, check_positive_int, check_range
from ..errors import OutOfRangeError
from ..robot.limits import DATASHEET_LIMITS, DT, PLANNING_LIMITS, JointLimits
from ..smoothness import LimitReport
from ..solvers.base import SOLVER_CHOICES

if TYPE_CHECKING:
    from .certificate import Certificate

__all__ = ["RefineConfig", "RefineResult", "REFINE_STATUSES", "TARGET_MODES", "ROW_GROUPINGS"]

#: Every status a :class:`RefineResult` can carry; only ``"certified"`` has ``certified=True``.
REFINE_STATUSES = (
    "certified",               # collision-free with margin, within all limits, target reached
    "uncertified_collision",   # best iterate closer than the margin to an obstacle (or contact between samples)
    "uncertified_limits",      # best iterate breaks a joint, velocity, acceleration or jerk limit
    "uncertified_target",      # safe and within limits, but the target pose is not reached within tolerance
    "infeasible",              # the convex part (limits, fixed prefix, joint goal) admits no trajectory
    "solver_failed",           # the QP solver failed on the first QP; the proposal is returned, flagged
)

#: Which sphere pairs compete for an interval's collision rows (see :class:`RefineConfig`).
ROW_GROUPINGS = ("link", "sphere")

#: How the target enters the QP: ``pose`` (terminal pose, linearised with the frame Jacobian, ℓ1-slack),
#: ``joint`` (last step equal to a joint goal, e.g. from IK), ``none`` (free end).
TARGET_MODES = ("pose", "joint", "none")


def _bool(name: str, v: object) -> None:
    if not isinstance(v, (bool, np.bool_)):
        raise OutOfRangeError(name, f"expected a bool, got {v!r}")


@dataclass(frozen=True)
class RefineConfig:
    """Settings of :func:`~hybrid_planner.refine.refine` (validated on construction).

    Cost (all terms in rad², differences taken at ``dt`` with the rest padding of
    :mod:`hybrid_planner.smoothness`, unscaled by ``dt``)::

        w_proposal |q - q_proposal|² + w_acceleration |Δ²q|² + w_jerk |Δ³q|²
        + w_collision_slack Σ s_collision (m) + w_target_slack Σ |s_target| (m, rad)

    Attributes:
        w_proposal, w_acceleration, w_jerk: cost weights (>= 0; w_proposal > 0).
        w_collision_slack: ℓ1 penalty per metre of collision-row slack (exact-penalty weight, > 0); ten
            times ``w_target_slack``: where the target cannot be reached clear of the obstacles (the
            other robot stands on it), the plan stays clear and misses the target.
        w_target_slack: ℓ1 penalty per metre / radian of target-row slack (> 0).
        margin_m: clearance (m, surface to surface) the certificate demands at every step and
            interpolated sample between steps.
        plan_margin_extra_m: added to ``margin_m`` in the QP rows, so that linearisation error
            and solver tolerance do not eat the certified margin.
        activation_distance_m: a sphere pair becomes a QP row when its clearance is below this (m).
        pairs_per_interval: fixed budget K of collision rows per interval between two steps
            (the K closest active candidates; rows of unused slots are kept with zero coefficients).
        row_grouping: what competes for the K rows of an interval: ``"link"`` (the worst sphere pair
            of each robot link, then the K worst links: few near-parallel rows) or ``"sphere"`` (the
            worst pair of each robot sphere). The merit's violation term sums over the same units.
        sample_spacing_m: between two steps the path is bisected wherever a segment could hide a
            clearance below the QP margin and the proven bound on the relative sphere motion over
            the segment (robot: arc length; obstacle: straight path and radius change) exceeds this
            (default: ``1.5 * margin_m``). Clearance >= margin at the samples then proves clearance
            >= margin - spacing / 2 (a quarter of the margin by default) along the whole path
            (see docs/refinement.md).
        min_substeps: uniform samples per interval to start from (1: the steps only; 2: also midpoints).
        max_bisections: a segment is halved at most this many times (finest sample spacing
            ``dt / (min_substeps * 2**max_bisections)``); a path still unresolved is not certified
            unless its proven bound clears anyway.
        trust_region_rad: initial trust-box half-width on every joint (rad).
        trust_region_min_rad, trust_region_max_rad: the box never leaves this range; below the
            minimum the SCP stops.
        trust_shrink, trust_grow: box factors after a poor (ratio < 0.25) / good (> 0.75) step.
        accept_ratio: a step is accepted when the true merit decrease is at least this fraction
            of the decrease the QP predicted.
        max_iterations: SCP iterations (QP solves) at most.
        max_time_s: optional wall-clock budget (s) of the whole refine call, from its start; when it
            runs out the best iterate so far is returned (flagged as usual). None (default): no budget — a budget
            makes results depend on the machine's speed, so it is off unless asked for.
        limits: limits enforced in the QP and certified (default cuRobo's :data:`PLANNING_LIMITS`).
        outer_limits: the outer bound also reported (default :data:`DATASHEET_LIMITS`); ``limits``
            must not be looser than it.
        limit_safety: the QP enforces ``limits * (1 - limit_safety)`` so solver tolerance cannot
            push the result over the certified limits.
        dt: step duration, s.
        rest_start, rest_end: the phase starts / ends at rest (rest padding of the differences).
        target_tol_pos_m, target_tol_ang_rad: the target counts as reached within these.
        goal_tol_rad: a joint goal (``goal_q``) counts as reached when no joint of the last
            configuration is further than this from it (rad, > 0). The QP holds the last step equal to
            the goal, so a refined plan meets it to the solver's tolerance; the certificate checks it.
        solver: one of :data:`~hybrid_planner.solvers.SOLVER_CHOICES`.
        solver_tolerance: primal/dual tolerance handed to the solver (None: the solver's entry in
            :data:`~hybrid_planner.solvers.DEFAULT_TOLERANCES` — 1e-4 for OSQP, which polishes, 1e-6
            for the interior-point solvers). The certificate never relies on it: the QP keeps
            ``limit_safety`` inside the limits and the result is checked afterwards.
        solver_max_iter: solver iteration limit.
        polish: OSQP polishing.
        reset_rho: OSQP: reset rho to its initial value before every solve within a call (the
            first solve of every call always starts from the initial rho, so calls do not depend
            on earlier calls).
        terminal_ik: in pose mode, when the proposal's last configuration is closer than the QP margin
            to the obstacles at the last step, solve collision-aware IK for the target (seeded at that
            configuration) and bend the proposal smoothly towards it before the SCP starts (the pose
            target otherwise pins the end to a blocked IK branch).
        target_push: when the best plan so far is safe (collision-free, within the limits) but misses
            a target that is not provably occupied, continue the SCP from it once with the target
            slack weight multiplied by this (>= 1; 1 turns it off): the l1 target penalty was not
            exact there. The result replaces the best plan only if it is certified, or safe and
            closer to certified, so safety never trades for the target.
        fallback_cold_start: when the SCP from the proposal ends uncertified (and not infeasible),
            run it once more from the minimum-jerk joint path between the current state and the
            proposal's end (same cost: still near the proposal), and keep the better result.
        stop_when_certified: stop at the first certified iterate (the refinement is a safety
            filter; set False to keep optimising the cost until the SCP converges).
        stop_when_blocked_safe: when the target is provably occupied at the last step
            (``RefineResult.target_blocked``: no plan that reaches it can be certified), stop at the first
            safe iterate (collision-free with margin, within the limits) and skip the cold-start fallback
            once a safe plan is known, instead of refining the approach on to the deadline.
            ``Refiner.refine(..., stop_when_blocked_safe=...)`` overrides it per call; :meth:`Planner.resume
            <hybrid_planner.planner.Planner.resume>` always refines on (its tries, between two replans, are
            where the approach gets closer).
        step_tol_rad: the SCP has converged when no joint moves more than this.
        geometry_backend: the path evaluation's narrowphase, one of
            :data:`~hybrid_planner.refinement.geometry.GEOMETRY_BACKENDS`: ``"auto"`` (numba when it
            is installed — ``pip install 'hybrid-planner[fast]'``, about half the evaluation time —
            else numpy), ``"numpy"``, ``"numba"``. They agree to rounding (1e-14 m).
    """

    w_proposal: float = 1.0
    w_acceleration: float = 2.0
    w_jerk: float = 2.0
    w_collision_slack: float = 500.0
    w_target_slack: float = 50.0
    margin_m: float = 0.01
    plan_margin_extra_m: float = 0.005
    activation_distance_m: float = 0.08
    pairs_per_interval: int = 4
    row_grouping: str = "link"
    sample_spacing_m: float | None = None
    min_substeps: int = 1
    max_bisections: int = 7
    trust_region_rad: float = 0.3
    trust_region_min_rad: float = 1e-3
    trust_region_max_rad: float = 0.3
    trust_shrink: float = 0.5
    trust_grow: float = 2.0
    accept_ratio: float = 0.1
    max_iterations: int = 10
    max_time_s: float | None = None
    limits: JointLimits = PLANNING_LIMITS
    outer_limits: JointLimits = DATASHEET_LIMITS
    limit_safety: float = 2e-3
    dt: float = DT
    rest_start: bool = True
    rest_end: bool = True
    target_tol_pos_m: float = 0.005
    target_tol_ang_rad: float = 0.05
    goal_tol_rad: float = 1e-3
    solver: str = "osqp"
    solver_tolerance: float | None = None
    solver_max_iter: int = 4000
    polish: bool = True
    reset_rho: bool = True
    stop_when_certified: bool = True
    stop_when_blocked_safe: bool = True
    terminal_ik: bool = True
    target_push: float = 10.0
    fallback_cold_start: bool = True
    step_tol_rad: float = 1e-5
    geometry_backend: str = "auto"

    def __post_init__(self) -> None:
        check_range("w_proposal", self.w_proposal, 0.0, lo_open=True)
        for f in ("w_acceleration", "w_jerk"):
            check_range(f, getattr(self, f), 0.0)
        for f in ("w_collision_slack", "w_target_slack"):
            check_range(f, getattr(self, f), 0.0, lo_open=True)
        check_range("margin_m", self.margin_m, 0.0, 0.5)
        check_range("plan_margin_extra_m", self.plan_margin_extra_m, 0.0, 0.5)
        check_range("activation_distance_m", self.activation_distance_m, self.margin_m + self.plan_margin_extra_m, 2.0,
                    lo_open=True)
        check_positive_int("pairs_per_interval", self.pairs_per_interval)
        check_choice("row_grouping", self.row_grouping, ROW_GROUPINGS)
        if self.sample_spacing_m is not None:
            check_range("sample_spacing_m", self.sample_spacing_m, 0.0, 1.0, lo_open=True)
        elif self.margin_m == 0.0:
            raise OutOfRangeError("sample_spacing_m", "must be given (> 0 m) when margin_m is 0")
        check_positive_int("min_substeps", self.min_substeps)
        check_int_in("max_bisections", self.max_bisections, 0, 12)
        check_range("trust_region_min_rad", self.trust_region_min_rad, 0.0, lo_open=True)
        check_range("trust_region_max_rad", self.trust_region_max_rad, self.trust_region_min_rad, 2 * math.pi)
        check_range("trust_region_rad", self.trust_region_rad, self.trust_region_min_rad, self.trust_region_max_rad)
        check_range("trust_shrink", self.trust_shrink, 0.0, 1.0, lo_open=True, hi_open=True)
        check_range("trust_grow", self.trust_grow, 1.0)
        check_range("accept_ratio", self.accept_ratio, 0.0, 1.0, hi_open=True)
        check_positive_int("max_iterations", self.max_iterations)
        if self.max_time_s is not None:
            check_range("max_time_s", self.max_time_s, 0.0, lo_open=True)
        for f in ("limits", "outer_limits"):
            if not isinstance(getattr(self, f), JointLimits):
                raise OutOfRangeError(f, f"expected a JointLimits, got {type(getattr(self, f)).__name__}")
        L, O = self.limits, self.outer_limits
        for f in ("v_max", "a_max", "j_max"):
            if np.any(getattr(L, f) > getattr(O, f) * (1 + 1e-12)):
                raise OutOfRangeError(f"limits.{f}", f"must not exceed outer_limits ({O.name}) {f}")
        if np.any(L.q_min < O.q_min - 1e-12) or np.any(L.q_max > O.q_max + 1e-12):
            raise OutOfRangeError("limits.q_min/q_max", f"must lie within outer_limits ({O.name})")
        check_range("limit_safety", self.limit_safety, 0.0, 0.5)
        check_range("dt", self.dt, 0.0, 10.0, lo_open=True)
        for f in ("rest_start", "rest_end", "polish", "reset_rho", "stop_when_certified", "stop_when_blocked_safe",
                  "fallback_cold_start", "terminal_ik"):
            _bool(f, getattr(self, f))
        check_range("target_push", self.target_push, 1.0, 1e4)
        check_range("target_tol_pos_m", self.target_tol_pos_m, 0.0, 1.0, lo_open=True)
        check_range("target_tol_ang_rad", self.target_tol_ang_rad, 0.0, math.pi, lo_open=True)
        check_range("goal_tol_rad", self.goal_tol_rad, 0.0, math.pi, lo_open=True)
        check_choice("solver", self.solver, SOLVER_CHOICES)
        if self.solver_tolerance is not None:
            check_range("solver_tolerance", self.solver_tolerance, 0.0, 1e-2, lo_open=True)
        check_positive_int("solver_max_iter", self.solver_max_iter)
        check_range("step_tol_rad", self.step_tol_rad, 0.0, lo_open=True)
        from .geometry import GEOMETRY_BACKENDS

        check_choice("geometry_backend", self.geometry_backend, GEOMETRY_BACKENDS)

    @property
    def tolerance(self) -> float:
        """The solver tolerance in effect."""
        from ..solvers.base import DEFAULT_TOLERANCES

        return DEFAULT_TOLERANCES[self.solver] if self.solver_tolerance is None else float(self.solver_tolerance)

    @property
    def spacing_m(self) -> float:
        """Largest relative sphere motion between certificate samples near obstacles (m)."""
        return 1.5 * self.margin_m if self.sample_spacing_m is None else float(self.sample_spacing_m)

    @property
    def path_margin_m(self) -> float:
        """Clearance the certificate proves along the whole path between samples: margin - spacing / 2, >= 0."""
        return max(0.0, self.margin_m - 0.5 * self.spacing_m)

    def replace(self, **changes: Any) -> RefineConfig:
        """A copy with some fields changed (validated)."""
        from dataclasses import replace

        return replace(self, **changes)


_T = TypeVar("_T")


class _FromCertificate(Generic[_T]):
    """An attribute of :class:`RefineResult` that is its certificate's attribute of the same name."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    @overload
    def __get__(self, obj: None, objtype: type | None = None) -> _FromCertificate[_T]: ...

    @overload
    def __get__(self, obj: RefineResult, objtype: type | None = None) -> _T: ...

    def __get__(self, obj: RefineResult | None, objtype: type | None = None) -> _T | _FromCertificate[_T]:
        if obj is None:
            return self
        return getattr(obj.certificate, self.name)


@dataclass(frozen=True)
class RefineResult:
    """Outcome of :func:`~hybrid_planner.refine.refine`.

    Every flag is computed from ``q`` by :func:`~hybrid_planner.refine.certify`, independently of
    the solver (sphere distances, finite differences, forward kinematics).

    Attributes:
        q: (T, 7) rad, the refined trajectory — or the best iterate when not certified (flagged).
        status: one of :data:`REFINE_STATUSES`.
        message: why, in words.
        certified: collision_free and within_limits and target reached (when there is a target) and at
            the joint goal (when ``goal_q`` was given).
        collision_free: clearance >= margin at every step and interpolated sample after the fixed
            prefix, and (proven by the sample spacing) no contact in between.
        within_limits: positions, velocities, accelerations and jerks within ``config.limits``.
        within_outer_limits: the same against ``config.outer_limits`` (the datasheet).
        target_reached: position and angle errors within tolerance; None without a target.
        goal_reached: the last step within ``config.goal_tol_rad`` of ``goal_q``; None without a joint goal.
        min_clearance_m: least sphere-pair clearance over the samples (m); +inf without obstacles.
        min_clearance_time: where it occurs, in steps (fractional between steps).
        path_clearance_lb_m: proven lower bound on the clearance along the whole joint-linear path.
        target_pos_err_m, target_ang_err_rad: terminal pose error (NaN without a target pose).
        iterations: QP solves.
        time_s: wall time of the whole call.
        solve_times_s: wall time of each QP solve.
        limit_report: :class:`~hybrid_planner.smoothness.LimitReport` against ``config.limits``.
        outer_limit_report: against ``config.outer_limits``.
        proposal_certified: whether the input itself already passed the certificate.
        n_fixed: executed steps held fixed (rows 0..n_fixed-1).
        solver: the backend used.
        qp_statuses: the normalised status of each QP solve.
        log: one dict per SCP iteration (trust region, merit, predicted/actual decrease, accepted).
        certificate: the full :class:`~hybrid_planner.refine.Certificate` of ``q``; the flags, clearances,
            errors and limit reports above are read from it (attributes, not stored twice).
        target_blocked: True when the obstacles at the last step provably occupy the target, so that
            no plan reaching it can be certified
            (:func:`~hybrid_planner.refinement.certificate.target_clearance_bound` below ``margin_m``);
            None without a target.
        target_ik_clear: whether collision-aware IK (seeded at the plan's end; two searches of 20
            restarts) found a configuration at the target clear of the obstacles at the last step by
            the QP margin.
            Searched when the proposal's end is blocked at the last step (``terminal_ik``) or when the
            result misses the target, unless ``target_blocked`` already proves that no such configuration
            exists; None when not searched. False is evidence, not proof, that the target is occupied
            (``target_blocked`` is the proof).
        out_of_time: the time budget (``max_time_s`` or the call's ``deadline``) ended the search
            before it finished: the result is the best iterate found by then.
    """

    q: np.ndarray
    status: str
    message: str
    certificate: Certificate
    iterations: int
    time_s: float
    solve_times_s: tuple[float, ...]
    proposal_certified: bool
    n_fixed: int
    solver: str
    qp_statuses: tuple[str, ...] = ()
    log: tuple[dict, ...] = field(default_factory=tuple)
    target_blocked: bool | None = None
    target_ik_clear: bool | None = None
    out_of_time: bool = False

    # the certificate's verdict, read from it (one source of truth: these are not stored twice)
    certified = _FromCertificate[bool]()
    collision_free = _FromCertificate[bool]()
    within_limits = _FromCertificate[bool]()
    within_outer_limits = _FromCertificate[bool]()
    target_reached = _FromCertificate["bool | None"]()
    goal_reached = _FromCertificate["bool | None"]()
    min_clearance_m = _FromCertificate[float]()
    min_clearance_time = _FromCertificate[float]()
    path_clearance_lb_m = _FromCertificate[float]()
    target_pos_err_m = _FromCertificate[float]()
    target_ang_err_rad = _FromCertificate[float]()
    limit_report = _FromCertificate[LimitReport]()
    outer_limit_report = _FromCertificate[LimitReport]()

    def summary(self) -> dict[str, Any]:
        """JSON-ready scalars (no arrays)."""
        return {
            "status": self.status, "message": self.message, "certified": self.certified,
            "collision_free": self.collision_free, "within_limits": self.within_limits,
            "within_outer_limits": self.within_outer_limits, "target_reached": self.target_reached,
            "min_clearance_m": self.min_clearance_m, "path_clearance_lb_m": self.path_clearance_lb_m,
            "target_pos_err_m": self.target_pos_err_m, "target_ang_err_rad": self.target_ang_err_rad,
            "iterations": self.iterations, "time_s": self.time_s, "solve_times_s": list(self.solve_times_s),
            "proposal_certified": self.proposal_certified, "n_fixed": self.n_fixed, "solver": self.solver,
            "target_blocked": self.target_blocked, "target_ik_clear": self.target_ik_clear,
            "out_of_time": self.out_of_time, "goal_reached": self.goal_reached,
        }

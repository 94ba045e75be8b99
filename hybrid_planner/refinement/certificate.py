"""The certificate: what a trajectory provably satisfies, computed without any solver.

* **Collision** (under the sphere model): clearance >= ``margin_m`` between every robot sphere
  and every obstacle sphere at every step after the fixed prefix and at every sample placed
  between steps, and a proven lower bound >= ``path_margin_m`` on the clearance along the whole
  joint-linear path (see :mod:`hybrid_planner.refinement.geometry`). Obstacles move linearly
  between their per-step positions.
* **Limits**: :func:`hybrid_planner.smoothness.check_limits` on every finite difference that
  involves a planned step (:func:`planned_limits`), with the rest padding at the phase start /
  end, against ``config.limits`` (and, reported, ``config.outer_limits``); positions of the
  planned steps.
* **Target**: terminal position and orientation error by forward kinematics.
* **Joint goal** (when the caller gave ``goal_q``): the last configuration within
  ``config.goal_tol_rad`` of ``goal_q`` on every joint. Every goal the caller gave is checked: with
  both ``target_pose`` and ``goal_q`` a certified plan meets both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from ..robot.limits import JointLimits
from ..robot.pose import quat_to_matrix
from ..smoothness import LimitReport, check_limits
from .config import RefineConfig
from .geometry import PathEvaluation, SphereGeometry

if TYPE_CHECKING:
    from ..robot import RobotModel

__all__ = ["Certificate", "SafetyAssumption", "certify_trajectory", "planned_limits", "target_clearance_bound"]


@dataclass(frozen=True)
class SafetyAssumption:
    """What a certificate's collision claim assumes about the obstacles (the other robot).

    The certificate proves clearance against the obstacle spheres it was given; whether that means
    "safe" depends on how well they describe the other robot. This says what they were.

    Attributes:
        forecast: the forecast that made the obstacles: ``"committed"`` (the other arm's own
            committed plan), ``"library"``, ``"bounded"``, ``"constant_velocity"``, ``"static"``,
            ``"oracle"`` (the true future; evaluation only), a custom forecast's ``name``, or
            ``"given"`` (obstacles passed in directly).
        description: the assumption in words.
        first_step, last_step: the phase steps the claim covers (the current step to the last).
        hold_steps: steps after the phase during which the last configuration is also kept clear.
        margin_m: clearance at every step and sample (m).
        path_margin_m: clearance proven between samples (m).
        between_steps: how the other robot is taken to move between two forecast steps — on the arcs
            of a joint-linear motion, with the radii grown by their deviation from the straight lines
            the certificate interpolates (:mod:`hybrid_planner.arcs`), or on those straight lines.
    """

    forecast: str
    description: str
    first_step: int
    last_step: int
    hold_steps: int
    margin_m: float
    path_margin_m: float
    between_steps: str = "each sphere moves on the straight line between its positions at two steps"

    def __str__(self) -> str:
        return (f"clear by {self.margin_m * 100:.2f} cm at the samples and {self.path_margin_m * 100:.2f} cm proven "
                f"between them over steps {self.first_step}..{self.last_step} (+{self.hold_steps} held), "
                f"if the other robot moves as the {self.forecast!r} forecast says: {self.description}; "
                f"between steps: {self.between_steps}")


@dataclass(frozen=True)
class Certificate:
    """What a trajectory satisfies (see the module docstring).

    Attributes:
        certified: collision_free and within_limits and (target_reached is not False) and
            (goal_reached is not False).
        collision_free, within_limits, within_outer_limits: the three checks.
        target_reached: None when there is no target.
        min_clearance_m, min_clearance_time: least sample clearance (m) and where (steps).
        path_clearance_lb_m: proven bound along the whole path (m).
        n_samples: collision samples used.
        target_pos_err_m, target_ang_err_rad: terminal errors (NaN without a target).
        limit_report, outer_limit_report: :class:`~hybrid_planner.smoothness.LimitReport`.
        reasons: one line per failed check.
        violation: a nonnegative score of how far from certified (0 when certified), to rank iterates.
        assumption: what the collision claim assumes about the obstacles (:class:`SafetyAssumption`;
            set by the planner, None when the obstacles were passed in directly). The stricter claim —
            safe against anything the other arm can do — is ``PlanResult.reachable``.
        goal_reached: the last configuration is within ``config.goal_tol_rad`` of the joint goal
            ``goal_q`` on every joint; None when no joint goal was given.
        goal_err_rad: the largest joint deviation of the last configuration from ``goal_q`` (rad; NaN
            without a joint goal).
    """

    certified: bool
    collision_free: bool
    within_limits: bool
    within_outer_limits: bool
    target_reached: bool | None
    min_clearance_m: float
    min_clearance_time: float
    path_clearance_lb_m: float
    n_samples: int
    target_pos_err_m: float
    target_ang_err_rad: float
    limit_report: LimitReport
    outer_limit_report: LimitReport
    reasons: tuple[str, ...]
    violation: float
    assumption: SafetyAssumption | None = None
    goal_reached: bool | None = None
    goal_err_rad: float = float("nan")

    @property
    def safe(self) -> bool:
        """Collision-free with the margin and within the limits (the target may be missed): what an
        executor may run when no certified plan exists."""
        return bool(self.collision_free and self.within_limits)

    def rank(self) -> tuple[bool, bool, float]:
        """Sort key, smaller is better: certified, then safe, then the violation score."""
        return (not self.certified, not self.safe, self.violation)

    def summary_lines(self) -> list[str]:
        """What it assumed and measured, one line each (for ``print(result)`` and the plan viewer):
        ``under: <the assumption>``, the least clearance, the final target error, ``not met: <reason>``."""
        a = self.assumption
        out = ["under: " + (str(a) if a is not None else "the obstacles as given (no forecast assumption recorded)")]
        if np.isfinite(self.min_clearance_m):
            out.append(f"least clearance: {self.min_clearance_m * 100:.2f} cm at step {self.min_clearance_time:.1f}; "
                       f"proven along the path: {self.path_clearance_lb_m * 100:.2f} cm")
        if np.isfinite(self.target_pos_err_m):
            out.append(f"final target error: {self.target_pos_err_m * 1e3:.2f} mm, "
                       f"{np.degrees(self.target_ang_err_rad):.2f} deg")
        out += ["not met: " + r for r in self.reasons]
        return out


def _interval_violation(ev: PathEvaluation, cfg: RefineConfig) -> float:
    """Σ over intervals of the margin shortfall at its worst sample plus the path-bound shortfall of its
    worst segment (m): comparable between iterates, whose adaptive sample sets differ."""
    if not np.all(np.isfinite(ev.sample_lb)):
        return 0.0
    nk = int(ev.interval.max()) + 1 if ev.interval.size else 0
    worst = np.full(nk, np.inf)
    np.minimum.at(worst, ev.interval, ev.sample_lb)
    total = float(np.maximum(cfg.margin_m - worst, 0.0).sum())
    if ev.seg_len.size:
        seg = 0.5 * (ev.sample_lb[:-1] + ev.sample_lb[1:] - ev.seg_len)
        wseg = np.full(nk, np.inf)
        np.minimum.at(wseg, ev.interval[:-1], seg)
        total += float(np.maximum(cfg.path_margin_m - wseg, 0.0).sum())
    return total


def _target_error(robot: RobotModel, q_last: np.ndarray, target_pose: np.ndarray) -> tuple[float, float]:
    """Position (m) and angle (rad) error of the end effector at ``q_last`` against ``target_pose``,
    from the frame transform (the angle as ``|log3(R* R^T)|``; no quaternion round trip)."""
    T = robot.frame_transforms(q_last, check_limits=False)
    pe = float(np.linalg.norm(T[:3, 3] - target_pose[:3]))
    ae = float(np.linalg.norm(pin.log3(quat_to_matrix(target_pose[3:7]) @ T[:3, :3].T)))
    return pe, ae


def planned_limits(q: np.ndarray, n_fixed: int, limits: JointLimits, cfg: RefineConfig) -> LimitReport:
    """:func:`~hybrid_planner.smoothness.check_limits` on the differences that involve a planned step.

    A k-th difference starting at row i involves rows i..i+k; it involves a planned step (row >=
    ``n_fixed``) when i >= n_fixed - k. So velocities are checked on rows n_fixed-1.., accelerations
    on n_fixed-2.., jerks on n_fixed-3.. (with the rest padding when a window reaches before the
    phase start, and at its end), and the three reports are combined. Differences among executed steps
    only are history, not part of the plan.
    """
    reports: dict[int, LimitReport] = {}
    cache: dict[tuple[int, bool], LimitReport] = {}
    for k in (1, 2, 3):
        start = n_fixed - k  # first (padded) row index of a difference that reaches a planned step
        pad = bool(start < 0 and cfg.rest_start)  # the padding's own all-zero differences are harmless
        key = (max(start, 0), pad)
        if key not in cache:  # at the phase start the three windows coincide
            cache[key] = check_limits(q[key[0]:], limits, cfg.dt, rest_start=pad, rest_end=cfg.rest_end)
        reports[k] = cache[key]
    v, a, j = reports[1], reports[2], reports[3]
    pos_ok = bool(np.all(q[n_fixed:] >= limits.q_min - 1e-6) and np.all(q[n_fixed:] <= limits.q_max + 1e-6))
    within = bool(pos_ok and v.violations_v == 0 and a.violations_a == 0 and j.violations_j == 0)
    return LimitReport(limits.name, v.max_abs_v, a.max_abs_a, j.max_abs_j, v.ratio_v, a.ratio_a, j.ratio_j,
                       v.violations_v, a.violations_a, j.violations_j, pos_ok, within)


@dataclass(frozen=True)
class _Verdict:
    """One check's failures: the reasons (one line each) and the violation terms it adds (summed in order).

    Attributes:
        reasons: why the check failed (empty when it passed).
        terms: its nonnegative contributions to ``Certificate.violation`` (m, limit-ratio excess, rad).
    """

    reasons: tuple[str, ...] = ()
    terms: tuple[float, ...] = ()


def _collision_verdict(ev: PathEvaluation, cfg: RefineConfig) -> tuple[bool, _Verdict]:
    """Collision-free: the least sample clearance >= ``margin_m`` and the proven path bound >=
    ``path_margin_m``; when not, the interval violation (:func:`_interval_violation`, m)."""
    mc, plb = ev.min_clearance, ev.path_lb
    sample_ok = mc >= cfg.margin_m
    path_ok = plb >= cfg.path_margin_m
    reasons = []
    if not sample_ok:
        reasons.append(f"clearance {mc:.4f} m at step {ev.min_time:.3f} is below the margin {cfg.margin_m} m")
    if not path_ok:
        reasons.append(f"proven path clearance {plb:.4f} m is below {cfg.path_margin_m:.4f} m between samples"
                       + ("" if ev.resolved else " (sampling not resolved: raise max_bisections)"))
    collision_free = bool(sample_ok and path_ok)
    terms = () if collision_free else (_interval_violation(ev, cfg),)
    return collision_free, _Verdict(tuple(reasons), terms)


def _limits_verdict(rep: LimitReport, q: np.ndarray, n_fixed: int, cfg: RefineConfig) -> _Verdict:
    """Why the planned steps of ``q (T, 7)`` break the planning limits (``rep``: their report): each
    difference order over its limit adds its largest ratio's excess, positions outside the joint
    range their largest excess (rad)."""
    if rep.within:
        return _Verdict()
    parts, terms = [], []
    for name, ratio, count in (("velocity", rep.ratio_v, rep.violations_v),
                               ("acceleration", rep.ratio_a, rep.violations_a),
                               ("jerk", rep.ratio_j, rep.violations_j)):
        if count:
            parts.append(f"{name} up to {ratio.max():.3f}x the limit ({count} entries)")
            terms.append(float(ratio.max() - 1.0))
    if not rep.position_ok:
        parts.append("joint positions outside their limits")
        lo = np.maximum(cfg.limits.q_min - q[n_fixed:], 0).max()
        hi = np.maximum(q[n_fixed:] - cfg.limits.q_max, 0).max()
        terms.append(float(max(lo, hi)))
    return _Verdict((f"breaks {rep.limits_name} limits: " + "; ".join(parts),), tuple(terms))


def _target_verdict(robot: RobotModel, q_last: np.ndarray, target_pose: np.ndarray | None,
                    cfg: RefineConfig) -> tuple[bool | None, float, float, _Verdict]:
    """Whether ``q_last (7,)`` reaches ``target_pose (7,)`` within the tolerances (None without a target),
    its position (m) and angle (rad) errors (NaN without), and the miss beyond the tolerances
    (m + 0.1 * rad)."""
    if target_pose is None:
        return None, float("nan"), float("nan"), _Verdict()
    p, a = _target_error(robot, q_last, target_pose)
    pe, ae = float(p), float(a)
    reached = bool(pe <= cfg.target_tol_pos_m and ae <= cfg.target_tol_ang_rad)
    if reached:
        return reached, pe, ae, _Verdict()
    reason = (f"target missed by {pe * 100:.2f} cm / {np.degrees(ae):.2f} deg "
              f"(tolerance {cfg.target_tol_pos_m * 100:.2f} cm / {np.degrees(cfg.target_tol_ang_rad):.2f} deg)")
    term = max(0.0, pe - cfg.target_tol_pos_m) + 0.1 * max(0.0, ae - cfg.target_tol_ang_rad)
    return reached, pe, ae, _Verdict((reason,), (term,))


def _goal_verdict(q_last: np.ndarray, goal_q: np.ndarray | None,
                  cfg: RefineConfig) -> tuple[bool | None, float, _Verdict]:
    """Whether ``q_last (7,)`` is within ``goal_tol_rad`` of the joint goal ``goal_q (7,)`` on every
    joint (None without a goal), its largest deviation (rad; NaN without) and the excess (rad)."""
    if goal_q is None:
        return None, float("nan"), _Verdict()
    dev = np.abs(q_last - goal_q)
    goal_err = float(dev.max())
    goal_reached = bool(goal_err <= cfg.goal_tol_rad)
    if goal_reached:
        return goal_reached, goal_err, _Verdict()
    j = int(np.argmax(dev))
    reason = (f"joint goal missed: the last configuration is {goal_err:.4f} rad from goal_q "
              f"(joint {j + 1}; tolerance {cfg.goal_tol_rad:g} rad)")
    return goal_reached, goal_err, _Verdict((reason,), (goal_err - cfg.goal_tol_rad,))


def certify_trajectory(geom: SphereGeometry, q: np.ndarray, obstacles: np.ndarray, n_fixed: int,
                       target_pose: np.ndarray | None, cfg: RefineConfig,
                       evaluation: PathEvaluation | None = None, *,
                       outer: bool = True, goal_q: np.ndarray | None = None) -> tuple[Certificate, PathEvaluation]:
    """Certificate of ``q (T, 7)`` (validated arrays; see :func:`hybrid_planner.refine.certify`).

    ``goal_q (7,)``: a joint goal the last configuration must meet within ``cfg.goal_tol_rad``
    (checked in addition to ``target_pose``).

    ``outer=False`` skips the (reported, never certified) outer-limit report: the SCP's intermediate
    certificates do not need it (its ``outer_limit_report`` is then the planning-limit report).
    """
    if evaluation is None:
        evaluation = geom.evaluate(q, obstacles, n_fixed, threshold=cfg.activation_distance_m,
                                   resolve_lb=cfg.path_margin_m, spacing=cfg.spacing_m,
                                   min_substeps=cfg.min_substeps, max_bisections=cfg.max_bisections)
    collision_free, collision = _collision_verdict(evaluation, cfg)
    rep = planned_limits(q, n_fixed, cfg.limits, cfg)
    outer_rep = planned_limits(q, n_fixed, cfg.outer_limits, cfg) if outer else rep
    limits = _limits_verdict(rep, q, n_fixed, cfg)
    reached, pe, ae, target = _target_verdict(geom.robot, q[-1], target_pose, cfg)
    goal_reached, goal_err, goal = _goal_verdict(q[-1], goal_q, cfg)
    verdicts = (collision, limits, target, goal)
    violation = 0.0
    for term in (t for v in verdicts for t in v.terms):  # in this order (float sums are not associative)
        violation += term
    certified = bool(collision_free and rep.within and reached is not False and goal_reached is not False)
    cert = Certificate(certified, collision_free, bool(rep.within), bool(outer_rep.within), reached,
                       float(evaluation.min_clearance), float(evaluation.min_time), float(evaluation.path_lb),
                       evaluation.n_samples, pe, ae, rep, outer_rep, tuple(r for v in verdicts for r in v.reasons),
                       float(violation), goal_reached=goal_reached, goal_err_rad=goal_err)
    return cert, evaluation


def target_clearance_bound(geometry: SphereGeometry, target_pose: np.ndarray, obstacles_last: np.ndarray,
                           config: RefineConfig) -> float:
    """Upper bound (m) on the last-step clearance of *any* configuration that reaches ``target_pose``.

    The spheres fixed in the end-effector frame (hand, fingers, link 7) are placed at the target
    pose. A configuration within the target tolerance moves each such sphere by at most
    ``target_tol_pos_m + target_tol_ang_rad * |c|`` (``c`` its centre in the end-effector frame),
    so no certified plan can exist when the bound is below ``config.margin_m``: the obstacles at the
    last step (``obstacles_last (N, 4)``) occupy the target. +inf without obstacles.
    """
    from ..robot.pose import transform_from_pose

    obs = np.asarray(obstacles_last, dtype=float).reshape(-1, 4)
    idx = geometry.ee_rigid
    if obs.shape[0] == 0 or idx.size == 0:
        return float("inf")
    T = transform_from_pose(np.asarray(target_pose, dtype=float))
    c = geometry.ee_rigid_centers
    p = c @ T[:3, :3].T + T[:3, 3]
    r = geometry.spheres.radii[idx]
    d = np.linalg.norm(p[:, None, :] - obs[None, :, :3], axis=-1) - r[:, None] - obs[None, :, 3]
    slack = config.target_tol_pos_m + config.target_tol_ang_rad * np.linalg.norm(c, axis=1)
    return float((d + slack[:, None]).min())


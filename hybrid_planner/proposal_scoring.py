"""Best-of-N: score a batch of proposals against the forecast before any QP is solved.

A diffusion policy draws ``n`` proposals in one batched call; this module ranks them with the
sphere geometry of the certificate so that the refinement (or, unrefined, the executor) starts from
the most promising one. Pure functions of arrays, vectorised over the proposals::

    from hybrid_planner.proposal_scoring import score_proposals

    scores = score_proposals(geometry, q, obstacles, n_fixed=1, target_pose=target, config=RefineConfig())
    best = scores.order[0]           # index of the best proposal; scores.total[best] its score

**The score** (smaller is better; every term is 0 for a proposal the certificate would pass at
its steps) of a trajectory ``q (T, 7)`` rad::

    total = w_c * collision + w_l * limits + w_t * target

* ``collision`` (m · steps): ``Σ_s max(0, margin_m - d_s)`` over the checked steps ``s`` (from
  ``n_fixed - 1`` to ``until``), ``d_s`` the least sphere clearance (surface to surface, m) between
  the robot at ``q[s]`` and the obstacle spheres of step ``s`` — the margin shortfall integrated over
  the horizon: deep and long penetrations cost more than a graze. Steps only: the certificate's
  samples between steps and its path bound are not scored (a score is a ranking, not a proof).
* ``limits`` (dimensionless): for velocity, acceleration and jerk, ``max(0, r - 1)`` of the largest
  ratio ``r`` = |difference| / limit over the differences that involve a planned step (with the rest
  padding at the phase ends), plus the largest excess (rad) of a planned position over its joint
  range — the certificate's own limit terms (:func:`hybrid_planner.refinement.certificate.planned_limits`).
* ``target`` (m): ``max(0, e_pos - tol_pos) + 0.1 max(0, e_ang - tol_ang)`` of the last step's end
  effector against ``target_pose`` (e_ang in rad), the certificate's target term; 0 without a target.

:class:`ScoreWeights` holds ``w_c, w_l, w_t`` (defaults 1 per m·step, 0.01 per unit of limit
excess, 0.1 per m of target miss: a 1 cm shortfall at one step outweighs a velocity at twice its
limit and a 10 cm target miss — the refinement repairs limits and targets easily, a proposal on the
wrong side of an obstacle rarely). Ties (e.g. every term 0) go to the larger least clearance, then
to the lower index, so the order is deterministic.

Cost: one compiled sphere-clearance pass (:class:`hybrid_planner.config_check.ConfigurationChecker`,
exact for the sphere model; numpy without numba) over ``n x K`` configurations, one batched end-effector
FK and the finite differences. ``benchmarks/bench_best_of_n.py`` times it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, cast

import numpy as np
from numpy.typing import ArrayLike

from ._validate import as_array, check_int_in
from .errors import InputError, OutOfRangeError, ShapeError
from .robot.limits import N_JOINTS, JointLimits

if TYPE_CHECKING:
    from .config_check import ConfigurationChecker
    from .refinement.config import RefineConfig
    from .robot import RobotModel
    from .robot.spheres import SphereModel

__all__ = ["ScoreWeights", "ProposalScores", "score_proposals", "step_clearances", "collision_shortfall",
           "limit_excess", "target_miss", "with_executed", "SELECT_MODES"]

#: ``Planner(select=...)``: ``"order"`` refines the proposals in the order drawn (the default),
#: ``"score"`` in the order of :func:`score_proposals`.
SELECT_MODES = ("order", "score")

_LIMIT_TOL = 1e-6  # relative, as smoothness.check_limits counts a violation
_POS_TOL = 1e-6  # rad, as certificate.planned_limits


class RobotSpheres(Protocol):
    """What the scoring needs of a geometry: the robot and its sphere model (a
    :class:`~hybrid_planner.refinement.geometry.SphereGeometry` has both)."""

    @property
    def robot(self) -> RobotModel: ...

    @property
    def spheres(self) -> SphereModel: ...


@dataclass(frozen=True)
class ScoreWeights:
    """Weights of the three score terms (see the module docstring).

    Attributes:
        collision: per m·step of margin shortfall (>= 0).
        limits: per unit of limit-ratio excess (>= 0).
        target: per m of target miss beyond the tolerance (>= 0).
    """

    collision: float = 1.0
    limits: float = 0.01
    target: float = 0.1

    def __post_init__(self) -> None:
        for name in ("collision", "limits", "target"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(v) or v < 0:
                raise OutOfRangeError(f"weights.{name}", f"expected a finite number >= 0, got {v!r}")
            object.__setattr__(self, name, float(v))


@dataclass(frozen=True, eq=False)
class ProposalScores:
    """The scores of ``n`` proposals (arrays (n,), one entry per proposal, in the order given).

    Attributes:
        total: the weighted score (smaller is better).
        collision: m·steps of margin shortfall over the checked steps.
        min_clearance: m, the least step clearance over the checked steps (+inf without obstacles).
        limits: limit-ratio excess (dimensionless; + rad of position excess).
        target: m of target miss beyond the tolerance (0 without a target).
        order: (n,) int, the proposals best first (total ascending, then min_clearance descending,
            then index).
        steps: (K,) int, the checked steps (rows of the trajectories).
        time_s: seconds the scoring took.
    """

    total: np.ndarray
    collision: np.ndarray
    min_clearance: np.ndarray
    limits: np.ndarray
    target: np.ndarray
    order: np.ndarray
    steps: np.ndarray
    time_s: float

    @property
    def best(self) -> int:
        """Index of the best proposal."""
        return int(self.order[0])

    def top(self, k: int | None) -> np.ndarray:
        """The ``k`` best indices, best first (all of them for None)."""
        if k is None:
            return self.order.copy()
        return self.order[:check_int_in("k", k, 1, None)].copy()


# ---------------------------------------------------------------------------- the terms
_CHECKERS: dict[tuple[int, int], tuple[RobotModel, SphereModel, ConfigurationChecker]] = {}


def _checker(robot: RobotModel, spheres: SphereModel) -> ConfigurationChecker:
    """A cached :class:`~hybrid_planner.config_check.ConfigurationChecker` for ``robot`` and ``spheres``."""
    key = (id(robot), id(spheres))
    hit = _CHECKERS.get(key)
    if hit is None or hit[0] is not robot or hit[1] is not spheres:
        from .config_check import ConfigurationChecker

        if len(_CHECKERS) >= 4:
            _CHECKERS.clear()
        hit = (robot, spheres, ConfigurationChecker(robot, spheres))
        _CHECKERS[key] = hit
    return hit[2]


def step_clearances(geometry: RobotSpheres, q: np.ndarray, obstacles: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """(n, K) m: least clearance between the robot spheres at ``q[:, steps]`` and the obstacle spheres
    ``obstacles[steps]`` (surface to surface; +inf without obstacles).

    Args:
        geometry: anything with ``robot`` and ``spheres`` (a
            :class:`~hybrid_planner.refinement.geometry.SphereGeometry`, the refiner's).
        q: (n, T, 7) rad.
        obstacles: (T, N, 4) m (x, y, z, r) per step.
        steps: (K,) int row indices into both.
    """
    n, K = q.shape[0], steps.size
    N = obstacles.shape[1]
    if N == 0 or K == 0 or n == 0:
        return np.full((n, K), np.inf)
    Q = np.ascontiguousarray(q[:, steps].reshape(n * K, N_JOINTS))
    ob = np.ascontiguousarray(np.broadcast_to(obstacles[steps][None], (n, K, N, 4)).reshape(n * K, N, 4))
    d = _checker(geometry.robot, geometry.spheres).min_clearance(Q, ob, check_limits=False)
    return np.asarray(d, dtype=float).reshape(n, K)


def collision_shortfall(clearance: np.ndarray, margin_m: float) -> np.ndarray:
    """(n,) m·steps: ``Σ_k max(0, margin_m - clearance[:, k])`` of ``clearance (n, K)`` m."""
    return np.maximum(margin_m - clearance, 0.0).sum(axis=1)


def _pad_rest(q: np.ndarray, start: bool, end: bool) -> np.ndarray:
    """``q (n, T, 7)`` with 2 copies of its first (``start``) and last (``end``) row: the rest padding
    of :func:`hybrid_planner.smoothness.pad_rest`, batched."""
    parts = ([np.repeat(q[:, :1], 2, axis=1)] if start else []) + [q] + ([np.repeat(q[:, -1:], 2, axis=1)] if end else [])
    return np.concatenate(parts, axis=1) if len(parts) > 1 else q


def limit_excess(q: np.ndarray, n_fixed: int, limits: JointLimits, dt: float, *, rest_start: bool = True,
                 rest_end: bool = True) -> np.ndarray:
    """(n,): the certificate's limit terms of ``q (n, T, 7)`` rad, batched.

    For k = 1, 2, 3 the k-th differences that involve a planned step (row >= ``n_fixed``) are taken
    from row ``n_fixed - k`` on (rest padding before the phase start when that row is < 0 and
    ``rest_start``, after the end when ``rest_end``), divided by ``dt**k`` s and by the limit; an order
    whose largest ratio exceeds ``1 + 1e-6`` adds ``ratio - 1``. Planned positions outside
    ``[q_min, q_max]`` (by more than 1e-6 rad) add their largest excess (rad).
    """
    lims = (limits.v_max, limits.a_max, limits.j_max)
    out = np.zeros(q.shape[0])
    for k in (1, 2, 3):
        start = n_fixed - k
        pad = bool(start < 0 and rest_start)
        x = np.diff(_pad_rest(q[:, max(start, 0):], pad, rest_end), k, axis=1) / dt**k
        if x.shape[1] == 0:
            continue
        ratio = (np.abs(x) / lims[k - 1]).max(axis=(1, 2))
        over = (np.abs(x) > lims[k - 1] * (1 + _LIMIT_TOL)).any(axis=(1, 2))
        out += np.where(over, ratio - 1.0, 0.0)
    planned = q[:, n_fixed:]
    lo = np.maximum(limits.q_min - planned, 0.0).max(axis=(1, 2), initial=0.0)
    hi = np.maximum(planned - limits.q_max, 0.0).max(axis=(1, 2), initial=0.0)
    pos_bad = ((planned < limits.q_min - _POS_TOL) | (planned > limits.q_max + _POS_TOL)).any(axis=(1, 2))
    return out + np.where(pos_bad, np.maximum(lo, hi), 0.0)


def target_miss(robot: RobotModel, q_last: np.ndarray, target_pose: np.ndarray | None, tol_pos_m: float,
                tol_ang_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The end effector at ``q_last (n, 7)`` rad against ``target_pose (7,)``.

    Returns:
        ``(miss (n,) m, pos_err (n,) m, ang_err (n,) rad)`` with ``miss = max(0, pos_err - tol_pos_m)
        + 0.1 max(0, ang_err - tol_ang_rad)`` (the certificate's target term); zeros and NaNs without
        a target. The angle is that of ``R_target R^T`` (from its trace).
    """
    n = q_last.shape[0]
    if target_pose is None:
        return np.zeros(n), np.full(n, np.nan), np.full(n, np.nan)
    from .robot.pose import quat_to_matrix

    T = np.asarray(robot.frame_transforms(q_last, check_limits=False)).reshape(n, 4, 4)
    pe = np.linalg.norm(T[:, :3, 3] - target_pose[:3], axis=1)
    Rt = quat_to_matrix(target_pose[3:7])
    tr = np.einsum("ij,nij->n", Rt, T[:, :3, :3])  # trace(Rt @ R^T)
    ae = np.arccos(np.clip(0.5 * (tr - 1.0), -1.0, 1.0))
    miss = np.maximum(pe - tol_pos_m, 0.0) + 0.1 * np.maximum(ae - tol_ang_rad, 0.0)
    return miss, pe, ae


# ---------------------------------------------------------------------------- inputs
def with_executed(proposals: ArrayLike, executed: ArrayLike, history_rows: int = 0,
                  limits: JointLimits | None = None) -> tuple[np.ndarray, np.ndarray]:
    """What the planner refines, batched: ``proposals (n, P, 7)`` rad with the ``history_rows`` (h)
    rows before the phase prepended and the executed rows in place.

    Args:
        proposals: (n, P, 7) rad, whole-phase proposals.
        executed: (h + t + 1, 7) rad: the ``h`` history rows, then the phase's executed rows 0..t
            (the planner's ``vstack([hist, obs.joints])``).
        history_rows: h >= 0.
        limits: clip to its positions when given (as the planner does, and reports, before refining).

    Returns:
        ``(q (n, h + P, 7) rad, clipped (n,) bool)`` with ``q[:, :h + t + 1] = executed``.
    """
    props = as_array("proposals", proposals, (None, None, N_JOINTS))
    ex = as_array("executed", executed, (None, N_JOINTS))
    h = check_int_in("history_rows", history_rows, 0, ex.shape[0] - 1)
    n, P = props.shape[0], props.shape[1]
    if ex.shape[0] - h > P:
        raise ShapeError("executed", f"has {ex.shape[0] - h} rows of the phase, more than the proposals' {P}")
    q = np.empty((n, h + P, N_JOINTS))
    q[:, h:] = props
    q[:, :ex.shape[0]] = ex
    clipped = np.zeros(n, dtype=bool)
    if limits is not None:
        outside = (q[:, ex.shape[0]:] < limits.q_min) | (q[:, ex.shape[0]:] > limits.q_max)
        clipped = cast(np.ndarray, outside.any(axis=(1, 2)))  # (n,): a 3-d array reduced over two axes
        q = np.clip(q, limits.q_min, limits.q_max)
    return q, clipped


def _check_steps(n_fixed: int, until: int | None, T: int) -> np.ndarray:
    n_fixed = check_int_in("n_fixed", n_fixed, 1, T)
    last = T - 1 if until is None else check_int_in("until", until, n_fixed - 1, T - 1, " or None (the last row)")
    return np.arange(n_fixed - 1, last + 1)


# ---------------------------------------------------------------------------- the score
def score_proposals(geometry: RobotSpheres, q: ArrayLike, obstacles: ArrayLike, *, n_fixed: int,
                    target_pose: ArrayLike | None = None, config: RefineConfig | None = None,
                    until: int | None = None, weights: ScoreWeights | None = None) -> ProposalScores:
    """Score ``n`` trajectories against the obstacles (see the module docstring for the terms).

    Args:
        geometry: the sphere geometry (anything with ``robot`` and ``spheres``; the planner passes its
            refiner's :class:`~hybrid_planner.refinement.geometry.SphereGeometry`).
        q: (n, T, 7) rad, the trajectories with their executed rows already in place (see
            :func:`with_executed`).
        obstacles: (T, N, 4) m obstacle spheres per row (the forecast; N may be 0).
        n_fixed: rows ``0..n_fixed-1`` are executed (1..T); clearance is scored from row ``n_fixed - 1``.
        target_pose: (7,) (x, y, z, w, i, j, k) or None.
        config: a :class:`~hybrid_planner.refinement.config.RefineConfig` for ``margin_m``, ``limits``,
            ``dt``, the rest padding and the target tolerances (default ``RefineConfig()``).
        until: the last row whose clearance is scored (the planner's receding horizon; None: the last).
        weights: :class:`ScoreWeights` (default ``ScoreWeights()``).

    Returns:
        :class:`ProposalScores`.

    Raises:
        ShapeError, NonFiniteError: ``q`` not (n, T, 7) finite with n >= 1, T >= 2, or ``obstacles``
            not (T, N, 4) finite, or ``target_pose`` not (7,).
        OutOfRangeError: ``n_fixed`` / ``until`` outside their ranges, negative radii, a non-unit quaternion.
        InputError: ``weights`` / ``config`` of the wrong type.
    """
    from .refinement.config import RefineConfig

    t0 = time.perf_counter()
    q = as_array("q", q, (None, None, N_JOINTS))
    if q.shape[0] < 1 or q.shape[1] < 2:
        raise ShapeError("q", f"expected (n, T, 7) with n >= 1 and T >= 2, got {q.shape}")
    T = q.shape[1]
    obst = as_array("obstacles", obstacles, (T, None, 4))
    if obst.size and np.any(obst[..., 3] < 0):
        raise OutOfRangeError("obstacles", "radii (column 3) must be >= 0 m")
    cfg = RefineConfig() if config is None else config
    if not isinstance(cfg, RefineConfig):
        raise InputError("config", f"expected a RefineConfig or None, got {type(cfg).__name__}")
    w = ScoreWeights() if weights is None else weights
    if not isinstance(w, ScoreWeights):
        raise InputError("weights", f"expected a ScoreWeights or None, got {type(w).__name__}")
    tp = None
    if target_pose is not None:
        tp = as_array("target_pose", target_pose, (7,))
        if abs(float(np.linalg.norm(tp[3:])) - 1.0) > 1e-6:
            raise OutOfRangeError("target_pose", "the quaternion (entries 3..6) must have unit norm")
    steps = _check_steps(n_fixed, until, T)
    d = step_clearances(geometry, q, obst, steps)
    coll = collision_shortfall(d, cfg.margin_m)
    lim = limit_excess(q, n_fixed, cfg.limits, cfg.dt, rest_start=cfg.rest_start, rest_end=cfg.rest_end)
    miss, _, _ = target_miss(geometry.robot, q[:, -1], tp, cfg.target_tol_pos_m, cfg.target_tol_ang_rad)
    total = w.collision * coll + w.limits * lim + w.target * miss
    dmin = d.min(axis=1) if d.shape[1] else np.full(q.shape[0], np.inf)
    order = np.lexsort((np.arange(q.shape[0]), -dmin, total))
    return ProposalScores(total, coll, dmin, lim, miss, order, steps, time.perf_counter() - t0)

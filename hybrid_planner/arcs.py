"""How far a real arm's collision spheres leave their chords between two steps.

A forecast gives the other arm's spheres at the steps; the refinement and its certificate move
each obstacle sphere on the straight line (the chord) between its positions at two steps. A
real arm moves joint-linearly between steps — as the evaluation's ghost and a position-controlled
Panda do — and then its links turn on arcs: with joint 1 at the datasheet speed a sphere 0.8 m
out leaves its chord by 4.7 mm in one 0.1 s step, more than the 2.5 mm the certificate proves
between its samples. This module bounds that deviation so that forecasts can grow their radii
by it, and the certificate's claim holds for the real arm and not only for the chords.

**The bound.** For a joint-linear interval ``q(s) = q_a + s Δ`` (``s`` in [0, 1]) a sphere centre
``p(s)`` differs from its chord ``c(s) = (1 - s) p(0) + s p(1)`` by ``e(s) = p(s) - c(s)``, with
``e(0) = e(1) = 0`` and ``e'' = p''``. For a revolute chain,
``p' = Σ_j Δ_j ω_j × (p - o_j)`` and differentiating once more (``ω_j`` and a point ``o_j`` on the
axis move with joints ``i < j``) gives

    |p''| <= M = Σ_j |Δ_j| (2 L_j Σ_{i<j} |Δ_i| + Σ_{i>=j} |Δ_i| L_i),

where ``L_j`` bounds the centre's distance from joint ``j``'s axis
(:func:`~hybrid_planner.refinement.geometry.arc_length_coefficients`). Linear interpolation of a
function with ``|e''| <= M`` errs by at most ``M h^2 / 8`` over a sub-interval of length ``h``, so
with the deviation computed exactly (forward kinematics) at ``K - 1`` inner sub-samples,
``|e(s)| <= max of the two neighbouring sampled |e| + M / (8 K^2)`` everywhere. With ``K = 1``
that is ``M / 8`` — for one joint turning by ``θ`` at radius ``R``, ``θ^2 R / 8``, the sagitta.

Growing an obstacle sphere's radius at step ``t`` by ``max(δ[t - 1], δ[t])`` (the bounds of the
two intervals it ends and starts) then makes the linearly interpolated sphere contain the real one
everywhere between the steps (radii are interpolated linearly too).

Without the arm's joints no such bound exists short of its speed limits, which give 10–20 cm per
0.1 s step for the Panda (:func:`speed_limit_deviation`) — so the forecasts that know the joints
(the motion library's recordings, the oracle's and a committed plan's rows, recovered exactly from
the spheres by :func:`~hybrid_planner.reachability.joints_from_spheres`) use them, and the others
say in their assumption that they take the chords.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ._validate import as_array, check_positive_int, check_range
from .errors import ShapeError
from .robot.limits import DATASHEET_LIMITS, DT, JointLimits

if TYPE_CHECKING:
    from .robot import RobotModel
    from .robot.spheres import SphereModel

__all__ = ["chord_deviation", "speed_limit_deviation", "grow_radii", "joint_path_from_spheres",
           "implied_speed_ratio", "DEFAULT_SUBSTEPS"]

#: Sub-intervals per step at which the deviation is computed exactly (the bound's remainder
#: shrinks with their square: 4 leaves M / 128).
DEFAULT_SUBSTEPS = 4


@functools.lru_cache(maxsize=4)
def _arc(robot: RobotModel, sphere_model: SphereModel) -> np.ndarray:
    from .refinement.geometry import arc_length_coefficients

    return arc_length_coefficients(robot, sphere_model)


def _defaults(robot: RobotModel | None, sphere_model: SphereModel | None) -> tuple[RobotModel, SphereModel]:
    from .robot import load_panda
    from .robot.spheres import load_sphere_model

    return (load_panda() if robot is None else robot,
            load_sphere_model("panda") if sphere_model is None else sphere_model)


def _curvature_bound(dq: np.ndarray, L: np.ndarray) -> np.ndarray:
    """(I, S) m: ``M`` of the module docstring for joint changes ``dq (I, 7)`` and ``L (S, 7)``."""
    a = np.abs(dq)  # (I, 7)
    before = np.cumsum(a, axis=1) - a  # Σ_{i<j} |Δ_i|
    aL = a[:, None, :] * L[None]  # (I, S, 7): |Δ_i| L_i
    tail = np.cumsum(aL[..., ::-1], axis=-1)[..., ::-1]  # Σ_{i>=j} |Δ_i| L_i
    return (a[:, None, :] * (2.0 * L[None] * before[:, None, :] + tail)).sum(axis=-1)


def chord_deviation(q: ArrayLike, *, robot: RobotModel | None = None, sphere_model: SphereModel | None = None,
                    substeps: int = DEFAULT_SUBSTEPS) -> np.ndarray:
    """Bound on how far each sphere centre leaves its chord over each joint-linear interval.

    Args:
        q: (T >= 1, 7) rad, the arm's joints at consecutive steps (it moves joint-linearly between them).
        robot, sphere_model: default the Panda and its shipped 61-sphere model.
        substeps: sub-intervals per step (>= 1) at which the deviation is computed exactly.

    Returns:
        (T - 1, S) m, ``δ[t, s] >= max_τ |p_s(τ) - chord_s(τ)|`` over the interval from step ``t`` to
        ``t + 1`` (time-matched: the chord point at the same fraction of the step).
    """
    from .robot.fast_kinematics import compiled_sphere_positions

    robot, sm = _defaults(robot, sphere_model)
    q = as_array("q", q, (None, 7))
    K = check_positive_int("substeps", substeps)
    T = q.shape[0]
    L = _arc(robot, sm)
    if T < 2:
        return np.zeros((0, L.shape[0]))
    dq = np.diff(q, axis=0)  # (I, 7)
    M = _curvature_bound(dq, L)
    if K == 1:
        return M / 8.0
    s = np.arange(1, K) / K  # (K - 1,)
    inner = q[:-1, None, :] + s[None, :, None] * dq[:, None, :]  # (I, K - 1, 7)
    ends = compiled_sphere_positions(robot, sm, q)[..., :3]  # (T, S, 3)
    mid = compiled_sphere_positions(robot, sm, inner.reshape(-1, 7))[..., :3].reshape(T - 1, K - 1, -1, 3)
    chord = (1.0 - s)[None, :, None, None] * ends[:-1, None] + s[None, :, None, None] * ends[1:, None]
    sampled = np.linalg.norm(mid - chord, axis=-1).max(axis=1)  # (I, S): the ends have e = 0
    return np.minimum(sampled + M / (8.0 * K * K), M / 8.0)  # both bound it; the smaller holds


def speed_limit_deviation(*, limits: JointLimits = DATASHEET_LIMITS, dt: float = DT, robot: RobotModel | None = None,
                          sphere_model: SphereModel | None = None) -> np.ndarray:
    """(S,) m: the chord deviation any joint-linear step within the velocity limits can have
    (``|Δ_j| <= v_j dt``; the bound of the module docstring with one sub-interval). For the Panda
    at its datasheet speeds this is 0–20 cm — the price of not knowing the other arm's joints."""
    robot, sm = _defaults(robot, sphere_model)
    check_range("dt", dt, 0.0, lo_open=True)
    return _curvature_bound((np.asarray(limits.v_max, dtype=float) * dt)[None], _arc(robot, sm))[0] / 8.0


def grow_radii(spheres: ArrayLike, deviation: ArrayLike, first_row: int = 0) -> np.ndarray:
    """Spheres whose linear interpolation between steps contains the real arm's.

    Args:
        spheres: (T, S, 4) m, the forecast at the steps.
        deviation: (T - 1 - first_row, S) m, :func:`chord_deviation` of the intervals from row
            ``first_row`` on (the rows before are not grown: the past is not checked).
        first_row: the first row whose outgoing interval is bounded.

    Returns:
        A copy with row ``t``'s radii grown by ``max(δ[t - 1], δ[t])`` for ``t >= first_row``.
    """
    out = np.array(as_array("spheres", spheres), copy=True)
    if out.ndim != 3 or out.shape[-1] != 4:
        raise ShapeError("spheres", f"expected (T, S, 4) spheres, got {out.shape}")
    dev = as_array("deviation", deviation, (out.shape[0] - 1 - first_row, out.shape[1]))
    if dev.size and (not np.all(np.isfinite(dev)) or dev.min() < 0):
        raise ShapeError("deviation", "expected finite deviations >= 0 m")
    if dev.shape[0] == 0:
        return out
    grow = np.zeros((dev.shape[0] + 1, out.shape[1]))
    grow[:-1] = dev
    grow[1:] = np.maximum(grow[1:], dev)
    out[first_row:, :, 3] += grow
    return out


def joint_path_from_spheres(spheres: ArrayLike, placement: np.ndarray, *, robot: RobotModel | None = None,
                            sphere_model: SphereModel | None = None,
                            tolerance_m: float | None = None) -> np.ndarray | None:
    """The joints ``(T, 7)`` of a Panda whose spheres, placed by ``placement``, are ``spheres (T, S, 4)``
    at every row, or None when some row is not such a configuration (residual above
    :data:`~hybrid_planner.reachability.JOINT_FIT_TOLERANCE_M`, or ``tolerance_m``). Each row's fit is
    seeded with the previous row's joints."""
    from .reachability import JOINT_FIT_TOLERANCE_M, joints_from_spheres
    from .robot import HOME_Q

    robot, sm = _defaults(robot, sphere_model)
    arr = as_array("spheres", spheres, (None, sm.n_spheres, 4))
    tol = JOINT_FIT_TOLERANCE_M if tolerance_m is None else float(tolerance_m)
    out = np.empty((arr.shape[0], 7))
    prev = None
    for t in range(arr.shape[0]):
        if t and np.array_equal(arr[t], arr[t - 1]):
            out[t] = out[t - 1]
            continue
        seeds = None if prev is None else np.vstack([prev, HOME_Q])
        qt, res = joints_from_spheres(arr[t], placement, robot=robot, sphere_model=sm, seeds=seeds)
        if not res <= tol:
            return None
        out[t] = prev = qt
    return out


def implied_speed_ratio(q: ArrayLike, *, limits: JointLimits = DATASHEET_LIMITS, dt: float = DT) -> float:
    """``max |Δq_j| / (v_j dt)`` over a joint path ``q (T, 7)``: above 1, the path is faster than the
    velocity limits allow (0 for fewer than two rows)."""
    q = as_array("q", q, (None, 7))
    check_range("dt", dt, 0.0, lo_open=True)
    if q.shape[0] < 2:
        return 0.0
    return float((np.abs(np.diff(q, axis=0)) / (np.asarray(limits.v_max) * dt)).max())

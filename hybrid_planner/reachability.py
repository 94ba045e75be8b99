"""What the other arm can do within its limits: its joints from its spheres, reachable-set covers,
and the strict safety check behind ``PlanResult.reachable_safe``.

A forecast says where the other arm *will probably* be; this module says where it *can* be. Given
the other Panda's joints now, ``q_t``, and one step before, ``q_{t-1}``, and its limits (the
datasheet's, :data:`~hybrid_planner.robot.limits.DATASHEET_LIMITS`), every joint ``j`` at look-ahead
``τ`` lies in

* ``|q_j(t+τ) - q_j(t)| <= v_j τ`` (velocity limit), and
* ``|q_j(t+τ) - q_j(t) - v̂_j τ| <= a_j τ (τ + dt) / 2`` with ``v̂ = (q_t - q_{t-1}) / dt``: the true
  velocity differs from the finite difference by at most ``a_j dt / 2``, and the acceleration adds
  at most ``a_j τ² / 2`` (acceleration limit),

and within the position limits. Over one step interval ``[τ0, τ1]`` these give a joint box (the
first bound is monotone in τ, the second concave / convex, so the extremes sit at the interval
ends). Every sphere of any configuration in the box lies within ``Σ_j L[s, j] h_j`` of the same
sphere at the box centre (``h`` the half-widths, ``L`` the arc-length coefficients of
:func:`~hybrid_planner.refinement.geometry.arc_length_coefficients`): one static **cover** sphere
per robot sphere and interval contains everything the arm can sweep in that interval.

:func:`reachable_check` proves (or fails to prove) that a plan stays clear of those covers over
its next ``k`` intervals — safe against *any* motion of the other arm within its limits, not only
against the forecast. It needs the other arm's joints, which :func:`joints_from_spheres` recovers
exactly from its observed spheres (Gauss–Newton on the 61 sphere centres, verified by the
residual) when the arm's placement is recognised.

Assumptions, stated in every result: the other arm is the Panda of the shipped URDF with the
shipped sphere model, placed as recognised, and it obeys its datasheet velocity, acceleration and
position limits; clearance is measured between sphere models (as every certificate here is).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ._validate import as_array, check_positive_int, check_range
from .errors import ShapeError
from .robot.limits import DATASHEET_LIMITS, DT, N_JOINTS, JointLimits

if TYPE_CHECKING:
    from .refinement.geometry import SphereGeometry
    from .robot import RobotModel
    from .robot.spheres import SphereModel

__all__ = ["joints_from_spheres", "reachable_covers", "reachable_check", "ReachableCheck", "JOINT_FIT_TOLERANCE_M"]

#: A joint estimate counts as exact when every fitted sphere centre is within this of the observed one (m).
JOINT_FIT_TOLERANCE_M = 1e-6


def _unplace(centres: np.ndarray, M: np.ndarray) -> np.ndarray:
    """World centres (..., 3) back into the recordings' frame of the placement ``M (4, 4)`` (orthogonal block)."""
    return (centres - M[:3, 3]) @ M[:3, :3]


def joints_from_spheres(spheres: ArrayLike, placement: np.ndarray, *, robot: RobotModel | None = None,
                        sphere_model: SphereModel | None = None, seeds: ArrayLike | None = None,
                        iterations: int = 30) -> tuple[np.ndarray, float]:
    """The joints ``q (7,)`` whose spheres, placed by ``placement``, are the observed ``spheres (N, 4)``.

    Gauss–Newton on the sphere centres (with a little damping), from each seed in turn until the
    largest centre residual is below :data:`JOINT_FIT_TOLERANCE_M`.

    Args:
        spheres: (N, 4) m, the other arm's world spheres (the sphere model's order).
        placement: (4, 4) placement matrix of the other arm
            (:func:`~hybrid_planner.robot.mesh_distance.placement_matrix`).
        seeds: (k, 7) rad starting points (default: the home configuration and four spread ones).
        iterations: Gauss–Newton iterations per seed (>= 1).

    Returns:
        ``(q, residual_m)``: the best fit and its largest centre residual (m). A residual above
        :data:`JOINT_FIT_TOLERANCE_M` means the spheres are not this arm's at any configuration found.
    """
    from .robot import HOME_Q, load_panda
    from .robot.sphere_kinematics import sphere_jacobians, sphere_positions
    from .robot.spheres import load_sphere_model

    robot = load_panda() if robot is None else robot
    sm = load_sphere_model("panda") if sphere_model is None else sphere_model
    obs = as_array("spheres", spheres, (sm.n_spheres, 4))
    M = as_array("placement", placement, (4, 4))
    check_positive_int("iterations", iterations)
    target = _unplace(obs[:, :3], M)
    lim = robot.limits
    if seeds is None:
        frac = np.array([[0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5], [0.2, 0.5, 0.5, 0.7, 0.5, 0.6, 0.5],
                         [0.8, 0.5, 0.5, 0.7, 0.5, 0.6, 0.5], [0.5, 0.3, 0.8, 0.3, 0.2, 0.7, 0.8]])
        seeds = np.vstack([HOME_Q, lim.q_min + frac * (lim.q_max - lim.q_min)])
    seeds = as_array("seeds", seeds, (None, N_JOINTS))
    best_q, best_res = seeds[0].copy(), np.inf
    for q in seeds:
        q = q.copy()
        for _ in range(iterations):
            r = (sphere_positions(robot, sm, q, check_limits=False)[:, :3] - target).ravel()
            res = float(np.abs(r).max())
            if res < best_res:
                best_q, best_res = q.copy(), res
            if res <= JOINT_FIT_TOLERANCE_M * 1e-3:
                break
            J = sphere_jacobians(robot, sm, q, check_limits=False).reshape(-1, N_JOINTS)
            q = q - np.linalg.solve(J.T @ J + 1e-9 * np.eye(N_JOINTS), J.T @ r)
        if best_res <= JOINT_FIT_TOLERANCE_M:
            break
    return best_q, best_res


def reachable_covers(q_now: ArrayLike, q_before: ArrayLike | None, steps: int, placement: np.ndarray, *,
                     limits: JointLimits = DATASHEET_LIMITS, dt: float = DT, robot: RobotModel | None = None,
                     sphere_model: SphereModel | None = None, arc: ArrayLike | None = None) -> np.ndarray:
    """Static cover spheres of everything the other arm can reach in each of the next ``steps`` intervals.

    Args:
        q_now: (7,) rad, its joints now.
        q_before: (7,) rad, its joints one step ``dt`` before, or None (then only the velocity limit
            bounds the motion: the current velocity is unknown).
        steps: intervals (>= 1); interval ``i`` (1-based) spans look-ahead ``[(i - 1) dt, i dt]``.
        placement: (4, 4) its placement matrix.
        limits: its limits (default the datasheet's).
        arc: (N, 7) m/rad arc-length coefficients of its sphere model (computed when None).

    Returns:
        (steps, N, 4) m: world spheres; every sphere of the arm at any time of interval ``i`` within
        the limits lies inside cover ``[i - 1]`` of the same index (see the module docstring).
    """
    from .refinement.geometry import arc_length_coefficients
    from .robot import load_panda
    from .robot.sphere_kinematics import sphere_positions
    from .robot.spheres import load_sphere_model

    robot = load_panda() if robot is None else robot
    sm = load_sphere_model("panda") if sphere_model is None else sphere_model
    q0 = as_array("q_now", q_now, (N_JOINTS,))
    check_positive_int("steps", steps)
    check_range("dt", dt, 0.0, lo_open=True)
    M = as_array("placement", placement, (4, 4))
    L = arc_length_coefficients(robot, sm) if arc is None else as_array("arc", arc, (sm.n_spheres, N_JOINTS))
    v, a = limits.v_max, limits.a_max
    vh = None if q_before is None else (q0 - as_array("q_before", q_before, (N_JOINTS,))) / dt
    t1 = np.arange(1, steps + 1)[:, None] * dt  # (k, 1) interval ends
    t0 = t1 - dt
    lo = q0 - v * t1
    hi = q0 + v * t1
    if vh is not None:
        def g(t: np.ndarray, sign: float) -> np.ndarray:
            return q0 + vh * t + sign * 0.5 * a * t * (t + dt)

        lo = np.maximum(lo, np.minimum(g(t0, -1.0), g(t1, -1.0)))
        hi = np.minimum(hi, np.maximum(g(t0, 1.0), g(t1, 1.0)))
    lo = np.clip(lo, limits.q_min, limits.q_max)
    hi = np.clip(hi, limits.q_min, limits.q_max)
    hi = np.maximum(hi, lo)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)  # (k, 7)
    sp = sphere_positions(robot, sm, centre, check_limits=False)  # (k, N, 4), recordings' frame
    out = sp.copy()
    out[..., :3] = sp[..., :3] @ M[:3, :3].T + M[:3, 3]
    out[..., 3] += half @ L.T
    return out


@dataclass(frozen=True)
class ReachableCheck:
    """Outcome of :func:`reachable_check`.

    Attributes:
        safe: the plan provably keeps clear (>= 0 m between sphere models) of every configuration the
            other arm can reach within its limits over the checked steps.
        steps: intervals checked (after the current step).
        clearance_lb_m: the proven lower bound on that clearance (m; -inf when no bound was computed).
        assumption: the assumption it holds under, in words.
        time_s: what computing it took (s).
    """

    safe: bool
    steps: int
    clearance_lb_m: float
    assumption: str
    time_s: float = 0.0


def reachable_check(geometry: SphereGeometry, q_plan: ArrayLike, n_fixed: int, covers: ArrayLike, *,
                    spacing_m: float = 0.005, max_bisections: int = 7) -> tuple[bool, float]:
    """Whether ``q_plan (T, 7)`` from row ``n_fixed - 1`` on clears ``covers (k, N, 4)``: interval ``i``
    (rows ``n_fixed - 2 + i`` -> ``n_fixed - 1 + i``) against cover ``i - 1``, along the whole
    joint-linear path (the proven bound of :meth:`~hybrid_planner.refinement.geometry.SphereGeometry.evaluate`).

    Returns:
        ``(safe, clearance_lb_m)``: ``safe`` when the proven clearance is >= 0 m on every checked interval.
    """
    q = as_array("q_plan", q_plan, (None, N_JOINTS))
    C = as_array("covers", covers, (None, None, 4))
    k = min(C.shape[0], q.shape[0] - n_fixed)
    if k < 1:
        raise ShapeError("covers", f"nothing to check: {q.shape[0] - n_fixed} planned rows, {C.shape[0]} covers")
    lb = np.inf
    for i in range(k):
        a = n_fixed - 1 + i
        obst = np.broadcast_to(C[i], (2,) + C.shape[1:])
        ev = geometry.evaluate(q[a:a + 2], np.ascontiguousarray(obst), 1, threshold=0.05, resolve_lb=0.0,
                               spacing=spacing_m, min_substeps=1, max_bisections=max_bisections)
        lb = min(lb, ev.path_lb)
        if lb < 0.0:
            break
    return bool(lb >= 0.0), float(lb)

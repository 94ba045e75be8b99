"""Finite-difference velocity, acceleration and jerk of joint trajectories, and limit checks.

Convention (shared by the expert, the refinement and the evaluation): a trajectory
``q: (T, 7) rad`` at step ``dt`` s is differenced forward, ``v_t = (q_{t+1} - q_t) / dt``.
With ``rest_start`` the arm is taken to have been at rest at ``q_0`` before the phase
(two copies of ``q_0`` are prepended); with ``rest_end`` it stays at rest at ``q_{T-1}``
afterwards (two copies appended). So a trajectory that starts and ends at rest has every
velocity, acceleration and jerk — including those across its ends — within limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from ._validate import as_array, check_int_in, check_range
from .robot.limits import DT, N_JOINTS, PLANNING_LIMITS, JointLimits

__all__ = ["pad_rest", "finite_differences", "difference_matrix", "LimitReport", "check_limits", "min_jerk"]


def min_jerk(q0: ArrayLike, q1: ArrayLike, n: int) -> np.ndarray:
    """(n, 7) minimum-jerk interpolation from ``q0 (7,)`` to ``q1 (7,)`` rad over ``n >= 2`` rows, at
    rest (zero velocity and acceleration) at both ends: ``q0 + (10 τ³ - 15 τ⁴ + 6 τ⁵)(q1 - q0)`` with
    ``τ`` from 0 to 1. The one implementation the package uses (the linear proposal, the
    refinement's fallbacks, the synthetic episodes and data)."""
    a = as_array("q0", q0, (None,))
    b = as_array("q1", q1, a.shape)
    check_int_in("n", n, 2, note=" rows")
    tau = np.linspace(0.0, 1.0, int(n))[:, None]
    return a + (10 * tau**3 - 15 * tau**4 + 6 * tau**5) * (b - a)


def pad_rest(q: np.ndarray, rest_start: bool, rest_end: bool, n: int = 2) -> np.ndarray:
    """``q (T, 7)`` with ``n`` copies of its first/last row prepended/appended."""
    parts = []
    if rest_start:
        parts.append(np.repeat(q[:1], n, axis=0))
    parts.append(q)
    if rest_end:
        parts.append(np.repeat(q[-1:], n, axis=0))
    return np.concatenate(parts, axis=0)


def finite_differences(q: ArrayLike, dt: float = DT, *, rest_start: bool = False,
                       rest_end: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(velocity, acceleration, jerk) of ``q: (T, 7) rad`` by forward differences.

    Returns arrays of shape (T'-1, 7), (T'-2, 7), (T'-3, 7) in rad/s, rad/s^2, rad/s^3, where
    T' = T plus the rest padding.
    """
    q = as_array("q", q, (None, N_JOINTS))
    dt = check_range("dt", dt, 0.0, lo_open=True)
    qp = pad_rest(q, rest_start, rest_end)
    v = np.diff(qp, 1, axis=0) / dt
    a = np.diff(qp, 2, axis=0) / dt**2
    j = np.diff(qp, 3, axis=0) / dt**3
    return v, a, j


def difference_matrix(n_steps: int, order: int, dt: float = DT, *, rest_start: bool = False,
                      rest_end: bool = False, n_joints: int = N_JOINTS) -> sp.csc_matrix:
    """Sparse D with ``D @ q.ravel()`` = the ``order``-th forward difference / dt^order, flattened.

    ``q.ravel()`` is row-major (step-major, joint-minor), as :func:`finite_differences`
    returns it with ``.ravel()``. Rest padding is folded into D (padded rows repeat q_0 / q_{T-1}).
    """
    if order not in (1, 2, 3):
        raise ValueError("order must be 1, 2 or 3")
    pad_s = 2 if rest_start else 0
    pad_e = 2 if rest_end else 0
    n_pad = n_steps + pad_s + pad_e
    # P maps the T steps to the padded sequence
    rows = np.arange(n_pad)
    cols = np.clip(rows - pad_s, 0, n_steps - 1)
    P = sp.csr_matrix((np.ones(n_pad), (rows, cols)), shape=(n_pad, n_steps))
    coeff = {1: [-1, 1], 2: [1, -2, 1], 3: [-1, 3, -3, 1]}[order]
    m = n_pad - order
    D1 = sp.diags([np.full(m, float(c)) for c in coeff], offsets=list(range(order + 1)), shape=(m, n_pad))
    D = (D1 @ P) / dt**order
    return sp.kron(D, sp.identity(n_joints), format="csc")


@dataclass(frozen=True)
class LimitReport:
    """How a trajectory sits against a set of limits.

    Attributes:
        limits_name: which limits.
        max_abs_v, max_abs_a, max_abs_j: (7,) per-joint maxima, rad/s, rad/s^2, rad/s^3.
        ratio_v, ratio_a, ratio_j: (7,) maxima / limit (<= 1 is within).
        violations_v, violations_a, violations_j: number of (step, joint) entries over the limit.
        position_ok: every position within [q_min, q_max].
        within: everything within (with tolerance ``tol`` relative).
    """

    limits_name: str
    max_abs_v: np.ndarray
    max_abs_a: np.ndarray
    max_abs_j: np.ndarray
    ratio_v: np.ndarray
    ratio_a: np.ndarray
    ratio_j: np.ndarray
    violations_v: int
    violations_a: int
    violations_j: int
    position_ok: bool
    within: bool

    def to_dict(self) -> dict:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}


def check_limits(q: ArrayLike, limits: JointLimits = PLANNING_LIMITS, dt: float = DT, *, rest_start: bool = False,
                 rest_end: bool = False, tol: float = 1e-6) -> LimitReport:
    """Check ``q: (T, 7) rad`` against position, velocity, acceleration and jerk limits.

    ``tol`` is relative: an entry counts as a violation when it exceeds ``limit * (1 + tol)``.
    Computed directly from the trajectory (independent of any solver).
    """
    q = as_array("q", q, (None, N_JOINTS))
    v, a, j = finite_differences(q, dt, rest_start=rest_start, rest_end=rest_end)

    def stats(x, lim):
        mx = np.abs(x).max(axis=0) if len(x) else np.zeros(N_JOINTS)
        return mx, mx / lim, int(np.sum(np.abs(x) > lim * (1 + tol)))

    mv, rv, nv = stats(v, limits.v_max)
    ma, ra, na = stats(a, limits.a_max)
    mj, rj, nj = stats(j, limits.j_max)
    pos_ok = bool(np.all(q >= limits.q_min - tol) and np.all(q <= limits.q_max + tol))
    return LimitReport(limits.name, mv, ma, mj, rv, ra, rj, nv, na, nj, pos_ok,
                       bool(pos_ok and nv == 0 and na == 0 and nj == 0))

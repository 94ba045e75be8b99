"""The refinement QP: a fixed sparsity pattern per problem shape, values filled per SCP iterate.

Variables ``z = [x, s, σ]``: ``x`` the joints of the planned steps ``n_fixed .. T-1`` (step-major,
``nf * 7``), ``s >= 0`` one slack per collision row (``nf * K``), ``σ = [σ+, σ-] >= 0`` the target
slacks (12, pose mode only). Rows, in order:

* ``bounds`` — identity on every variable: joint limits intersected with the trust box around
  the iterate (the joint goal as an equality in joint mode); ``[0, INF]`` for slacks;
* ``velocity``, ``acceleration``, ``jerk`` — the rows of
  :func:`hybrid_planner.smoothness.difference_matrix` (at dt = 1, i.e. raw differences in rad,
  bounds ``limit * dt^k * (1 - limit_safety)``) that involve a planned step; the executed prefix
  moves to the bounds;
* ``collision`` — ``K`` rows per interval between two steps; a row linearises the clearance of one
  sphere pair at one sample ``q(α) = (1-α) q_a + α q_b`` of the interval:
  ``(1-α) g·x_a + α g·x_b + s >= m - d + g·q(α)``, ``g = J_s(q(α))^T n``, ``n`` the unit vector
  from the obstacle to the robot sphere, ``m = margin_m + plan_margin_extra_m``. Unused rows get zero
  coefficients and the bound ``-1`` (they stay finite, so OSQP never reclassifies them);
* ``target`` (pose mode) — ``G x_T + σ+ - σ- = r + G x_T^k``, the terminal pose residual
  ``r = [p* - p; log3(R* R^T)]`` linearised with ``G = [J_v; Jlog3 J_ω]``.

Cost ``w_proposal |x - x_prop|² + w_acceleration |Δ²q|² + w_jerk |Δ³q|² + w_collision_slack Σ s
+ w_target_slack Σ σ`` (differences over the whole phase with its rest padding).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
import scipy.sparse as sp

from ..robot.limits import N_JOINTS
from ..smoothness import difference_matrix
from ..solvers.base import INF, QPData
from .config import RefineConfig
from .geometry import PathEvaluation, SphereGeometry

if TYPE_CHECKING:
    from ..robot import RobotModel

__all__ = ["QPStructure", "Linearization", "RefinementQP", "linearize", "candidate_key", "target_residual"]


@dataclass(frozen=True)
class Linearization:
    """Collision and target rows at one iterate.

    Attributes:
        interval, slot: (R,) where each active pair sits (interval k, row slot within K).
        alpha, time: (R,) sample position within the interval / in steps.
        robot, obstacle: (R,) sphere indices.  clearance: (R,) m at the iterate.
        normal: (R, 3) unit vector obstacle -> robot sphere.  grad: (R, 7) m/rad, ``g = J^T n``.
        target_residual: (6,) ``r`` at the iterate (pose mode) or None.
        target_jacobian: (6, 7) ``G`` or None.
    """

    interval: np.ndarray
    slot: np.ndarray
    alpha: np.ndarray
    time: np.ndarray
    robot: np.ndarray
    obstacle: np.ndarray
    clearance: np.ndarray
    normal: np.ndarray
    grad: np.ndarray
    target_residual: np.ndarray | None = None
    target_jacobian: np.ndarray | None = None


def target_residual(robot: RobotModel, q_last: np.ndarray, target_pose: np.ndarray, *,
                    jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Terminal pose residual r (6,) = [p* - p; log3(R* R^T)] and G (6, 7) with r(q + dq) ≈ r - G dq
    (G is None with ``jacobian=False``)."""
    from ..robot.pose import quat_to_matrix

    T = robot.frame_transforms(q_last, check_limits=False)
    R_star = quat_to_matrix(target_pose[3:7])
    A = R_star @ T[:3, :3].T
    r = np.concatenate([target_pose[:3] - T[:3, 3], pin.log3(A)])
    if not jacobian:
        return r, None
    J = robot.frame_jacobian(q_last, check_limits=False)
    G = np.vstack([J[:3], pin.Jlog3(A) @ J[3:]])
    return r, G


def candidate_key(geom: SphereGeometry, cfg: RefineConfig, interval: np.ndarray, robot: np.ndarray) -> np.ndarray:
    """Integer key of the collision-row candidate (interval, robot link or sphere) of pairs."""
    unit = geom.link_of_sphere[robot] if cfg.row_grouping == "link" else robot
    return interval.astype(np.int64) * geom.n_spheres + unit


def _pick(geom: SphereGeometry, cfg: RefineConfig, n_fixed: int, ev: PathEvaluation,
          source: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Active pairs of ``ev`` reduced to the worst per candidate key: (interval, time, robot, obstacle, d, key)."""
    act = ev.pair_clearance < cfg.activation_distance_m
    act &= ev.time[ev.pair_sample] > n_fixed - 1 + 1e-12  # the current state cannot move
    ps, pr, po, pd = ev.pair_sample[act], ev.pair_robot[act], ev.pair_obstacle[act], ev.pair_clearance[act]
    k = ev.interval[ps]
    key = candidate_key(geom, cfg, k, pr) * 2 + source  # worst sample per (interval, robot link | sphere, source)
    order = np.lexsort((pd, key))
    first = np.ones(order.size, dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    keep = order[first]
    return k[keep], ev.time[ps[keep]], pr[keep], po[keep], pd[keep], ps[keep]


def linearize(geom: SphereGeometry, ev: PathEvaluation, n_fixed: int, K: int, cfg: RefineConfig,
              q: np.ndarray, target_pose: np.ndarray | None, mode: str, obstacles: np.ndarray,
              extra: PathEvaluation | None = None) -> Linearization:
    """Pick up to ``K`` closest active candidates per interval (each at its worst sample) and linearise at ``q``.

    A candidate is a robot link or a robot sphere (``cfg.row_grouping``); its row is the worst
    sphere pair of that candidate over the interval's samples; rows are measured at ``q`` against
    ``obstacles (T, N, 4)``. ``extra`` (the evaluation of a rejected step) adds the pairs that came
    close there, re-measured at ``q``: they compete for the K rows by the clearance they reached
    in the rejected step (which is why that step was rejected).
    """
    k, tm, pr, po, pd, _ = _pick(geom, cfg, n_fixed, ev, 0)
    prio = pd
    src = np.zeros(k.size, dtype=bool)
    if extra is not None:
        k2, t2, pr2, po2, pd2, _ = _pick(geom, cfg, n_fixed, extra, 1)
        k, tm, pr, po = np.concatenate([k, k2]), np.concatenate([tm, t2]), np.concatenate([pr, pr2]), np.concatenate([po, po2])
        prio = np.concatenate([pd, pd2])
        src = np.concatenate([src, np.ones(k2.size, dtype=bool)])
    # K closest per interval
    order = np.lexsort((prio, k))
    k, tm, pr, po, prio, src = k[order], tm[order], pr[order], po[order], prio[order], src[order]
    start = np.searchsorted(k, k, side="left")
    slot = np.arange(k.size) - start
    sel = slot < K
    k, tm, pr, po, src, slot = k[sel], tm[sel], pr[sel], po[sel], src[sel], slot[sel]
    T = q.shape[0]
    step_a = n_fixed - 1 + k
    alpha = tm - step_a
    if k.size:
        # configurations of the rows at the linearisation point (the same as ev's samples for source 0)
        w = alpha[:, None]
        qs = (1 - w) * q[step_a] + w * q[np.minimum(step_a + 1, T - 1)]
        uq, inv = np.unique(np.round(tm, 12), return_inverse=True)
        first = np.zeros(uq.size, dtype=int)
        first[inv[::-1]] = np.arange(inv.size)[::-1]
        c, Jp = geom.point_jacobians(qs[first], inv, pr)  # (R, 3) m, (R, 3, 7) m/rad
        o = (1 - w) * obstacles[step_a, po] + w * obstacles[np.minimum(step_a + 1, T - 1), po]
        v = c - o[:, :3]
        nv = np.linalg.norm(v, axis=1, keepdims=True)
        normal = np.where(nv > 1e-12, v / np.where(nv > 1e-12, nv, 1.0), np.array([0.0, 0.0, 1.0]))
        clearance = nv[:, 0] - geom.spheres.radii[pr] - o[:, 3]
        grad = np.einsum("rk,rkj->rj", normal, Jp)
    else:
        normal = np.zeros((0, 3))
        grad = np.zeros((0, N_JOINTS))
        clearance = np.zeros(0)
    r = G = None
    if mode == "pose":
        assert target_pose is not None  # pose mode: there is a target pose
        r, G = target_residual(geom.robot, q[-1], target_pose)
    return Linearization(k, slot, alpha, tm, pr, po, clearance, normal, grad, r, G)


class _Pattern:
    """The constraint matrix's entries (COO), collected block by block, and its row count."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []
        self.n_entries = 0
        self.n_rows = 0

    def add(self, r: np.ndarray, c: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Append the entries ``(r, c) = v`` (equal-length 1-D arrays); returns their positions (int64)
        in the entry list (what ``QPStructure.values`` writes the per-iterate coefficients to)."""
        self.rows.append(np.asarray(r, dtype=np.int64))
        self.cols.append(np.asarray(c, dtype=np.int64))
        self.vals.append(np.asarray(v, dtype=float))
        idx = self.n_entries + np.arange(self.rows[-1].size)
        self.n_entries += self.rows[-1].size
        return idx

    def new_rows(self, count: int) -> slice:
        """The next ``count`` rows, reserved."""
        start = self.n_rows
        self.n_rows += count
        return slice(start, start + count)


class QPStructure:
    """Sparsity pattern and constant parts of the QP for one shape ``(T, n_fixed, K, mode)``."""

    def __init__(self, T: int, n_fixed: int, K: int, mode: str, cfg: RefineConfig) -> None:
        self.T, self.n_fixed, self.K, self.mode, self.cfg = T, n_fixed, K, mode, cfg
        nj = N_JOINTS
        nf = T - n_fixed
        self.nf = nf
        self.nx = nx = nf * nj
        self.ns = ns = nf * K
        self.nt = 12 if mode == "pose" else 0
        self.n = n = nx + ns + self.nt
        free = slice(n_fixed * nj, T * nj)
        fixed = slice(0, n_fixed * nj)
        self.var = {"q": slice(0, nx), "collision_slack": slice(nx, nx + ns), "target_slack": slice(nx + ns, n)}
        D = {k: difference_matrix(T, k, 1.0, rest_start=cfg.rest_start, rest_end=cfg.rest_end).tocsr() for k in (1, 2, 3)}
        self.D_full = D
        self._cost_blocks(D, free, fixed)
        # the constraint pattern (COO, then a fixed permutation to CSC), rows in the module docstring's order
        pattern = _Pattern()
        self.rows = {"bounds": pattern.new_rows(n)}
        pattern.add(np.arange(n), np.arange(n), np.ones(n))
        self._limit_rows(pattern, D, free, fixed)
        self._collision_rows(pattern)
        if mode == "pose":
            self._target_rows(pattern)
        self.m = pattern.n_rows
        self._compress(pattern)
        self.bound_rows = np.arange(n)
        self.bound_vars = np.arange(n)

    def _cost_blocks(self, D: dict, free: slice, fixed: slice) -> None:
        """The cost's constant parts: ``P`` (upper triangle of ``2 H``, H over ``x`` only: ``w_proposal I
        + Σ w_k D_k^T D_k`` for accelerations and jerks, rad⁻²), the slack costs ``q_slack (ns + nt,)`` and,
        per difference order k, ``(w_k, D_k,free^T, D_k,fixed)`` for the linear term of the fixed prefix.
        ``D``: order -> (rows, T * 7) difference matrix; ``free`` / ``fixed``: its planned / executed columns."""
        cfg, nx, ns, nt = self.cfg, self.nx, self.ns, self.nt
        Hx = cfg.w_proposal * sp.identity(nx, format="csc")
        self._lin = {}
        for k, w in ((2, cfg.w_acceleration), (3, cfg.w_jerk)):
            Df, Dc = D[k][:, free], D[k][:, fixed]
            Hx = Hx + w * (Df.T @ Df)
            self._lin[k] = (w, Df.T.tocsr(), Dc)
        P = sp.block_diag([2.0 * Hx, sp.csc_matrix((ns + nt, ns + nt))], format="csc")
        self.P = sp.triu(P, format="csc")
        self.q_slack = np.concatenate([np.full(ns, cfg.w_collision_slack), np.full(nt, cfg.w_target_slack)])

    def _limit_rows(self, pattern: _Pattern, D: dict, free: slice, fixed: slice) -> None:
        """The velocity, acceleration and jerk rows: the rows of ``D[k]`` that involve a planned step,
        bounded by ``limit * dt^k * (1 - limit_safety)`` (rad, raw differences); ``self._dyn[name]`` keeps
        their rows, their executed-prefix part (moved to the bounds per call) and the bound."""
        cfg, nj = self.cfg, N_JOINTS
        self._dyn = {}
        lim = {1: cfg.limits.v_max, 2: cfg.limits.a_max, 3: cfg.limits.j_max}
        for k, name in ((1, "velocity"), (2, "acceleration"), (3, "jerk")):
            Df = D[k][:, free].tocsr()
            keep = np.flatnonzero(np.diff(Df.indptr) > 0)
            rows = pattern.new_rows(keep.size)
            Dk = Df[keep].tocoo()
            pattern.add(Dk.row + rows.start, Dk.col, Dk.data)
            bound = (lim[k] * cfg.dt ** k * (1.0 - cfg.limit_safety))[keep % nj]
            self._dyn[name] = (rows, D[k][keep][:, fixed].tocsr(), bound)
            self.rows[name] = rows

    def _collision_rows(self, pattern: _Pattern) -> None:
        """The collision row slots: interval k, slot m -> row ``rows.start + k*K + m``, with (zero) joint
        coefficients on the interval's left step (k >= 1; interval 0 starts at the fixed current state)
        and right step, whose entry positions ``_idx_left (nf-1, K, 7)`` / ``_idx_right (nf, K, 7)`` the
        iterates fill, and the row's slack (coefficient 1)."""
        nj, nf, K, nx, ns = N_JOINTS, self.nf, self.K, self.nx, self.ns
        rows = self.rows["collision"] = pattern.new_rows(ns)
        kk, mm = np.meshgrid(np.arange(nf), np.arange(K), indexing="ij")
        crow = rows.start + kk * K + mm  # (nf, K)
        left_rows = np.repeat(crow[1:, :, None], nj, axis=2)
        left_cols = ((kk[1:] - 1) * nj)[:, :, None] + np.arange(nj)
        self._idx_left = pattern.add(left_rows.ravel(), left_cols.ravel(), np.zeros(left_rows.size)).reshape(
            max(nf - 1, 0), K, nj)
        right_rows = np.repeat(crow[:, :, None], nj, axis=2)
        right_cols = (kk * nj)[:, :, None] + np.arange(nj)
        self._idx_right = pattern.add(right_rows.ravel(), right_cols.ravel(), np.zeros(right_rows.size)).reshape(
            nf, K, nj)
        pattern.add(crow.ravel(), nx + np.arange(ns), np.ones(ns))

    def _target_rows(self, pattern: _Pattern) -> None:
        """The 6 target rows (pose mode): ``G`` on the last step's joints (entry positions ``_idx_target
        (6, 7)``, filled per iterate) plus ``σ+ - σ-`` (coefficients ±1)."""
        nj, nf, nx, ns = N_JOINTS, self.nf, self.nx, self.ns
        rows = self.rows["target"] = pattern.new_rows(6)
        tr = np.repeat(np.arange(6)[:, None], nj, axis=1) + rows.start
        tc = np.tile((nf - 1) * nj + np.arange(nj), (6, 1))
        self._idx_target = pattern.add(tr.ravel(), tc.ravel(), np.zeros(tr.size)).reshape(6, nj)
        pattern.add(np.arange(6) + rows.start, nx + ns + np.arange(6), np.ones(6))
        pattern.add(np.arange(6) + rows.start, nx + ns + 6 + np.arange(6), -np.ones(6))

    def _compress(self, pattern: _Pattern) -> None:
        """The fixed COO -> CSC permutation ``_perm`` (entries sorted by column, then row), the CSC
        ``_indices`` / ``_indptr`` (int32) and the constant values ``_vals0`` in entry order."""
        rows = np.concatenate(pattern.rows)
        cols = np.concatenate(pattern.cols)
        self._vals0 = np.concatenate(pattern.vals)
        self._perm = np.lexsort((rows, cols))
        indices = rows[self._perm].astype(np.int32)
        indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=self.n))]).astype(np.int32)
        self._indices, self._indptr = indices, indptr

    # ------------------------------------------------------------------ per call
    def call_constants(self, x_prop: np.ndarray, q_fixed: np.ndarray) -> dict[str, Any]:
        """Cost vector and difference-row bounds for one call (proposal and fixed prefix)."""
        xc = q_fixed.ravel()
        qx = -2.0 * self.cfg.w_proposal * x_prop[self.n_fixed:].ravel()
        for k, (w, DfT, Dc) in self._lin.items():
            qx = qx + 2.0 * w * (DfT @ (Dc @ xc))
        dyn = {}
        for name, (rows, Dc, bound) in self._dyn.items():
            c = Dc @ xc
            dyn[name] = (rows, -bound - c, bound - c)
        return {"q": np.concatenate([qx, self.q_slack]), "dyn": dyn, "xc": xc}

    def values(self, consts: dict[str, Any], xk: np.ndarray, trust: float, lin: Linearization,
               goal_q: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Ax, l, u) at iterate ``xk (T, 7)`` with trust-box half-width ``trust`` (rad; inf = none)."""
        cfg, nj, nf, K = self.cfg, N_JOINTS, self.nf, self.K
        vals = self._vals0.copy()
        l = np.empty(self.m)
        u = np.empty(self.m)
        xf = xk[self.n_fixed:]
        eps = 1e-6
        lo = np.maximum(cfg.limits.q_min + eps, xf - trust)
        hi = np.minimum(cfg.limits.q_max - eps, xf + trust)
        if goal_q is not None:
            lo[-1] = hi[-1] = goal_q
        b = self.rows["bounds"]
        l[b] = np.concatenate([lo.ravel(), np.zeros(self.ns + self.nt)])
        u[b] = np.concatenate([hi.ravel(), np.full(self.ns + self.nt, INF)])
        for name, (rows, lo_d, hi_d) in consts["dyn"].items():
            l[rows], u[rows] = lo_d, hi_d
        # collision
        c = self.rows["collision"]
        lc = np.full((nf, K), -1.0)
        coefL = np.zeros((nf, K, nj))
        coefR = np.zeros((nf, K, nj))
        if lin.interval.size:
            k, m, a = lin.interval, lin.slot, lin.alpha[:, None]
            coefL[k, m] = (1.0 - a) * lin.grad
            coefR[k, m] = a * lin.grad
            step_a = self.n_fixed - 1 + k
            q_lin = (1.0 - a) * xk[step_a] + a * xk[step_a + 1]
            gq = np.einsum("rj,rj->r", lin.grad, q_lin)
            # the fixed left end of interval 0 is a constant: move it to the bound
            fixed_part = np.where(k == 0, np.einsum("rj,rj->r", coefL[k, m], xk[step_a]), 0.0)
            lc[k, m] = cfg.margin_m + cfg.plan_margin_extra_m - lin.clearance + gq - fixed_part
        if nf > 1:
            vals[self._idx_left] = coefL[1:]
        vals[self._idx_right] = coefR
        l[c] = lc.ravel()
        u[c] = INF
        if self.mode == "pose":
            t = self.rows["target"]
            vals[self._idx_target] = lin.target_jacobian
            rhs = lin.target_residual + lin.target_jacobian @ xk[-1]
            l[t] = u[t] = rhs
        return vals[self._perm], l, u

    def A(self, Ax: np.ndarray) -> sp.csc_matrix:
        """The constraint matrix with values ``Ax`` (CSC order), explicit zeros kept."""
        return sp.csc_matrix((Ax, self._indices.copy(), self._indptr.copy()), shape=(self.m, self.n))

    def qp(self, consts: dict[str, Any], Ax: np.ndarray, l: np.ndarray, u: np.ndarray) -> QPData:
        """The :class:`~hybrid_planner.solvers.QPData` of the call constants ``consts`` and the values
        ``(Ax, l, u)`` of :meth:`values` (every array a copy)."""
        return QPData(self.P.copy(), consts["q"].copy(), self.A(Ax), l.copy(), u.copy(), self.bound_rows.copy(),
                      self.bound_vars.copy())

    def trajectory(self, z: np.ndarray, q_fixed: np.ndarray) -> np.ndarray:
        """(T, 7) from a solution vector and the fixed prefix."""
        return np.vstack([q_fixed, z[: self.nx].reshape(self.nf, N_JOINTS)])

    def warm_x(self, xk: np.ndarray) -> np.ndarray:
        """The solver's warm start at iterate ``xk (T, 7)``: its planned steps, zero slacks."""
        return np.concatenate([xk[self.n_fixed:].ravel(), np.zeros(self.ns + self.nt)])

    def cost(self, q: np.ndarray, x_prop: np.ndarray) -> float:
        """The smooth part of the cost (rad²) of a full trajectory ``q (T, 7)``."""
        cfg = self.cfg
        x = q.ravel()
        d = q[self.n_fixed:] - x_prop[self.n_fixed:]
        a = self.D_full[2] @ x
        j = self.D_full[3] @ x
        return float(cfg.w_proposal * np.sum(d * d) + cfg.w_acceleration * a @ a + cfg.w_jerk * j @ j)

    def linear_feasible(self, consts: dict[str, Any], q: np.ndarray, goal_q: np.ndarray | None,
                        tol: float = 0.0) -> bool:
        """Whether ``q`` satisfies the exactly linear rows (positions, differences, joint goal)."""
        cfg = self.cfg
        xf = q[self.n_fixed:]
        if np.any(xf < cfg.limits.q_min) or np.any(xf > cfg.limits.q_max):
            return False
        if goal_q is not None and np.max(np.abs(xf[-1] - goal_q)) > 1e-9:
            return False
        x = xf.ravel()
        for name, (rows, lo, hi) in consts["dyn"].items():
            r = self._rows_matrix(name) @ x
            if np.any(r < lo - tol) or np.any(r > hi + tol):
                return False
        return True

    def _rows_matrix(self, name: str) -> sp.csr_matrix:
        cache = self.__dict__.setdefault("_rows_cache", {})
        if name not in cache:
            A = self.A(self._vals0[self._perm]).tocsr()
            cache[name] = A[self.rows[name]][:, : self.nx]
        return cache[name]


@dataclass
class RefinementQP:
    """One refinement QP, for inspection (from :func:`hybrid_planner.refine.build_refinement_qp`).

    Attributes:
        qp: the :class:`~hybrid_planner.solvers.QPData` (``P`` upper triangle, ``A`` CSC, ``l``, ``u``).
        variables: name -> slice of the variable vector (``q``, ``collision_slack``, ``target_slack``).
        rows: name -> slice of the rows (``bounds``, ``velocity``, ``acceleration``, ``jerk``,
            ``collision``, ``target``).
        n_fixed: executed steps held fixed.  K: collision rows per interval.  mode: target mode.
        iterate: (T, 7) the linearisation point.  trust_region_rad: the trust box (inf = none).
        linearization: the active collision rows and target rows (:class:`Linearization`).
        q_fixed: (n_fixed, 7) the fixed prefix.
    """

    qp: QPData
    variables: dict
    rows: dict
    n_fixed: int
    K: int
    mode: str
    iterate: np.ndarray
    trust_region_rad: float
    linearization: Linearization
    q_fixed: np.ndarray
    structure: QPStructure | None = field(repr=False, default=None)

    def trajectory(self, z: np.ndarray) -> np.ndarray:
        """(T, 7) trajectory of a solution vector ``z``."""
        assert self.structure is not None  # set by build_refinement_qp, its one maker
        return self.structure.trajectory(np.asarray(z, dtype=float), self.q_fixed)

    def collision_row(self, interval: int, slot: int) -> int:
        """Row index of collision slot ``slot`` of interval ``interval``."""
        return self.rows["collision"].start + interval * self.K + slot

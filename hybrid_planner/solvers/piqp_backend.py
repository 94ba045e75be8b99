"""PIQP (proximal interior point) through its own API: set up once per pattern, then ``update``.

PIQP's form is ``min 1/2 x'Px + c'x  s.t.  A x = b,  h_l <= G x <= h_u,  x_l <= x <= x_u``.
From the standard form ``l <= A x <= u``: the plain bound rows become ``x_l``/``x_u``, rows with
``l == u`` at setup become equalities, the rest the double-sided ``G`` rows. If a later update
changes which rows are equalities, the backend sets up again (PIQP needs a fixed structure).
Interior-point methods gain little from a warm start; the saving is the symbolic factorisation.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from .base import QPData, QPSolution, _require, objective

__all__ = ["PIQPBackend"]

_BIG = 1e20


class PIQPBackend:
    """:class:`~hybrid_planner.solvers.base.QPBackend` on ``piqp.SparseSolver``.

    Args:
        tolerance: ``eps_abs`` and ``eps_rel``.
        max_iter: interior-point iteration limit.
        options: further PIQP settings (attribute names of ``piqp.SparseSolver().settings``).
    """

    name = "piqp"

    def __init__(self, *, tolerance: float = 1e-6, max_iter: int = 250, options: dict | None = None):
        self._piqp = _require("piqp")
        self.tolerance = float(tolerance)
        self.max_iter = int(max_iter)
        self.options = dict(options or {})
        self._solver: Any = None
        self.n_setups = 0

    def _split(self, qp: QPData):
        m = qp.A.shape[0]
        is_bound = np.zeros(m, dtype=bool)
        is_bound[qp.bound_rows] = True
        rest = np.flatnonzero(~is_bound)
        eq = rest[qp.l[rest] == qp.u[rest]]
        ineq = rest[qp.l[rest] != qp.u[rest]]
        # value maps: build sub-matrices of a matrix whose data are the positions in A.data
        tag = sp.csc_matrix((np.arange(qp.A.nnz, dtype=float) + 1.0, qp.A.indices, qp.A.indptr), shape=qp.A.shape)
        tag = tag.tocsr()
        Aeq_t = tag[eq].tocsc()
        G_t = tag[ineq].tocsc()
        self._eq, self._ineq = eq, ineq
        self._Aeq_map = (Aeq_t.data - 1).astype(int)
        self._G_map = (G_t.data - 1).astype(int)
        self._Aeq_pat = (Aeq_t.indices.copy(), Aeq_t.indptr.copy(), Aeq_t.shape)
        self._G_pat = (G_t.indices.copy(), G_t.indptr.copy(), G_t.shape)

    def _mats(self, Ax):
        i, p, s = self._Aeq_pat
        Aeq = sp.csc_matrix((np.ascontiguousarray(Ax[self._Aeq_map]), i.copy(), p.copy()), shape=s)
        i, p, s = self._G_pat
        G = sp.csc_matrix((np.ascontiguousarray(Ax[self._G_map]), i.copy(), p.copy()), shape=s)
        return Aeq, G

    def _vectors(self, qp: QPData):
        n = qp.n
        xl = np.full(n, -np.inf)
        xu = np.full(n, np.inf)
        bl, bu = qp.l[qp.bound_rows], qp.u[qp.bound_rows]
        xl[qp.bound_vars] = np.where(bl <= -_BIG, -np.inf, bl)
        xu[qp.bound_vars] = np.where(bu >= _BIG, np.inf, bu)
        hl, hu = qp.l[self._ineq], qp.u[self._ineq]
        hl = np.where(hl <= -_BIG, -np.inf, hl)
        hu = np.where(hu >= _BIG, np.inf, hu)
        return qp.l[self._eq].copy(), hl, hu, xl, xu

    def setup(self, qp: QPData) -> None:
        self._qp = QPData(qp.P.copy(), np.array(qp.q, copy=True), qp.A.copy(), np.array(qp.l, copy=True),
                          np.array(qp.u, copy=True), np.array(qp.bound_rows), np.array(qp.bound_vars))
        self._split(self._qp)
        self._setup_solver()

    def _setup_solver(self):
        qp = self._qp
        s = self._piqp.SparseSolver()
        s.settings.eps_abs = self.tolerance
        s.settings.eps_rel = self.tolerance
        s.settings.max_iter = self.max_iter
        s.settings.verbose = False
        for k, v in self.options.items():
            setattr(s.settings, k, v)
        Aeq, G = self._mats(qp.A.data)
        b, hl, hu, xl, xu = self._vectors(qp)
        s.setup(qp.P.copy(), qp.q.copy(), Aeq, b, G, hl, hu, xl, xu)
        self._solver = s
        self.n_setups += 1

    def update(self, *, q: np.ndarray, l: np.ndarray, u: np.ndarray, Ax: np.ndarray) -> None:
        qp = self._qp
        qp.set_values(q=q, l=l, u=u, Ax=Ax)
        rest_l, rest_u = qp.l[self._eq], qp.u[self._eq]
        eq_now = np.array_equal(rest_l, rest_u) and np.all(qp.l[self._ineq] != qp.u[self._ineq])
        if not eq_now:
            self._split(qp)
            self._setup_solver()
            return
        Aeq, G = self._mats(qp.A.data)
        b, hl, hu, xl, xu = self._vectors(qp)
        self._solver.update(c=qp.q.copy(), A=Aeq, b=b, G=G, h_l=hl, h_u=hu, x_l=xl, x_u=xu)

    def solve(self, x0: np.ndarray | None = None, y0: np.ndarray | None = None) -> QPSolution:
        t0 = time.perf_counter()
        st = self._solver.solve()
        elapsed = time.perf_counter() - t0
        P = self._piqp
        res = self._solver.result
        if st == P.PIQP_SOLVED:
            status = "solved"
        elif st == P.PIQP_PRIMAL_INFEASIBLE:
            status = "infeasible"
        elif st == P.PIQP_MAX_ITER_REACHED:
            status = "inaccurate"
        else:
            status = "failed"
        x = np.array(res.x, dtype=float, copy=True)
        if not np.all(np.isfinite(x)):
            status = "failed"
        obj = objective(self._qp.P, self._qp.q, x) if status in ("solved", "inaccurate") else float("nan")
        return QPSolution(x, None, status, str(st), elapsed, int(res.info.iter), obj)

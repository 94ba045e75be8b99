"""Other QP solvers through qpsolvers (for comparison; no in-place updates).

The standard form ``l <= A x <= u`` is converted on every solve: rows listed as plain variable
bounds become ``lb``/``ub``; rows with ``l == u`` become equalities ``A_eq x = b``; the other
finite sides become ``G x <= h``. That conversion is counted in the solve time, since a caller of
these solvers has to do it too.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from .base import QPData, QPSolution, _require, tolerance_options

__all__ = ["QpsolversBackend", "tolerance_options"]

_BIG = 1e20  # |bound| at or above this counts as absent


class QpsolversBackend:
    """:class:`~hybrid_planner.solvers.base.QPBackend` on ``qpsolvers.solve_problem``.

    Args:
        solver: a qpsolvers solver name (``proxqp``, ``clarabel``, ``daqp``, ``piqp``, ``osqp``).
        tolerance, max_iter: mapped by :func:`tolerance_options`.
        options: extra keyword arguments for the solver.
    """

    _qp: QPData  # set by setup()

    def __init__(self, solver: str, *, tolerance: float = 1e-5, max_iter: int = 4000, options: dict | None = None):
        self._qps = _require("qpsolvers")
        if solver not in self._qps.available_solvers:
            from ..errors import OptionalDependencyError

            raise OptionalDependencyError(solver, "solvers")
        self.solver = solver
        self.name = f"qpsolvers:{solver}"
        self.options = tolerance_options(solver, tolerance, max_iter)
        self.options.update(options or {})

    def setup(self, qp: QPData) -> None:
        self._qp = QPData(qp.P.copy(), np.array(qp.q, copy=True), qp.A.copy(), np.array(qp.l, copy=True),
                          np.array(qp.u, copy=True), np.array(qp.bound_rows), np.array(qp.bound_vars))
        m = qp.A.shape[0]
        self._is_bound = np.zeros(m, dtype=bool)
        self._is_bound[qp.bound_rows] = True

    def update(self, *, q: np.ndarray, l: np.ndarray, u: np.ndarray, Ax: np.ndarray) -> None:
        qp = self._qp
        qp.set_values(q=q, l=l, u=u, Ax=Ax)

    def _problem(self):
        qp = self._qp
        n = qp.n
        P = (qp.P + qp.P.T - sp.diags(qp.P.diagonal())).tocsc()
        lb = np.full(n, -np.inf)
        ub = np.full(n, np.inf)
        bl, bu = qp.l[qp.bound_rows], qp.u[qp.bound_rows]
        lb[qp.bound_vars] = np.where(bl <= -_BIG, -np.inf, bl)
        ub[qp.bound_vars] = np.where(bu >= _BIG, np.inf, bu)
        rest = ~self._is_bound
        A = qp.A.tocsr()[rest]
        l, u = qp.l[rest], qp.u[rest]
        eq = l == u
        up = (~eq) & (u < _BIG)
        lo = (~eq) & (l > -_BIG)
        G = sp.vstack([A[up], -A[lo]], format="csc")
        h = np.concatenate([u[up], -l[lo]])
        Aeq = A[eq].tocsc() if np.any(eq) else None
        beq = l[eq] if np.any(eq) else None
        # solvers without native infinite bounds get a large finite one instead
        if self.solver in ("clarabel", "daqp"):
            ub = np.where(np.isinf(ub), 1e6, ub)
            lb = np.where(np.isinf(lb), -1e6, lb)
        return self._qps.Problem(P, qp.q, G, h, Aeq, beq, lb, ub)

    def solve(self, x0: np.ndarray | None = None, y0: np.ndarray | None = None) -> QPSolution:
        t0 = time.perf_counter()
        problem = self._problem()
        try:
            sol = self._qps.solve_problem(problem, solver=self.solver, initvals=x0, **self.options)
            err = None
        except Exception as exc:  # a solver raising is a failed solve, reported as such
            sol, err = None, exc
        elapsed = time.perf_counter() - t0
        n = self._qp.n
        if sol is None or sol.x is None or not sol.found or not np.all(np.isfinite(sol.x)):
            raw = f"exception: {err!r}" if err is not None else "not found"
            status = "failed"
            extras = getattr(sol, "extras", {}) if sol is not None else {}
            info = str(extras.get("info", "")) + str(extras.get("status", ""))
            if "infeas" in info.lower():
                status = "infeasible"
                raw = info
            return QPSolution(np.full(n, np.nan), None, status, raw, elapsed)
        x = np.asarray(sol.x, dtype=float)
        from .base import objective

        return QPSolution(x, None, "solved", "found", elapsed, -1, objective(self._qp.P, self._qp.q, x))

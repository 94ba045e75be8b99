"""OSQP through its own API: set up once per sparsity pattern, then updated in place and warm-started.

Traps handled here (seen with osqp 1.1.3, see design notes):

* ``update(Ax=...)`` may write into the array it is given — every array passed to OSQP is a copy;
* the rho adapted during one solve carries over to the next (different) QP and slowed warm
  re-solves several-fold — with ``reset_rho`` it is set back to its initial value before each solve;
* a row whose bound switches to or from infinity changes OSQP's row class and forces a
  refactorisation — the caller keeps every row's class fixed (see the refinement's QP builder).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .base import QPData, QPSolution, _require

__all__ = ["OSQPBackend"]

_NO_TIME_LIMIT = 1e10  # OSQP's default time_limit (s): none


class OSQPBackend:
    """:class:`~hybrid_planner.solvers.base.QPBackend` on ``osqp.OSQP``.

    Args:
        tolerance: ``eps_abs`` and ``eps_rel``.
        max_iter: ADMM iteration limit.
        polish: solution polishing (an exact solve on the guessed active set).
        reset_rho: reset rho to ``rho`` before every solve.
        options: further OSQP settings (e.g. ``{"rho": 0.1, "adaptive_rho": False}``).
    """

    name = "osqp"

    def __init__(self, *, tolerance: float = 1e-5, max_iter: int = 4000, polish: bool = True,
                 reset_rho: bool = True, options: dict | None = None):
        self._osqp = _require("osqp")
        # Measured on captured refinement QPs (docs/refinement.md): the rows are already scaled
        # (rad, m), and OSQP's own Ruiz equilibration slowed it ~2x; over-relaxation 1.8 helps.
        # The adapted rho of these QPs settles near 50, and every rho update refactorises the KKT
        # matrix: starting at rho = 50 and adapting only every 50 iterations (when it is 2x off)
        # cut the median solve from ~225 iterations and 5-6 updates to ~175 and 1-2 (session 4,
        # 142 captured QPs: median 4.7 ms, mean 8.5 ms; adapting only when 5x off gave a median
        # of 4.1 ms but a mean of 11.4 ms, from hard QPs that then needed 2000+ iterations).
        self.settings = dict(eps_abs=tolerance, eps_rel=tolerance, max_iter=int(max_iter), polishing=bool(polish),
                             verbose=False, warm_starting=True, rho=50.0, alpha=1.8, scaling=0,
                             adaptive_rho_interval=50, adaptive_rho_tolerance=2.0, polish_refine_iter=5)
        self.settings.update(options or {})
        self.reset_rho = bool(reset_rho)
        self._solver: Any = None
        self._bad_bounds = False
        self._P: Any = None
        self._q: Any = None
        self.n_setups = 0

    def setup(self, qp: QPData) -> None:
        self._bad_bounds = bool(np.any(qp.l > qp.u))
        self._solver = self._osqp.OSQP()
        self._time_limit = _NO_TIME_LIMIT
        self._P = qp.P.copy()
        self._q = np.array(qp.q, dtype=float, copy=True)
        l = np.minimum(qp.l, qp.u) if self._bad_bounds else np.array(qp.l, dtype=float, copy=True)
        self._solver.setup(qp.P.copy(), self._q.copy(), qp.A.copy(), l, np.array(qp.u, dtype=float, copy=True),
                           **self.settings)
        self.n_setups += 1

    def update(self, *, q: np.ndarray, l: np.ndarray, u: np.ndarray, Ax: np.ndarray) -> None:
        # OSQP rejects bounds with l > u with a printed message and keeps the OLD data (it would
        # then "solve" the previous problem): such bounds are trivially infeasible; say so instead.
        self._bad_bounds = bool(np.any(np.asarray(l) > np.asarray(u)))
        if self._bad_bounds:
            return
        self._q = np.array(q, dtype=float, copy=True)
        self._solver.update(q=self._q.copy(), l=np.array(l, dtype=float, copy=True),
                            u=np.array(u, dtype=float, copy=True), Ax=np.array(Ax, dtype=float, copy=True))

    def solve(self, x0: np.ndarray | None = None, y0: np.ndarray | None = None, *,
              reset_rho: bool | None = None, time_limit_s: float | None = None) -> QPSolution:
        """Solve, warm-started from ``x0``/``y0``; ``reset_rho`` overrides the backend's setting once;
        ``time_limit_s`` (> 0) bounds this solve's run time (OSQP's ``time_limit``; status ``failed``
        and ``time_limit_reached`` when it is reached), None lifts the bound. The limit bounds the
        ADMM iterations, not :meth:`setup` (symbolic and numeric factorisation: a budgeted caller
        predicts that) nor :meth:`update` (a refactorisation when ``Ax`` changes)."""
        if self._solver is None:
            raise RuntimeError("OSQPBackend.solve called before setup")
        t0 = time.perf_counter()
        if self._bad_bounds:
            n = self._P.shape[0]
            return QPSolution(np.full(n, np.nan), None, "infeasible", "bounds with l > u", time.perf_counter() - t0)
        if self.reset_rho if reset_rho is None else reset_rho:
            self._solver.update_settings(rho=self.settings["rho"])
        limit = _NO_TIME_LIMIT if time_limit_s is None else min(max(float(time_limit_s), 1e-4), _NO_TIME_LIMIT)
        if limit != self._time_limit:
            self._solver.update_settings(time_limit=limit)
            self._time_limit = limit
        if x0 is not None or y0 is not None:
            self._solver.warm_start(x=None if x0 is None else np.array(x0, dtype=float, copy=True),
                                    y=None if y0 is None else np.array(y0, dtype=float, copy=True))
        res = self._solver.solve(raise_error=False)
        elapsed = time.perf_counter() - t0
        S = self._osqp.SolverStatus
        sv = S(int(res.info.status_val))
        if sv == S.OSQP_SOLVED:
            status = "solved"
        elif sv == S.OSQP_SOLVED_INACCURATE:
            status = "inaccurate"
        elif sv in (S.OSQP_PRIMAL_INFEASIBLE, S.OSQP_PRIMAL_INFEASIBLE_INACCURATE):
            status = "infeasible"
        else:
            status = "failed"
        x = np.array(res.x, dtype=float, copy=True)
        y = np.array(res.y, dtype=float, copy=True)
        obj = float(res.info.obj_val) if status in ("solved", "inaccurate") else float("nan")
        return QPSolution(x, y, status, str(res.info.status), elapsed, int(res.info.iter), obj,
                          time_limit_reached=bool(sv == S.OSQP_TIME_LIMIT_REACHED))

"""The QP form every backend solves, and the backend registry.

Standard form (OSQP's)::

    minimise   1/2 x' P x + q' x
    subject to l <= A x <= u

with ``P`` symmetric positive semidefinite (passed as its upper triangle, CSC) and ``A`` CSC.
A backend is set up once for a sparsity pattern; afterwards only ``q``, ``l``, ``u`` and the
values of ``A`` (``Ax``, in the CSC order of the pattern) change — the refinement keeps the
pattern fixed across its iterations and across calls with the same problem shape.

``bound_rows`` names the rows of ``A`` that are plain variable bounds (one entry, value 1):
backends with native variable bounds (qpsolvers ``lb``/``ub``) use them as such.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import scipy.sparse as sp

from .._validate import check_choice
from ..errors import OptionalDependencyError, OutOfRangeError

__all__ = ["QPData", "QPSolution", "QPBackend", "SOLVER_CHOICES", "QP_STATUSES", "DEFAULT_TOLERANCES", "make_backend", "INF",
           "objective", "QPSOLVERS_NAMES", "AUTO_QPSOLVERS", "resolve_qpsolvers_solver", "tolerance_options"]

#: What OSQP treats as infinity; used for one-sided rows.
INF = 1e30

#: Solver names accepted by :func:`make_backend` and :class:`~hybrid_planner.refine.RefineConfig`.
#: ``"osqp"`` uses OSQP's own API (set up once, updated in place, warm-started); ``"piqp"`` PIQP's
#: own API (set up once, updated); the ``qpsolvers:`` names go through qpsolvers (the problem is
#: converted and handed over on every solve; for comparison).
SOLVER_CHOICES = ("osqp", "piqp", "qpsolvers:osqp", "qpsolvers:proxqp", "qpsolvers:clarabel", "qpsolvers:daqp",
                  "qpsolvers:piqp")

#: The solvers asked for by their qpsolvers name: the refinement's ``qpsolvers:<name>`` choices and the
#: expert's ``ExpertConfig.qp_solver`` (which adds ``"auto"``, :func:`resolve_qpsolvers_solver`).
QPSOLVERS_NAMES = tuple(c.split(":", 1)[1] for c in SOLVER_CHOICES if c.startswith("qpsolvers:"))

#: ``"auto"``: the first installed of these (interior point first: OSQP's ADMM needs thousands of
#: iterations on badly conditioned costs such as the expert's third differences).
AUTO_QPSOLVERS = ("piqp", "clarabel", "osqp")

#: Default tolerance per solver: OSQP (first-order, polished) at 1e-4, the others at their usual 1e-6.
DEFAULT_TOLERANCES = {"osqp": 1e-4, "piqp": 1e-6, "qpsolvers:osqp": 1e-4, "qpsolvers:proxqp": 1e-6,
                      "qpsolvers:clarabel": 1e-6, "qpsolvers:daqp": 1e-6, "qpsolvers:piqp": 1e-6}

#: Normalised QP outcomes: ``solved`` (within tolerance), ``inaccurate`` (the solver says its
#: answer is approximate), ``infeasible`` (primal infeasibility detected), ``failed`` (anything else).
QP_STATUSES = ("solved", "inaccurate", "infeasible", "failed")


@dataclass
class QPData:
    """One QP in standard form (see module docstring).

    Attributes:
        P: (n, n) CSC, upper triangle of the Hessian.
        q: (n,) linear cost.
        A: (m, n) CSC constraint matrix; its pattern is what a backend is set up for.
        l, u: (m,) bounds (``-INF`` / ``INF`` for absent sides).
        bound_rows: (nb,) int, rows of ``A`` that are plain bounds on variable ``bound_vars``.
        bound_vars: (nb,) int.
    """

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    l: np.ndarray
    u: np.ndarray
    bound_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    bound_vars: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    @property
    def n(self) -> int:
        return self.P.shape[0]

    def set_values(self, *, q: np.ndarray, l: np.ndarray, u: np.ndarray, Ax: np.ndarray) -> None:
        """New values for the same pattern, copied (``Ax`` in the CSC order of ``A``)."""
        self.q = np.array(q, dtype=float, copy=True)
        self.l = np.array(l, dtype=float, copy=True)
        self.u = np.array(u, dtype=float, copy=True)
        self.A = sp.csc_matrix((np.array(Ax, dtype=float, copy=True), self.A.indices, self.A.indptr), shape=self.A.shape)

    @property
    def m(self) -> int:
        return self.A.shape[0]


@dataclass(frozen=True)
class QPSolution:
    """Outcome of one solve.

    Attributes:
        x: (n,) primal solution (NaN-free only when ``status`` is solved/inaccurate).
        y: (m,) duals, or None when the backend does not return them in OSQP's convention.
        status: one of :data:`QP_STATUSES`.
        raw_status: the solver's own status text.
        solve_time_s: wall time of the solve call (s), including any data conversion the backend does.
        iterations: solver iterations (-1 if unknown).
        objective: 1/2 x'Px + q'x at ``x`` (NaN when not solved).
        time_limit_reached: the solve stopped at its ``time_limit_s`` (status ``failed``; only
            backends that take a time limit set it).
    """

    x: np.ndarray
    y: np.ndarray | None
    status: str
    raw_status: str
    solve_time_s: float
    iterations: int = -1
    objective: float = float("nan")
    time_limit_reached: bool = False

    @property
    def ok(self) -> bool:
        return self.status in ("solved", "inaccurate")


class QPBackend(Protocol):
    """What the refinement needs from a solver."""

    name: str

    def setup(self, qp: QPData) -> None:
        """Prepare for this pattern (factorisation structure, settings)."""

    def update(self, *, q: np.ndarray, l: np.ndarray, u: np.ndarray, Ax: np.ndarray) -> None:
        """New values for the same pattern (``Ax`` in the CSC order of ``A``)."""

    def solve(self, x0: np.ndarray | None = None, y0: np.ndarray | None = None) -> QPSolution:
        """Solve the current QP, optionally warm-started."""


def objective(qp_P: sp.csc_matrix, q: np.ndarray, x: np.ndarray) -> float:
    """1/2 x'Px + q'x for an upper-triangular ``P``."""
    Px = qp_P @ x + qp_P.T @ x - qp_P.diagonal() * x
    return float(0.5 * x @ Px + q @ x)


def resolve_qpsolvers_solver(name: str, field: str = "qp_solver") -> str:
    """A qpsolvers solver name: ``name`` itself, or for ``"auto"`` the first installed of
    :data:`AUTO_QPSOLVERS` (none installed raises :class:`~hybrid_planner.errors.OutOfRangeError`)."""
    if name != "auto":
        return name
    import qpsolvers

    for cand in AUTO_QPSOLVERS:
        if cand in qpsolvers.available_solvers:
            return cand
    raise OutOfRangeError(field, f"none of {', '.join(AUTO_QPSOLVERS)} is installed (available: {qpsolvers.available_solvers})")


def tolerance_options(solver: str, tolerance: float, max_iter: int | None) -> dict:
    """Each qpsolvers solver's own keyword names for a primal/dual (or gap) tolerance and an iteration
    limit (``max_iter=None``: the solver's default limit); ``{}`` for a solver not listed."""
    if solver == "osqp":
        opts = dict(eps_abs=tolerance, eps_rel=tolerance, max_iter=max_iter, polishing=True, verbose=False)
    elif solver == "proxqp":
        opts = dict(eps_abs=tolerance, eps_rel=0.0, max_iter=max_iter)
    elif solver == "clarabel":
        opts = dict(tol_feas=tolerance, tol_gap_abs=tolerance, tol_gap_rel=tolerance,
                    max_iter=None if max_iter is None else max(200, max_iter // 20))
    elif solver == "daqp":
        opts = dict(primal_tol=tolerance, iter_limit=None if max_iter is None else max(1000, max_iter))
    elif solver == "piqp":
        opts = dict(eps_abs=tolerance, eps_rel=tolerance, max_iter=None if max_iter is None else max(250, max_iter // 20))
    else:
        return {}
    return {k: v for k, v in opts.items() if v is not None}


def make_backend(name: str, *, tolerance: float = 1e-5, max_iter: int = 4000, polish: bool = True,
                 reset_rho: bool = True, options: dict | None = None) -> QPBackend:
    """A fresh backend for solver ``name`` (one of :data:`SOLVER_CHOICES`).

    Args:
        tolerance: the solver's primal/dual (or gap) tolerance, mapped to each solver's own names.
        max_iter: iteration limit (first-order and active-set solvers).
        polish: OSQP's solution polishing.
        reset_rho: OSQP only — reset the step size rho to its initial value before every solve
            (the adapted rho otherwise carries over to the next, different QP).
        options: extra solver keyword arguments, passed through unchanged.
    """
    check_choice("solver", name, SOLVER_CHOICES)
    if name == "piqp":
        from .piqp_backend import PIQPBackend

        return PIQPBackend(tolerance=tolerance, max_iter=min(max_iter, 500), options=options)
    if name == "osqp":
        from .osqp_backend import OSQPBackend

        return OSQPBackend(tolerance=tolerance, max_iter=max_iter, polish=polish, reset_rho=reset_rho,
                           options=options)
    from .qpsolvers_backend import QpsolversBackend

    return QpsolversBackend(name.split(":", 1)[1], tolerance=tolerance, max_iter=max_iter, options=options)


def _require(module: str, extra: str = "solvers"):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise OptionalDependencyError(module, extra) from None

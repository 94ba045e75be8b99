"""QP backends: OSQP through its own API (default) and other solvers through qpsolvers."""

from .base import DEFAULT_TOLERANCES, INF, QP_STATUSES, SOLVER_CHOICES, QPBackend, QPData, QPSolution, make_backend

__all__ = ["DEFAULT_TOLERANCES", "INF", "QP_STATUSES", "SOLVER_CHOICES", "QPBackend", "QPData", "QPSolution", "make_backend"]

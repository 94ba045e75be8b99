"""The data the refinement's steps hand each other: starts, candidates, traces, the SCP context, the
pipeline's progress — and the certificate ranking that decides which candidate is kept.

The ranking (:func:`better`, :func:`ranks_higher`) never trusts a solver: it orders candidates by
their certificates (certified, then safe, then the violation score) and, between equals, by the
merit of the SCP run that made them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .certificate import Certificate
from .geometry import PathEvaluation
from .problem import Problem
from .qp import QPStructure

__all__ = ["Start", "Candidate", "Trace", "ScpContext", "ScpOutcome", "Progress", "better", "ranks_higher",
           "without_goal"]


@dataclass(frozen=True, slots=True)
class Start:
    """A trajectory an SCP run starts from: ``q (T, 7)`` rad, its path evaluation and its certificate."""

    q: np.ndarray
    evaluation: PathEvaluation
    certificate: Certificate


@dataclass(frozen=True, slots=True)
class Candidate:
    """A checked trajectory the refinement may return.

    Attributes:
        q: (T, 7) rad (the very array object of its source: the pipeline asks whether it *is* the proposal).
        certificate: its :class:`~hybrid_planner.refinement.certificate.Certificate` (never from a solver).
        merit: the SCP merit that made it (inf when not comparable: a start not measured, another goal).
    """

    q: np.ndarray
    certificate: Certificate
    merit: float


def better(candidate: Candidate, best: Candidate) -> bool:
    """Whether ``candidate`` ranks strictly above ``best``: certified first, then safe (clear and within
    the limits, the target maybe missed), then the smaller violation (uncertified only, beyond 1e-12),
    then the smaller merit."""
    k, kb = candidate.certificate.rank(), best.certificate.rank()
    if k[:2] != kb[:2]:
        return k[:2] < kb[:2]
    cert, cb = candidate.certificate, best.certificate
    if not cert.certified and abs(cert.violation - cb.violation) > 1e-12:
        return cert.violation < cb.violation
    return candidate.merit < best.merit


def ranks_higher(candidate: Candidate, best: Candidate) -> bool:
    """Whether ``candidate``'s certificate alone ranks strictly above ``best``'s (certified, then safe,
    then the violation score; merits are not compared): the rule for candidates whose merit is not
    comparable with the best's (another target weight, another goal)."""
    return candidate.certificate.rank() < best.certificate.rank()


def without_goal(cert: Certificate) -> Certificate:
    """``cert`` without its joint-goal check (for a goal the refiner chose itself, e.g. from IK)."""
    if cert.goal_reached is None:
        return cert
    reasons = tuple(r for r in cert.reasons if not r.startswith("joint goal missed"))
    certified = bool(cert.collision_free and cert.within_limits and cert.target_reached is not False)
    return replace(cert, certified=certified, reasons=reasons, goal_reached=None, goal_err_rad=float("nan"),
                   violation=0.0 if certified else cert.violation)


@dataclass(slots=True)
class Trace:
    """What the QP solves of one or more SCP runs left behind (mutable; appended to in order).

    Attributes:
        log: one dict per SCP iteration (see :attr:`~hybrid_planner.refinement.config.RefineResult.log`).
        solve_times: wall time of each QP solve (s).  statuses: each solve's normalised status.
        n_iter: QP solves.  out_of_time: the budget cut a run short.
    """

    log: list[dict] = field(default_factory=list)
    solve_times: list[float] = field(default_factory=list)
    statuses: list[str] = field(default_factory=list)
    n_iter: int = 0
    out_of_time: bool = False

    def absorb(self, other: Trace, tag: str) -> None:
        """Append ``other`` (a further run) with its log entries tagged ``tag``."""
        self.log.extend({**e, tag: True} for e in other.log)
        self.solve_times.extend(other.solve_times)
        self.statuses.extend(other.statuses)
        self.n_iter += other.n_iter
        self.out_of_time = self.out_of_time or other.out_of_time


@dataclass(frozen=True, slots=True)
class ScpContext:
    """What one SCP run needs besides its start: the problem, the QP structure and workspace of its shape,
    the call's constant QP data and the trajectory the cost stays near.

    Attributes:
        problem: the :class:`~hybrid_planner.refinement.problem.Problem`.
        structure: the :class:`~hybrid_planner.refinement.qp.QPStructure` of ``(T, n_fixed, mode)``.
        workspace: the refiner's workspace of that shape (``{"structure", "backend"}``; the backend is
            set up on first use and kept).
        consts: :meth:`QPStructure.call_constants` of ``reference`` (the linear cost ``q`` among them).
        reference: (T, 7) rad, the trajectory the cost stays near (the proposal, or the bent proposal).
        target_scale: the target slack weight's factor in the merit (the target push's; 1 otherwise).
    """

    problem: Problem
    structure: QPStructure
    workspace: dict[str, Any]
    consts: dict[str, Any]
    reference: np.ndarray
    target_scale: float = 1.0


@dataclass(frozen=True, slots=True)
class ScpOutcome:
    """The result of one SCP run: its best candidate, its trace, and a failure ``(status, message)``
    when the restoration QP failed (None otherwise)."""

    best: Candidate
    trace: Trace
    failure: tuple[str, str] | None = None


@dataclass(slots=True)
class Progress:
    """The refinement so far, read and advanced by the fallbacks in order (mutable).

    Attributes:
        proposal: the proposal with the executed prefix, checked (the call's first start).
        start: where the main SCP run started (the proposal, or the proposal bent to an IK goal).
        best: the best candidate so far (by :func:`better` / :func:`ranks_higher`).
        trace: every QP solve so far.  failure: the main run's failure, or None.
        note: the message's account of the fallbacks that improved the plan.
        goal: the collision-aware IK goal found for the target (rad), or None.
        ik_clear: :attr:`~hybrid_planner.refinement.config.RefineResult.target_ik_clear`.
    """

    proposal: Start
    start: Start
    best: Candidate
    trace: Trace
    failure: tuple[str, str] | None = None
    note: str = ""
    goal: np.ndarray | None = None
    ik_clear: bool | None = None

    def in_budget(self, problem: Problem) -> bool:
        """Whether an optional further run may start: time is left and no run ended for time (the same
        budget would cut it short too; without a budget nothing ends for time)."""
        return not self.trace.out_of_time and problem.in_time()

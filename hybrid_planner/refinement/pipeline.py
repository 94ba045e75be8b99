"""The refinement as a short pipeline (what :meth:`Refiner.refine <hybrid_planner.refinement.scp.Refiner.refine>` runs)::

    problem  = make_problem(...)                 validate; occupied-target bound; goal conflict
    proposal = check the proposal                returned as is when certified (or unchecked when out of time)
    ctx      = the QP workspace of the shape     (skipped when the budget cannot pay for a new one)
    ctx      = START_REPAIR(ctx, progress)       terminal-IK bend of a blocked end
    main run = run_scp(ctx, start)               the proposal itself is kept if it ranks higher
    for fallback in FALLBACKS:                   cold start, target push, IK-goal re-plan
        if it applies and the budget lasts: offer its candidates to its ranking rule
    result   = finish(problem, progress)         full-resolution report, status, message

One hard deadline (``problem.t_end``) bounds every step: no step starts that would likely end after it,
and once a run ended for time no further run starts (:meth:`Progress.in_budget
<hybrid_planner.refinement.state.Progress.in_budget>`). Without a budget nothing reads the cost
estimates, so results do not depend on the machine.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .budget import MIN_SOLVE_S
from .certificate import Certificate, certify_trajectory, planned_limits
from .config import RefineResult
from .problem import Problem, make_problem, unchecked_certificate
from .scp_run import merit, run_scp
from .state import Candidate, Progress, ScpContext, Start, Trace, better
from .strategies import FALLBACKS, START_REPAIR, Fallback

if TYPE_CHECKING:
    from .scp import Refiner

__all__ = ["refine_problem", "run_fallbacks", "finish"]


def refine_problem(refiner: Refiner, proposal: ArrayLike, obstacles: ArrayLike, q_executed: ArrayLike | None,
                   target_pose: ArrayLike | None, goal_q: ArrayLike | None, t_start: float,
                   t_end: float = np.inf, horizon: int | None = None, settle_blocked: bool | None = None) -> RefineResult:
    """Refine one problem within ``t_end`` (``time.perf_counter()`` s; inf: no budget); see :func:`refine`.
    ``t_start`` is when the call's budget began (a nested re-plan shares its caller's); ``settle_blocked``
    overrides ``RefineConfig.stop_when_blocked_safe`` (None: the config's)."""
    problem = make_problem(refiner, proposal, obstacles, q_executed, target_pose, goal_q, t_start, t_end, horizon,
                           settle_blocked)
    checked = _check_proposal(refiner, problem)
    if isinstance(checked, RefineResult):
        return checked
    progress = Progress(proposal=checked, start=checked, best=Candidate(problem.x0, checked.certificate, np.inf),
                        trace=Trace())
    ctx = _scp_context(refiner, problem)
    if ctx is not None and START_REPAIR.applies(refiner.config, ctx, progress):
        ctx = START_REPAIR(refiner, ctx, progress)
    if ctx is None or progress.trace.out_of_time:  # no time for the QP structure, or for the bent start
        progress.trace.out_of_time = True
        return finish(refiner, problem, progress)
    _main_run(refiner, ctx, progress)
    run_fallbacks(refiner, ctx, progress)
    return finish(refiner, problem, progress)


def _check_proposal(refiner: Refiner, problem: Problem) -> Start | RefineResult:
    """The proposal's path evaluation and certificate — or the call's result: the proposal unchecked
    (the budget ran out before its path could be checked) or certified as it is."""
    cfg, p = refiner.config, problem
    ev0 = refiner._evaluate(p.x0, p.obstacles, p.n_fixed, p.until, t_end=p.t_end)
    if ev0 is None:
        cert0 = unchecked_certificate(refiner.geometry, p.x0, p.obstacles, p.n_fixed, p.target_pose_cert, cfg, p.goal_q)
        message = ("; ".join(cert0.reasons) + " (0 QP solves); the proposal is returned unchecked; stopped by the "
                   "time budget (max_time_s or deadline)")
        return make_result(refiner, p, Candidate(p.x0, cert0, np.inf), "uncertified_collision", message, Trace(),
                           False, out_of_time=True)
    cert0, _ = certify_trajectory(refiner.geometry, p.x0, p.obstacles, p.n_fixed, p.target_pose_cert, cfg, ev0,
                                  goal_q=p.goal_q)
    goal_ok = p.goal_q is None or np.max(np.abs(p.x0[-1] - p.goal_q)) <= 1e-9
    if cert0.certified and cfg.stop_when_certified and goal_ok:
        return make_result(refiner, p, Candidate(p.x0, cert0, np.inf), "certified",
                           "the proposal is already certified; returned unchanged", Trace(), True)
    return Start(p.x0, ev0, cert0)


def _scp_context(refiner: Refiner, problem: Problem) -> ScpContext | None:
    """The SCP context of the problem's shape (its QP structure built on first use and kept); None when a
    new shape's structure and set-up would likely not fit the budget."""
    p = problem
    key = (p.T, p.n_fixed, p.mode)
    if p.budget and key not in refiner._workspaces and \
            time.perf_counter() + refiner.costs("structure", p.T) + refiner.costs("setup", p.T) + MIN_SOLVE_S > p.t_end:
        return None
    ws = refiner._workspace(*key)
    st = ws["structure"]
    return ScpContext(problem=p, structure=st, workspace=ws, consts=st.call_constants(p.proposal, p.q_executed),
                      reference=p.proposal)


def _main_run(refiner: Refiner, ctx: ScpContext, progress: Progress) -> None:
    """The SCP run from the (repaired) start; its trace is the call's, its failure gates the fallbacks,
    and the proposal itself stays the best when it ranks higher than the run's best."""
    p = ctx.problem
    outcome = run_scp(refiner, ctx, progress.start)
    progress.best, progress.trace, progress.failure = outcome.best, outcome.trace, outcome.failure
    ev0, cert0 = progress.proposal.evaluation, progress.proposal.certificate
    m0 = merit(refiner, ctx.structure, p.x0, ctx.reference, ev0, p.target_pose, p.mode)
    as_is = Candidate(p.x0, cert0, m0)
    if better(as_is, progress.best):
        progress.best = as_is


def run_fallbacks(refiner: Refiner, ctx: ScpContext, progress: Progress,
                  fallbacks: tuple[Fallback, ...] = FALLBACKS) -> None:
    """Try ``fallbacks`` in order: each one that applies, while the budget lasts; its candidates, in order,
    replace the best when its ranking rule keeps them (the message's note says so)."""
    for fallback in fallbacks:
        if not (fallback.applies(refiner.config, ctx, progress) and progress.in_budget(ctx.problem)):
            continue
        for candidate in fallback.attempt(refiner, ctx, progress):
            if fallback.keeps(candidate, progress.best):
                progress.best = candidate
                progress.note = fallback.noted(progress.note, refiner.config, ctx, progress)


# ---------------------------------------------------------------------------- the report
def _final_certificate(refiner: Refiner, problem: Problem, best: Candidate, out_of_time: bool) -> tuple[Certificate, bool]:
    """The returned plan's certificate: a failure is re-checked at full sampling resolution (under a
    budget only when it likely fits; a report cut short leaves the last certificate), and the outer-limit
    report is added where the SCP skipped it. Returns (certificate, out_of_time)."""
    cfg, p = refiner.config, problem
    cert, full = best.certificate, False
    if not cert.certified and not out_of_time:
        evf = refiner._evaluate(best.q, p.obstacles, p.n_fixed, p.until, full=True, t_end=p.t_end)
        if evf is not None and not evf.out_of_time:
            cert, _ = certify_trajectory(refiner.geometry, best.q, p.obstacles, p.n_fixed, p.target_pose_cert, cfg, evf,
                                         goal_q=p.goal_q)
            full = True
        out_of_time = out_of_time or (evf is not None and evf.out_of_time)
    if not full and cert.outer_limit_report is cert.limit_report:  # add the outer-limit report
        outer = planned_limits(best.q, p.n_fixed, cfg.outer_limits, cfg)
        cert = replace(cert, outer_limit_report=outer, within_outer_limits=bool(outer.within))
    return cert, out_of_time


def _uncertified_message(refiner: Refiner, problem: Problem, progress: Progress, cert: Certificate,
                         out_of_time: bool) -> tuple[str, str]:
    """(status, message) of a plan that is not certified and did not fail."""
    cfg, p = refiner.config, problem
    status = ("uncertified_collision" if not cert.collision_free else
              "uncertified_limits" if not cert.within_limits else "uncertified_target")
    message = "; ".join(cert.reasons) + f" (best of {progress.trace.n_iter} QP solves{progress.note})"
    ev0 = progress.proposal.evaluation
    now = ev0.sample_lb[ev0.time <= p.n_fixed - 1 + 1e-12]
    if now.size and now.min() < cfg.margin_m:
        message += (f"; the current state (step {p.n_fixed - 1}) is already {now.min():.4f} m from the obstacles, "
                    f"inside the margin, so no plan from it can be certified")
    if progress.best.q is p.x0:
        message += "; no QP solve improved on the proposal, which is returned"
    if out_of_time:
        message += "; stopped by the time budget (max_time_s or deadline)"
    return status, message


def _status_message(refiner: Refiner, problem: Problem, progress: Progress, cert: Certificate,
                    out_of_time: bool) -> tuple[str, str]:
    """(status, message) of the returned plan, with what is known about why it is not certified."""
    cfg, p = refiner.config, problem
    if progress.failure is not None and not cert.certified:
        status, message = progress.failure
        if status == "infeasible" and not progress.proposal.certificate.limit_report.within and p.n_fixed > 1:
            message += "; the executed prefix may already move too fast to stop within the limits"
    elif cert.certified:
        status, message = "certified", f"certified after {progress.trace.n_iter} QP solves" + progress.note
    else:
        status, message = _uncertified_message(refiner, p, progress, cert, out_of_time)
    if cert.certified:
        return status, message
    if progress.ik_clear is False:
        message += ("; collision-aware IK (two searches of 20 restarts) found no configuration at the target that "
                    "clears the obstacles at the last step by the QP margin: the other robot probably stands where "
                    "the arm must end (a search, not a proof; see target_blocked)")
    if p.conflict is not None:
        message += p.conflict
    if p.blocked:
        message += (f"; the target is occupied at the last step: any configuration within the target tolerance "
                    f"is at most {p.bound:.4f} m from the obstacles (margin {cfg.margin_m} m), so no plan that "
                    f"reaches it can be certified")
    return status, message


def finish(refiner: Refiner, problem: Problem, progress: Progress) -> RefineResult:
    """The call's :class:`RefineResult` from the best candidate (see :func:`_final_certificate`)."""
    out_of_time = progress.trace.out_of_time or not problem.in_time()
    cert, out_of_time = _final_certificate(refiner, problem, progress.best, out_of_time)
    status, message = _status_message(refiner, problem, progress, cert, out_of_time)
    return make_result(refiner, problem, Candidate(progress.best.q, cert, progress.best.merit), status, message,
                       progress.trace, progress.proposal.certificate.certified, progress.ik_clear, out_of_time)


def make_result(refiner: Refiner, problem: Problem, best: Candidate, status: str, message: str, trace: Trace,
                proposal_certified: bool, target_ik_clear: bool | None = None,
                out_of_time: bool = False) -> RefineResult:
    """The :class:`RefineResult` of ``best`` (its flags from its certificate; ``time_s`` from the call's start)."""
    cert = best.certificate
    return RefineResult(
        q=np.array(best.q, copy=True), status=status, message=message, certificate=cert, iterations=trace.n_iter,
        time_s=time.perf_counter() - problem.t_start, solve_times_s=tuple(trace.solve_times),
        proposal_certified=bool(proposal_certified), n_fixed=problem.n_fixed, solver=refiner.config.solver,
        qp_statuses=tuple(trace.statuses), log=tuple(trace.log), target_blocked=problem.blocked,
        target_ik_clear=target_ik_clear, out_of_time=bool(out_of_time))

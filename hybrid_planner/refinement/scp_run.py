"""One SCP run: sequential convex programming from one start (TrajOpt-style ℓ1 penalties, trust box).

Loop (one QP solve per iteration), :func:`run_scp`::

    done if the start is certified (stop_when_certified) and meets the joint goal
    if the start breaks an exactly linear row (limits, joint goal): restoration QP without trust box
    repeat: linearise collision (+ target) rows at x_k; solve with box |x - x_k| <= Δ      (_linearise, _solve)
            certify the candidate; ratio = true merit decrease / predicted decrease        (_judge)
            accept if ratio >= accept_ratio (or the candidate is certified and no worse)   (_accepts)
            Δ *= shrink if ratio < 0.25, Δ *= grow if ratio > 0.75                         (_update_trust)
    until certified (stop_when_certified), converged, Δ < Δ_min or max_iterations         (_stops)
    or, on a provably occupied target, safe (stop_when_blocked_safe)                      (settled_when_blocked)

Merit (:func:`merit`): smooth cost + w_collision_slack Σ max(0, m - d) over the worst pair of every row
candidate (robot link or sphere) in every interval — the units the QP's rows are made of — +
w_target_slack |r|₁. The best iterate is kept (:func:`~hybrid_planner.refinement.state.better`) and
returned with its certificate, which never comes from the solver. Under a finite budget no iteration
starts that would likely end after it (:func:`_iteration_fits`), and OSQP's solve is bounded by it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..solvers.base import QPBackend
from .budget import MIN_SOLVE_S, POST_SOLVE_S, eval_units
from .certificate import Certificate, certify_trajectory
from .geometry import PathEvaluation
from .qp import Linearization, QPStructure, candidate_key, linearize, target_residual
from .state import Candidate, ScpContext, ScpOutcome, Start, Trace, better

if TYPE_CHECKING:
    from .problem import Problem
    from .scp import Refiner

__all__ = ["run_scp", "merit", "model_merit", "ScpState", "Trial", "settled_when_blocked"]


# ---------------------------------------------------------------------------- merit
def _collision_violation(refiner: Refiner, n_fixed: int, ev: PathEvaluation) -> float:
    """Σ (m - d) over the worst pair below the QP margin ``m`` of every row candidate (m)."""
    cfg = refiner.config
    m = cfg.margin_m + cfg.plan_margin_extra_m
    sel = (ev.pair_clearance < m) & (ev.time[ev.pair_sample] > n_fixed - 1 + 1e-12)
    if not np.any(sel):
        return 0.0
    key = candidate_key(refiner.geometry, cfg, ev.interval[ev.pair_sample[sel]], ev.pair_robot[sel])
    uk, inv = np.unique(key, return_inverse=True)
    worst = np.full(uk.size, np.inf)
    np.minimum.at(worst, inv, ev.pair_clearance[sel])
    return float(np.sum(m - worst))


def merit(refiner: Refiner, st: QPStructure, q: np.ndarray, reference: np.ndarray, ev: PathEvaluation,
          target_pose: np.ndarray | None, mode: str, scale: float = 1.0) -> float:
    """The true merit of ``q (T, 7)``: its cost near ``reference``, the ℓ1 collision violation of its
    path evaluation ``ev`` and (pose mode) the ℓ1 target residual weighted ``scale`` times."""
    cfg = refiner.config
    viol = _collision_violation(refiner, st.n_fixed, ev)
    value = st.cost(q, reference) + cfg.w_collision_slack * viol
    if mode == "pose":
        assert target_pose is not None  # pose mode: there is a target pose
        r, _ = target_residual(refiner.robot, q[-1], target_pose, jacobian=False)
        value += scale * cfg.w_target_slack * float(np.abs(r).sum())
    return value


def model_merit(refiner: Refiner, st: QPStructure, q: np.ndarray, reference: np.ndarray, lin: Linearization,
                mode: str, scale: float = 1.0) -> float:
    """The QP's merit model at its own linearisation point ``q`` (slacks at their least feasible values)."""
    cfg = refiner.config
    m = cfg.margin_m + cfg.plan_margin_extra_m
    val = st.cost(q, reference) + cfg.w_collision_slack * float(np.maximum(m - lin.clearance, 0.0).sum())
    if mode == "pose" and lin.target_residual is not None:
        val += scale * cfg.w_target_slack * float(np.abs(lin.target_residual).sum())
    return val


# ---------------------------------------------------------------------------- state
@dataclass(slots=True)
class ScpState:
    """The state of one SCP run (mutable).

    Attributes:
        x: (T, 7) rad, the current iterate x_k.  evaluation: its path evaluation.  merit: its merit.
        best: the best candidate so far.  trust: the trust box's half-width Δ (rad).
        restore: the next QP is the restoration QP (no trust box).
        trace: this run's QP solves.
        y_warm: the last solve's duals (the next solve's warm start), or None.
        ev_rejected: the evaluation of the last rejected step (its contacts get rows next time), or None.
        failure: ``(status, message)`` when the restoration QP failed.
    """

    x: np.ndarray
    evaluation: PathEvaluation
    merit: float
    best: Candidate
    trust: float
    restore: bool
    trace: Trace
    y_warm: np.ndarray | None = None
    ev_rejected: PathEvaluation | None = None
    failure: tuple[str, str] | None = None


@dataclass(frozen=True, slots=True)
class Trial:
    """One QP step's candidate, measured.

    Attributes:
        x: (T, 7) rad.  evaluation, certificate: its path evaluation and certificate.  merit: its merit.
        predicted: the QP's model of its merit.  ratio: actual / predicted merit decrease.
        decrease: the actual merit decrease.  step: its largest joint move from x_k (rad).
    """

    x: np.ndarray
    evaluation: PathEvaluation
    certificate: Certificate
    merit: float
    predicted: float
    ratio: float
    decrease: float
    step: float


def _initial_state(refiner: Refiner, ctx: ScpContext, start: Start) -> ScpState:
    p, st = ctx.problem, ctx.structure
    restore = not st.linear_feasible(ctx.consts, start.q, p.goal_q)
    m0 = merit(refiner, st, start.q, ctx.reference, start.evaluation, p.target_pose, p.mode, ctx.target_scale)
    return ScpState(x=start.q, evaluation=start.evaluation, merit=m0, best=Candidate(start.q, start.certificate, m0),
                    trust=refiner.config.trust_region_rad, restore=restore, trace=Trace())


# ---------------------------------------------------------------------------- the run
def run_scp(refiner: Refiner, ctx: ScpContext, start: Start) -> ScpOutcome:
    """One SCP run from ``start`` (at most ``config.max_iterations`` QP solves).

    Returns:
        :class:`~hybrid_planner.refinement.state.ScpOutcome`: the best candidate (the start itself when no
        step improved on it), the run's trace, and the restoration QP's failure if it failed.
    """
    cfg, p = refiner.config, ctx.problem
    state = _initial_state(refiner, ctx, start)
    goal_ok = p.goal_q is None or np.max(np.abs(start.q[-1] - p.goal_q)) <= 1e-9
    if (start.certificate.certified and cfg.stop_when_certified and goal_ok) or settled_when_blocked(p, state.best):
        return ScpOutcome(state.best, state.trace, state.failure)
    t_loop = time.perf_counter()
    for it in range(cfg.max_iterations):
        if not _iteration_fits(refiner, ctx, it, t_loop):
            state.trace.out_of_time = True
            break
        if not _iterate(refiner, ctx, state, it):
            break
    return ScpOutcome(state.best, state.trace, state.failure)


def _after_solve_s(refiner: Refiner, ctx: ScpContext) -> float:
    """What an iteration needs after its solve (s): the candidate's path evaluation and certificate."""
    p = ctx.problem
    end = ctx.structure.T if p.until is None else int(p.until) + 1
    n_obs = p.obstacles.shape[1]
    first = (end - p.n_fixed) * refiner.config.min_substeps + 1
    return refiner.costs("eval", eval_units(first, n_obs, end, refiner.geometry.n_spheres), size=n_obs) + POST_SOLVE_S


def _iteration_fits(refiner: Refiner, ctx: ScpContext, it: int, t_loop: float) -> bool:
    """Whether iteration ``it`` may start: anytime, no iteration starts that would likely end past the
    budget (its expected cost is the mean of this run's iterations so far, and under a budget what its
    steps cost in earlier calls)."""
    p, st = ctx.problem, ctx.structure
    now = time.perf_counter()
    if now >= p.t_end or (it and now + (now - t_loop) / it > p.t_end):
        return False
    if p.budget:
        need = refiner.costs("prep", st.T, size=p.obstacles.shape[1]) + MIN_SOLVE_S + _after_solve_s(refiner, ctx)
        if ctx.workspace["backend"] is None:
            need += refiner.costs("setup", st.T)
        if now + need > p.t_end:
            return False
    return True


def _iterate(refiner: Refiner, ctx: ScpContext, state: ScpState, it: int) -> bool:
    """One SCP iteration: linearise, solve, judge the candidate, update the state; False: the run stops."""
    box = np.inf if state.restore else state.trust
    lin, backend = _linearise(refiner, ctx, state, box)
    sol = _solve(refiner, ctx, state, backend, it)
    entry = {"iteration": it, "trust_region_rad": float(box), "restoration": bool(state.restore),
             "qp_status": sol.status, "active_rows": int(lin.interval.size), "solve_time_s": sol.solve_time_s}
    if sol.time_limit_reached:  # the budget ended the solve: no candidate, no failure verdict
        state.trace.log.append({**entry, "accepted": False, "time_limit": True})
        state.trace.out_of_time = True
        return False
    if not sol.ok:
        return _failed_solve(refiner, ctx, state, sol, entry)
    state.y_warm = sol.y
    p = ctx.problem
    x_new = ctx.structure.trajectory(sol.x, p.q_executed)
    ev_new = refiner._evaluate(x_new, p.obstacles, p.n_fixed, p.until, t_end=p.t_end)
    if ev_new is None:  # the budget ran out before the candidate could be checked: dropped
        state.trace.log.append({**entry, "accepted": False, "unchecked": True})
        state.trace.out_of_time = True
        return False
    trial = _judge(refiner, ctx, state, lin, sol.x, x_new, ev_new)
    return _advance(refiner, state, trial, entry) and not settled_when_blocked(p, state.best)


def _linearise(refiner: Refiner, ctx: ScpContext, state: ScpState, box: float) -> tuple[Linearization, QPBackend]:
    """The QP at the iterate with trust box ``box`` (rad; inf: none), loaded into the workspace's
    backend (set up on its first use). Returns (linearisation, backend)."""
    p, st, cfg = ctx.problem, ctx.structure, refiner.config
    t_prep = time.perf_counter()
    lin = linearize(refiner.geometry, state.evaluation, p.n_fixed, st.K, cfg, state.x, p.target_pose, p.mode,
                    p.obstacles, extra=state.ev_rejected)
    Ax, l, u = st.values(ctx.consts, state.x, box, lin, p.goal_q)
    backend, fresh = refiner._backend(ctx.workspace, st.qp(ctx.consts, Ax, l, u))
    if not fresh:
        backend.update(q=ctx.consts["q"], l=l, u=u, Ax=Ax)
        refiner.costs.note("prep", time.perf_counter() - t_prep, st.T, size=p.obstacles.shape[1])
    return lin, backend


def _solve(refiner: Refiner, ctx: ScpContext, state: ScpState, backend, it: int):
    """Solve the loaded QP warm-started at the iterate (the first solve of a run: zero duals, rho reset);
    under a budget OSQP's own time limit leaves what the candidate's check will need."""
    p, st = ctx.problem, ctx.structure
    kw = {}
    if hasattr(backend, "reset_rho"):  # OSQP's own API: bound the solve by the budget too
        kw["time_limit_s"] = None if not p.budget else max(p.t_end - time.perf_counter() - _after_solve_s(refiner, ctx),
                                                           1e-4)
        if it == 0:
            kw["reset_rho"] = True
    y0 = state.y_warm if it and state.y_warm is not None else np.zeros(st.m)
    sol = backend.solve(st.warm_x(state.x), y0, **kw)
    state.trace.n_iter += 1
    state.trace.solve_times.append(sol.solve_time_s)
    state.trace.statuses.append(sol.status)
    return sol


def _failed_solve(refiner: Refiner, ctx: ScpContext, state: ScpState, sol, entry: dict) -> bool:
    """A solve without a solution: a failed restoration ends the run with a failure verdict; otherwise
    the trust box shrinks and the run goes on while it is above its minimum."""
    cfg = refiner.config
    state.trace.log.append({**entry, "accepted": False})
    if state.restore:
        state.failure = ("infeasible" if sol.status == "infeasible" else "solver_failed",
                         f"the restoration QP (limits{', joint goal' if ctx.problem.goal_q is not None else ''} and the "
                         f"executed prefix, no trust box) is {sol.status} ({sol.raw_status})")
        return False
    state.trust *= cfg.trust_shrink
    state.y_warm = None
    return not state.trust < cfg.trust_region_min_rad


def _judge(refiner: Refiner, ctx: ScpContext, state: ScpState, lin: Linearization, z: np.ndarray,
           x_new: np.ndarray, ev_new: PathEvaluation) -> Trial:
    """Certify the candidate ``x_new`` and compare its true merit decrease with the QP's prediction."""
    p, st, cfg, scale = ctx.problem, ctx.structure, refiner.config, ctx.target_scale
    cert_new, _ = certify_trajectory(refiner.geometry, x_new, p.obstacles, p.n_fixed, p.target_pose_cert, cfg, ev_new,
                                     outer=False, goal_q=p.goal_q)
    merit_new = merit(refiner, st, x_new, ctx.reference, ev_new, p.target_pose, p.mode, scale)
    predicted = st.cost(x_new, ctx.reference) + cfg.w_collision_slack * float(z[st.var["collision_slack"]].sum()) \
        + scale * cfg.w_target_slack * float(z[st.var["target_slack"]].sum())
    # the rows may include contacts that x_k's own samples missed (rows carried over from a
    # rejected step): measure x_k on the QP's model too, so the predicted decrease is not negative
    ref = max(state.merit, model_merit(refiner, st, state.x, ctx.reference, lin, p.mode, scale))
    dec_pred = ref - predicted
    dec_act = ref - merit_new
    ratio = dec_act / dec_pred if dec_pred > 1e-12 else (1.0 if dec_act >= -1e-12 else -1.0)
    return Trial(x_new, ev_new, cert_new, merit_new, predicted, ratio, dec_act, float(np.max(np.abs(x_new - state.x))))


def _accepts(refiner: Refiner, restore: bool, trial: Trial) -> bool:
    """A restoration step is always taken; another when the ratio reaches ``accept_ratio`` or the
    candidate is certified and no worse."""
    if restore:
        return True
    return trial.ratio >= refiner.config.accept_ratio or (trial.certificate.certified and trial.decrease >= -1e-9)


def _update_trust(refiner: Refiner, state: ScpState, trial: Trial) -> None:
    """Shrink the box after a poor step (from the step actually taken, so the next QP differs), grow it
    after a good one that used the whole box."""
    cfg = refiner.config
    if trial.ratio < 0.25:
        state.trust = min(state.trust, trial.step) * cfg.trust_shrink
    elif trial.ratio > 0.75 and trial.step >= 0.99 * state.trust:
        state.trust = min(state.trust * cfg.trust_grow, cfg.trust_region_max_rad)


def _advance(refiner: Refiner, state: ScpState, trial: Trial, entry: dict) -> bool:
    """Accept or reject ``trial``, keep it if it is the best so far, log it; False: the run stops."""
    restore_step = state.restore
    accept = _accepts(refiner, restore_step, trial)
    if not restore_step:
        _update_trust(refiner, state, trial)
    state.trace.log.append({**entry, "accepted": bool(accept), "merit": trial.merit, "merit_before": state.merit,
                            "predicted": trial.predicted, "ratio": float(trial.ratio), "step_rad": trial.step,
                            "certified": trial.certificate.certified,
                            "min_clearance_m": trial.certificate.min_clearance_m})
    candidate = Candidate(trial.x, trial.certificate, trial.merit)
    if better(candidate, state.best):
        state.best = candidate
    if accept:
        state.x, state.evaluation, state.merit = trial.x, trial.evaluation, trial.merit
        state.restore = False
        state.ev_rejected = None
    else:
        state.ev_rejected = trial.evaluation
    return not _stops(refiner, state, trial, accept, restore_step)


def settled_when_blocked(problem: Problem, best: Candidate) -> bool:
    """``stop_when_blocked_safe`` (``problem.settle_blocked``): the target is provably occupied (no
    certificate is possible) and ``best`` is already safe, so refining the approach further is left to a
    later call."""
    return bool(problem.settle_blocked and problem.blocked and best.certificate.safe)


def _stops(refiner: Refiner, state: ScpState, trial: Trial, accept: bool, restore_step: bool) -> bool:
    """Certified (``stop_when_certified``), converged (no move, or no real progress), or the box below
    its minimum."""
    cfg = refiner.config
    if trial.certificate.certified and cfg.stop_when_certified:
        return True
    if accept and (trial.step < cfg.step_tol_rad
                   or (not restore_step and 0.0 <= trial.decrease <= 1e-4 * max(1.0, abs(state.merit)))):
        return True
    return state.trust < cfg.trust_region_min_rad

"""The refinement as a pipeline (issue 16, item 1): the frozen problem context, one SCP run as a function
over its state, the start repair and the fallbacks as named strategies with one signature, tried in order
under one budget and kept by the certificate ranking. ``benchmarks/check_same_plans.py`` checks that the
restructuring changed no plan; these tests pin the structure's contracts."""

import dataclasses
import inspect
import time

import numpy as np
import pytest

from hybrid_planner.refine import RefineConfig, Refiner, certify
from hybrid_planner.refinement import pipeline, strategies
from hybrid_planner.refinement.crafted import crafted_problem, min_jerk
from hybrid_planner.refinement.problem import Problem, make_problem
from hybrid_planner.refinement.scp_run import run_scp
from hybrid_planner.refinement.state import (Candidate, Progress, ScpContext, Start, Trace, better, ranks_higher,
                                             without_goal)
from hybrid_planner.robot import load_panda
from hybrid_planner.robot.spheres import load_sphere_model
from hybrid_planner.robot.sphere_kinematics import sphere_positions

ROBOT = load_panda()
SPHERES = load_sphere_model("panda")


@pytest.fixture(scope="module")
def prob():
    return crafted_problem(0)


def _short(p):
    """The crafted proposal stopped halfway (its end 18-22 cm from the target)."""
    return min_jerk(p.proposal[0], 0.5 * (p.proposal[0] + p.goal_q), p.proposal.shape[0])


def _elbow(p):
    """An obstacle on the elbow of the proposal's final configuration (a blocked end)."""
    P = sphere_positions(ROBOT, SPHERES, p.proposal[-1])
    return np.broadcast_to(np.r_[P[SPHERES.indices_of("panda_link4"), :3].mean(axis=0), 0.03], (34, 1, 4)).copy()


def prepared(cfg: RefineConfig, proposal, obstacles, target_pose, *, main_run: bool = True, t_end: float = np.inf):
    """(refiner, ctx, progress) as the pipeline has them before the fallbacks (the main run done)."""
    r = Refiner(cfg)
    problem = make_problem(r, proposal, obstacles, None, target_pose, None, time.perf_counter(), t_end, None)
    start = pipeline._check_proposal(r, problem)
    assert isinstance(start, Start), "the proposal must not be certified as it is"
    progress = Progress(proposal=start, start=start, best=Candidate(problem.x0, start.certificate, np.inf),
                        trace=Trace())
    ctx = pipeline._scp_context(r, problem)
    if main_run:
        pipeline._main_run(r, ctx, progress)
    return r, ctx, progress


def assert_checked(c: Candidate, ctx: ScpContext):
    """The candidate's certificate says what an independent certificate of its trajectory says."""
    p = ctx.problem
    indep = certify(c.q, p.obstacles, n_fixed=p.n_fixed, target_pose=p.target_pose)
    for f in ("collision_free", "within_limits", "target_reached", "certified"):
        assert getattr(c.certificate, f) == getattr(indep, f), f


# ---------------------------------------------------------------------------- the structure
def test_the_strategies_are_named_and_ordered():
    assert isinstance(strategies.START_REPAIR, strategies.TerminalIkBend)
    assert [type(f) for f in strategies.FALLBACKS] == [strategies.ColdStart, strategies.TargetPush,
                                                      strategies.IkGoalReplan]
    assert [f.name for f in strategies.FALLBACKS] == ["fallback", "target_push", "ik_goal"]  # = the log tags
    assert pipeline.run_fallbacks.__defaults__ == (strategies.FALLBACKS,)
    for f in strategies.FALLBACKS:  # one signature
        assert isinstance(f, strategies.Fallback)
        assert list(inspect.signature(f.attempt).parameters) == ["refiner", "ctx", "progress"]
        assert list(inspect.signature(f.applies).parameters) == ["config", "ctx", "progress"]


def test_the_context_and_candidates_are_frozen_and_slotted(prob):
    r, ctx, progress = prepared(RefineConfig(), prob.proposal, _elbow(prob), prob.target_pose, main_run=False)
    for obj in (ctx, ctx.problem, progress.best, progress.proposal):
        assert not hasattr(obj, "__dict__")
        with pytest.raises(dataclasses.FrozenInstanceError):
            obj.__setattr__(dataclasses.fields(obj)[0].name, None)
    assert isinstance(ctx.problem, Problem) and ctx.problem.n_fixed == 1 and ctx.problem.T == 34
    assert ctx.reference is ctx.problem.proposal and not ctx.problem.budget


def test_one_scp_run_is_a_function_of_its_start(prob):
    r, ctx, progress = prepared(RefineConfig(), prob.proposal, prob.obstacles, prob.target_pose, main_run=False)
    out = run_scp(r, ctx, progress.start)
    again = run_scp(r, ctx, progress.start)  # the workspace is reused; nothing else carries over
    np.testing.assert_array_equal(out.best.q, again.best.q)
    assert out.trace.n_iter == again.trace.n_iter == len(out.trace.log) == len(out.trace.solve_times) > 0
    assert out.best.certificate.certified and out.failure is None and not out.trace.out_of_time
    assert_checked(out.best, ctx)
    # a certified start ends the run before any solve, and the start itself is the best
    ev = r._evaluate(out.best.q, ctx.problem.obstacles, ctx.problem.n_fixed)
    done = run_scp(r, ctx, Start(out.best.q, ev, out.best.certificate))
    assert done.trace.n_iter == 0 and done.best.q is out.best.q


# ---------------------------------------------------------------------------- each strategy's contract
def test_the_start_repair_bends_a_blocked_end(prob):
    r, ctx, progress = prepared(RefineConfig(), prob.proposal, _elbow(prob), prob.target_pose, main_run=False)
    assert strategies.START_REPAIR.applies(r.config, ctx, progress)
    bent = strategies.START_REPAIR(r, ctx, progress)
    assert progress.ik_clear is True and progress.goal is not None
    assert progress.start is not progress.proposal and bent.reference is progress.start.q
    np.testing.assert_allclose(progress.start.q[-1], np.clip(progress.goal, ROBOT.limits.q_min, ROBOT.limits.q_max))
    assert "bent towards" in progress.note
    indep = certify(progress.start.q, ctx.problem.obstacles, target_pose=prob.target_pose)
    assert progress.start.certificate.collision_free == indep.collision_free
    # a clear end needs no repair
    _, ctx2, progress2 = prepared(RefineConfig(), prob.proposal, prob.obstacles, prob.target_pose, main_run=False)
    assert not strategies.START_REPAIR.applies(r.config, ctx2, progress2)


def _bumped(p):
    """The crafted proposal with a bump on joint 1 (zero at both ends): not the minimum-jerk path."""
    t = np.linspace(0.0, 1.0, p.proposal.shape[0])
    return p.proposal + np.outer(0.15 * np.sin(np.pi * t) ** 2, np.eye(7)[0])


@pytest.mark.parametrize("which, cfg, proposal, obstacles, keeps", [
    ("fallback", dict(terminal_ik=False), _bumped, "elbow", False),
    ("target_push", dict(w_target_slack=1.0, terminal_ik=False), _short, "ghost", True),
    ("ik_goal", dict(w_target_slack=1e-3, target_push=1.0), _short, "ghost", True),
])
def test_each_fallback_returns_checked_candidates(prob, which, cfg, proposal, obstacles, keeps):
    obs = _elbow(prob) if obstacles == "elbow" else prob.obstacles
    r, ctx, progress = prepared(RefineConfig(**cfg), proposal(prob), obs, prob.target_pose)
    (fb,) = [f for f in strategies.FALLBACKS if f.name == which]
    assert fb.applies(r.config, ctx, progress)
    n0 = progress.trace.n_iter
    out = fb.attempt(r, ctx, progress)
    assert isinstance(out, tuple) and 1 <= len(out) <= 2
    for c in out:
        assert isinstance(c, Candidate)
        assert_checked(c, ctx)
    assert progress.trace.n_iter > n0  # its QP solves are in the trace, tagged with its name
    assert all(e.get(which) for e in progress.trace.log[n0:])
    if keeps:  # on these problems it improves the plan
        assert any(fb.keeps(c, progress.best) for c in out)


def test_the_cold_start_offers_nothing_where_the_main_run_started(prob):
    # the crafted proposal is the minimum-jerk path to its end: the cold start would repeat the main run
    r, ctx, progress = prepared(RefineConfig(terminal_ik=False), prob.proposal, _elbow(prob), prob.target_pose)
    cold = strategies.FALLBACKS[0]
    n0 = progress.trace.n_iter
    assert cold.applies(r.config, ctx, progress) and cold.attempt(r, ctx, progress) == ()
    assert progress.trace.n_iter == n0 and not progress.trace.out_of_time


def test_a_fallback_that_does_not_apply_is_not_tried(prob):
    r, ctx, progress = prepared(RefineConfig(), prob.proposal, prob.obstacles, prob.target_pose)
    assert progress.best.certificate.certified  # nothing left to do
    assert not any(f.applies(r.config, ctx, progress) for f in strategies.FALLBACKS)


# ---------------------------------------------------------------------------- the pipeline's rules
class Spy(strategies.Fallback):
    """A fallback that always applies and offers given candidates."""

    name = "spy"

    def __init__(self, offers=()):
        self.offers, self.calls = tuple(offers), 0

    def applies(self, config, ctx, progress):
        return True

    def attempt(self, refiner, ctx, progress):
        self.calls += 1
        return self.offers

    def noted(self, note, config, ctx, progress):
        return note + " (spy)"


def test_no_strategy_runs_when_the_budget_is_spent(prob):
    r, ctx, progress = prepared(RefineConfig(), prob.proposal, _elbow(prob), prob.target_pose)
    spy = Spy()
    progress.trace.out_of_time = True  # a run ended for time: the same budget would cut the next one short
    pipeline.run_fallbacks(r, ctx, progress, (spy,))
    assert spy.calls == 0
    progress.trace.out_of_time = False
    spent = dataclasses.replace(ctx, problem=dataclasses.replace(ctx.problem, t_end=time.perf_counter() - 1.0))
    pipeline.run_fallbacks(r, spent, progress, (spy,))
    assert spy.calls == 0
    roomy = dataclasses.replace(ctx, problem=dataclasses.replace(ctx.problem, t_end=time.perf_counter() + 60.0))
    pipeline.run_fallbacks(r, roomy, progress, (spy, spy))
    assert spy.calls == 2


def test_no_fallback_runs_after_the_main_run_ran_out_of_time(prob, monkeypatch):
    calls = []
    for f in strategies.FALLBACKS:
        monkeypatch.setattr(type(f), "attempt", lambda self, *a: calls.append(self.name) or ())
    r = Refiner(RefineConfig(terminal_ik=False))
    r.costs.rate = {"prep": 3600.0}  # no SCP iteration fits: the main run ends for time at once
    res = r.refine(prob.proposal, _elbow(prob), target_pose=prob.target_pose, deadline=time.perf_counter() + 5.0)
    assert res.out_of_time and res.iterations == 0 and not res.certified and calls == []
    free = r.refine(prob.proposal, _elbow(prob), target_pose=prob.target_pose)  # no budget: they are tried
    assert not free.out_of_time and calls


def test_candidates_are_kept_by_the_certificate_ranking(prob):
    r, ctx, progress = prepared(RefineConfig(terminal_ik=False), prob.proposal, _elbow(prob), prob.target_pose)
    best = progress.best
    assert not best.certificate.certified
    worse = Candidate(best.q, dataclasses.replace(best.certificate, violation=best.certificate.violation + 1.0), 0.0)
    same_rank_lower_merit = Candidate(best.q, best.certificate, best.merit - 1.0)
    certified = Candidate(best.q, dataclasses.replace(best.certificate, certified=True, collision_free=True,
                                                      within_limits=True, target_reached=True, violation=0.0), np.inf)
    assert better(certified, best) and ranks_higher(certified, best)
    assert not better(worse, best) and not ranks_higher(worse, best)
    assert better(same_rank_lower_merit, best) and not ranks_higher(same_rank_lower_merit, best)
    cold, push, ik = strategies.FALLBACKS
    assert cold.keeps(same_rank_lower_merit, best) and not push.keeps(same_rank_lower_merit, best)
    assert not ik.keeps(same_rank_lower_merit, best)
    # the pipeline folds the offers in order against the best so far, noting each kept one
    spy = Spy([worse, certified, same_rank_lower_merit])
    pipeline.run_fallbacks(r, ctx, progress, (spy,))
    assert progress.best is certified and progress.note.count("(spy)") == 1


def test_a_joint_goal_the_refiner_chose_is_not_the_callers(prob):
    res = Refiner(RefineConfig()).refine(prob.proposal, prob.obstacles, target_pose=prob.target_pose,
                                         goal_q=prob.goal_q + 0.01)
    cert = res.certificate
    assert cert.goal_reached is not None
    dropped = without_goal(cert)
    assert dropped.goal_reached is None and not any(s.startswith("joint goal missed") for s in dropped.reasons)
    assert dropped.certified == bool(cert.collision_free and cert.within_limits and cert.target_reached is not False)

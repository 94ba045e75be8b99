"""``Planner.resume`` (between two replans, take a phase that a stop or a short path left unfinished on
to its target) and the executor's resumed replans (``EvalConfig(resume=True)``), against hand-built
cases where the answer is known and an independent check of the target pose and the clearance."""

import numpy as np
import pytest
from test_contingency import ROBOT, FixedPolicy, obs_at, obstacle_on_the_way, turning
from test_monitor import FAR, MARGIN, ScriptedPlanner, _Result, least_distance

from hybrid_planner import Planner
from hybrid_planner.errors import InputError, OutOfRangeError
from hybrid_planner.evaluation import EvalConfig, Executor, synthetic_episodes
from hybrid_planner.evaluation.metrics import episode_metrics
from hybrid_planner.evaluation.planners import PlannerAdapter, SimplePlan
from hybrid_planner.evaluation.run import run_arrays
from hybrid_planner.planner import DEFAULT_RESUME_S, RESUME_GAIN_M
from hybrid_planner.refine import RefineConfig

TARGET = ROBOT.ee_pose(turning()[-1])


def planner(**kw):
    # the whole phase checked (no receding horizon), so that an obstacle on the target blocks a certificate
    kw = {"forecast": "static", "deadline_s": None, "reachable_steps": 0, "horizon_steps": None, **kw}
    return Planner(policy=FixedPolicy(turning()), **kw)


def on_target():
    """(1, 4) an obstacle standing on the target: no plan that reaches it can be certified."""
    return obstacle_on_the_way(turning(), 33)


def blocked_plan(p):
    res = p.plan(obs_at(turning(), 0, on_target()))
    assert not res.certified and res.certificate.safe  # safe, short of the occupied target
    assert res.status in ("uncertified_target", "fallback_stop")
    return res


def end_error_m(q):
    return float(np.linalg.norm(ROBOT.ee_pose(q[-1])[:3] - TARGET[:3]))


def test_a_phase_stopped_short_resumes_once_the_target_is_free():
    p = planner()
    res = blocked_plan(p)
    assert end_error_m(res.q) > RefineConfig().target_tol_pos_m
    new = p.resume(obs_at(res.q, 3, FAR), res)  # the other arm has left
    assert new is not None and new.certified and new.status == "certified"
    np.testing.assert_array_equal(new.q[:4], res.q[:4])  # from where the arm is
    # independent: it ends at the target, and keeps clear of the obstacle over its covered steps
    assert end_error_m(new.q) <= RefineConfig().target_tol_pos_m
    assert least_distance(new.q[3:], FAR) >= MARGIN
    assert new.certificate.assumption.first_step == 3


def test_a_try_that_finds_nothing_better_returns_none_and_leaves_the_planner_as_it_was():
    # plan() refines its approach to convergence here, so a try from the same forecast gets no closer
    p = planner(refine=RefineConfig(stop_when_blocked_safe=False))
    res = blocked_plan(p)
    state = (p._pending, p._contingency)
    # still occupied: keep the running plan (a budget the try does not need, so the outcome is not timing's)
    assert p.resume(obs_at(res.q, 3, on_target()), res, budget_s=1.0) is None
    assert (p._pending, p._contingency) == state


def test_a_certified_plan_has_nothing_to_resume():
    p = planner()
    res = p.plan(obs_at(turning(), 0, FAR))
    assert res.certified and p.resume(obs_at(res.q, 3, FAR), res) is None


def test_bad_input_to_resume_names_the_field():
    p = planner()
    res = blocked_plan(p)
    with pytest.raises(InputError, match="obs"):
        p.resume(res, res)
    with pytest.raises(InputError, match="plan"):
        p.resume(obs_at(res.q, 3, FAR), res.q)
    for bad in (0.0, -1.0, 2.0, float("nan"), True):
        with pytest.raises(OutOfRangeError, match="budget_s"):
            p.resume(obs_at(res.q, 3, FAR), res, budget_s=bad)
    later = p.plan(obs_at(res.q, 5, on_target()))  # a plan made at step 5 cannot be resumed at step 3
    with pytest.raises(OutOfRangeError, match=r"obs\.t.*step 5.*step 3"):
        p.resume(obs_at(res.q, 3, FAR), later)
    with pytest.raises(OutOfRangeError, match="resume_s"):
        planner(resume_s=0.0)
    assert planner().resume_s == DEFAULT_RESUME_S


def test_the_evaluation_adapter_passes_resume_on_only_for_refined_planners():
    p = planner()
    assert PlannerAdapter(p, "x", True, "static").resume == p.resume
    assert not hasattr(PlannerAdapter(p, "raw", False, None), "resume")


# ---------------------------------------------------------------------------- the executor's resumed replans
@pytest.fixture(scope="module")
def episode():
    return synthetic_episodes(1, seed=0)[0]


class _Plan(_Result):
    """A scripted result with a status and a claim."""

    def __init__(self, q, status, certified):
        SimplePlan.__init__(self, q=q, timings={"total_s": 0.001}, status=status, certified=certified)
        self.certificate = object()


class StoppingPlanner(ScriptedPlanner):
    """Its grid plans are stops (safe, not certified); ``resume`` finds a certified plan at ``found``."""

    def __init__(self, found=(5,)):
        super().__init__(unclear=())
        self.found, self.tried = set(found), []

    def plan(self, obs):
        return _Plan(super().plan(obs).q, "fallback_stop", False)

    def resume(self, obs, result):
        assert isinstance(result, _Plan) and not result.certified  # only a plan short of its target
        self.tried.append((obs.phase, obs.t))
        if obs.t not in self.found:
            return None
        q = self.ref.copy()
        q[: obs.t + 1] = obs.joints
        return _Plan(q, "certified", True)


def test_a_stopped_phase_switches_to_the_plan_resume_finds_and_keeps_the_grid(episode):
    pl = StoppingPlanner(found=(5,))
    cfg = EvalConfig(mesh_check=False, monitor=True, resume=True)
    with Executor(cfg) as ex:
        rec = ex.run_episode(pl, episode)
    ph = rec.phases[0]
    assert [(c.step, c.early, c.resumed, c.certified) for c in ph.plans[:3]] == [
        (0, False, False, False), (5, True, True, True), (8, False, False, False)]
    # tried at each step between while the running plan was a stop; never while the resumed plan (certified) ran
    assert [t for p, t in pl.tried if p == 0][:5] == [1, 2, 3, 4, 5]
    assert 6 not in [t for p, t in pl.tried if p == 0] and 9 in [t for p, t in pl.tried if p == 0]
    mons = {m.step: m for m in ph.monitors}
    assert np.isfinite(mons[4].resume_ms) and not mons[4].resumed and mons[5].resumed
    assert np.isnan(mons[6].resume_ms)  # no try: the plan it ran then was certified
    A = run_arrays([rec], [episode_metrics(rec, config=cfg)], cfg)
    assert A["resume_ms"].size == len(pl.tried) and int(A["resume_found"].sum()) == 3  # once per phase
    assert A["early_index"].tolist() == [[0, p, 5] for p in range(3)] and A["early_resumed"].all()


def test_without_resume_the_executor_only_monitors(episode):
    pl = StoppingPlanner(found=range(34))
    with Executor(EvalConfig(mesh_check=False, monitor=True, resume=False)) as ex:
        rec = ex.run_episode(pl, episode)
    assert pl.tried == [] and all(not c.resumed for ph in rec.phases for c in ph.plans) and pl.asked


def test_resume_option_is_checked():
    assert EvalConfig().resume  # the default loop resumes stopped phases
    with pytest.raises(OutOfRangeError, match="resume"):
        EvalConfig(resume=1)


def test_plan_calls_settle_on_an_occupied_target_and_resume_tries_do_not(monkeypatch):
    # RefineConfig(stop_when_blocked_safe=True), the default: plan() stops at its first safe plan towards a
    # target the forecast provably occupies; a resume try refines its approach on (getting closer is what it is for)
    assert RefineConfig().stop_when_blocked_safe
    p = planner()
    seen = []
    orig = p.refiner.refine

    def spy(*a, **kw):
        r = orig(*a, **kw)
        seen.append((kw.get("stop_when_blocked_safe"), r.target_blocked, r.iterations))
        return r

    monkeypatch.setattr(p.refiner, "refine", spy)  # the refiner is shared (get_refiner's cache): restored after
    res = blocked_plan(p)
    assert seen[0][:2] == (None, True)  # the config's setting, on a blocked target
    settled_iterations = seen[0][2]
    seen.clear()
    new = p.resume(obs_at(res.q, 3, on_target()), res, budget_s=1.0)
    assert seen and all(s is False for s, _, _ in seen)
    # the try refines on from where plan() settled: safe, and ending at least RESUME_GAIN_M closer
    assert new is not None and new.certificate.safe and not new.certified
    assert end_error_m(new.q) <= end_error_m(res.q) - RESUME_GAIN_M
    assert least_distance(new.q[3:], on_target()) >= MARGIN
    # independent of the spy: the same plan() without the setting refines on for more QP solves
    full = blocked_plan(planner(refine=RefineConfig(stop_when_blocked_safe=False)))
    assert full.refine_result.target_blocked is True and full.refine_result.iterations > settled_iterations


def test_refine_rejects_a_bad_stop_when_blocked_safe():
    p = planner()
    with pytest.raises(InputError, match="stop_when_blocked_safe"):
        p.refiner.refine(turning(), np.zeros((34, 0, 4)), stop_when_blocked_safe="yes")
    with pytest.raises(OutOfRangeError, match="stop_when_blocked_safe"):
        RefineConfig(stop_when_blocked_safe=1)

"""The time budget as a hard bound (issue 15): ``refine(..., deadline=...)`` / ``max_time_s`` never start
a step they cannot finish, the path evaluation and OSQP stop at the deadline, and whatever the budget
cut short is reported honestly — never certified unless checked. Timing-free where possible (a fake
clock, estimates set by hand); one wall-clock check with slack for a shared machine."""

import time

import numpy as np
import pytest

from hybrid_planner.errors import OutOfRangeError
from hybrid_planner.refine import RefineConfig, certify, get_refiner, refine
from hybrid_planner.refinement import geometry as geometry_module
from hybrid_planner.refinement.crafted import crafted_problem, min_jerk
from hybrid_planner.refinement.scp import MAX_OBSTACLE_SPHERES, Refiner
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.solvers.base import make_backend
from hybrid_planner.robot.spheres import load_sphere_model
from hybrid_planner.robot.sphere_kinematics import sphere_positions

ROBOT = load_panda()
SPHERES = load_sphere_model("panda")


@pytest.fixture(scope="module")
def prob():
    return crafted_problem(3)


def many_obstacles(prob, total=MAX_OBSTACLE_SPHERES):
    rng = np.random.default_rng(0)
    n = total - prob.obstacles.shape[1]
    cloud = rng.uniform([0.3, -0.6, 0.0, 0.005], [0.9, 0.6, 1.0, 0.04], (n, 4))
    return np.concatenate([prob.obstacles, np.broadcast_to(cloud, (34, n, 4))], axis=1)


class FakeClock:
    """``time`` stand-in whose ``perf_counter`` advances one second per read."""

    def __init__(self):
        self.t = 0.0

    def perf_counter(self):
        self.t += 1.0
        return self.t


def test_no_budget_never_reads_the_cost_estimates(prob):
    """Without a budget the estimates are never consulted: absurd ones change nothing."""
    fresh = Refiner(RefineConfig())
    ref = fresh.refine(prob.proposal, prob.obstacles, target_pose=prob.target_pose)
    fresh.costs.rate = {k: 1e6 for k in fresh.costs.PRIORS}  # every step would "take" for ever
    again = fresh.refine(prob.proposal, prob.obstacles, target_pose=prob.target_pose)
    np.testing.assert_array_equal(ref.q, again.q)
    assert again.iterations == ref.iterations and not again.out_of_time


def test_a_spent_budget_returns_the_proposal_unchecked(prob):
    obs = many_obstacles(prob)
    t0 = time.perf_counter()
    r = refine(prob.proposal, obs, target_pose=prob.target_pose, deadline=t0)
    assert time.perf_counter() - t0 < 0.5  # validation and the limit check only
    assert r.out_of_time and r.iterations == 0 and not r.certified and not r.collision_free
    assert r.status == "uncertified_collision" and "not checked" in r.message
    np.testing.assert_array_equal(r.q, prob.proposal)
    cert = certify(prob.proposal, obs, target_pose=prob.target_pose, deadline=t0)
    assert not cert.collision_free and not cert.certified and "not checked" in cert.reasons[0]
    with pytest.raises(OutOfRangeError, match="deadline"):
        certify(prob.proposal, obs, deadline=float("nan"))


def test_no_step_starts_that_the_estimates_say_cannot_finish(prob):
    """With every step estimated at an hour, a one-second budget starts nothing and returns at once."""
    r = Refiner(RefineConfig())
    r.costs.rate = {k: 3600.0 for k in r.costs.PRIORS}
    t0 = time.perf_counter()
    res = r.refine(prob.proposal, prob.obstacles, target_pose=prob.target_pose, deadline=t0 + 1.0)
    assert time.perf_counter() - t0 < 0.5
    assert res.out_of_time and res.iterations == 0 and not res.certified and "not checked" in res.message


def test_a_new_problem_shape_is_not_built_without_time_for_it(prob):
    """The QP structure of a new shape costs several ms: a budget that cannot pay for it skips the SCP
    (the proposal's own certificate stands) instead of overrunning."""
    r = Refiner(RefineConfig())
    r.costs.rate = {"structure": 3600.0}
    res = r.refine(prob.proposal, prob.obstacles, target_pose=prob.target_pose, deadline=time.perf_counter() + 1.0)
    assert res.out_of_time and res.iterations == 0 and not r._workspaces
    assert not res.certified and res.min_clearance_m < 0.01  # the proposal collides, and says so
    free = r.refine(prob.proposal, prob.obstacles, target_pose=prob.target_pose)
    assert free.iterations > 0 and r._workspaces


def test_evaluation_cut_by_its_deadline_never_proves_a_path_clear(monkeypatch):
    """A thin obstacle between two clear steps: an evaluation stopped after the first round of samples
    is unresolved and its bound is below the path margin; stopped before every step was measured it
    returns None. A fake clock makes the cut deterministic."""
    q = min_jerk(HOME_Q, HOME_Q + np.array([1.2, 0, 0, 0, 0, 0, 0]), 34)
    P = sphere_positions(ROBOT, SPHERES, q)
    hand = SPHERES.indices_of("panda_hand")[0]
    mid = 0.5 * (P[16, hand, :3] + P[17, hand, :3])
    obs = np.broadcast_to(np.r_[mid, 0.002], (34, 1, 4)).copy()
    geom = get_refiner().geometry
    kw = dict(threshold=0.08, resolve_lb=0.0, spacing=0.005, min_substeps=1, max_bisections=7)
    full = geom.evaluate(q, obs, 1, **kw)
    assert full.path_lb < 0.0 and not full.out_of_time
    clock = FakeClock()
    monkeypatch.setattr(geometry_module, "time", clock)
    # one chunk holds a whole round (1 obstacle sphere): the first round is measured (clock 1), the
    # bisection's first chunk sees the deadline passed (clock 2)
    cut = geom.evaluate(q, obs, 1, **kw, deadline=1.5)
    assert cut is not None and cut.out_of_time and not cut.resolved
    assert cut.n_samples < full.n_samples and cut.path_lb < 0.0  # not proven clear
    clock.t = 0.0
    assert geom.evaluate(q, obs, 1, **kw, deadline=0.5) is None  # no step measured: nothing
    monkeypatch.undo()
    # with time to spare, a deadline changes nothing
    same = geom.evaluate(q, obs, 1, **kw, deadline=time.perf_counter() + 100.0)
    np.testing.assert_array_equal(same.time, full.time)
    assert same.path_lb == full.path_lb and same.min_clearance == full.min_clearance


def test_osqp_reports_its_time_limit(prob):
    from hybrid_planner.refine import build_refinement_qp

    rq = build_refinement_qp(prob.proposal, prob.obstacles, target_pose=prob.target_pose)
    be = make_backend("osqp", tolerance=1e-6, max_iter=100000)
    be.setup(rq.qp)
    sol = be.solve(time_limit_s=1e-6)
    assert sol.time_limit_reached and not sol.ok
    sol = be.solve()
    assert sol.ok and not sol.time_limit_reached


@pytest.mark.parametrize("budget", [0.005, 0.03])
def test_wall_time_stays_near_the_budget_with_many_obstacles(prob, budget):
    """2,048 obstacle spheres per step: one path evaluation alone takes ~30 ms, and before this bound a
    5 ms budget took ~60-90 ms. The benchmark measures the p99 (benchmarks/bench_deadline.py); here a
    loose bound for a shared machine."""
    obs = many_obstacles(prob)
    refine(prob.proposal, obs, target_pose=prob.target_pose, deadline=time.perf_counter() + 0.3)  # kernels warm
    for mode in ("deadline", "max_time_s"):
        t0 = time.perf_counter()
        if mode == "deadline":
            r = refine(prob.proposal, obs, target_pose=prob.target_pose, deadline=t0 + budget)
        else:
            r = refine(prob.proposal, obs, target_pose=prob.target_pose, config=RefineConfig(max_time_s=budget))
        wall = time.perf_counter() - t0
        assert wall <= 1.1 * budget + 0.005 + 0.025, (mode, wall)
        assert r.out_of_time and not r.certified


def test_a_one_off_outlier_does_not_stop_a_step_for_good():
    # a first measurement inflated by a JIT compilation would make the step look too slow for any
    # budget; skipped steps are never measured again, so the estimate must fall back by itself
    from hybrid_planner.refinement.budget import StepCosts as _Costs

    c = _Costs()
    c.note("eval", 1.0, units=1e5)  # 1 s for 1e5 units: 25x the prior
    assert c("eval", 1e5) == pytest.approx(1.0)
    reads = [c("eval", 1e5) for _ in range(_Costs.STALE_READS + 1)]
    assert reads[-1] == pytest.approx(_Costs.PRIORS["eval"] * 1e5)
    c.note("eval", 0.02, units=1e5)  # measured again: the outlier no longer decides
    assert c("eval", 1e5) <= _Costs.PRIORS["eval"] * 1e5 + 1e-12

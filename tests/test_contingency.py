"""The stop planned one call ahead (hybrid_planner.contingency, Planner.prepare_next): its rows, its
braking, its reuse only where the arm followed the plan, and a next call that returns it as its
verified stop — re-certified against that call's own obstacles, checked here with independent
sphere distances and finite differences."""

import numpy as np
import pytest

from hybrid_planner import Observation, Planner
from hybrid_planner.contingency import FOLLOW_TOL_RAD, Contingency, contingency_rows, plan_contingency
from hybrid_planner.errors import InputError, OutOfRangeError
from hybrid_planner.evaluation.planners import PlannerAdapter
from hybrid_planner.refine import RefineConfig, get_refiner
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.robot.collision import signed_distances
from hybrid_planner.robot.limits import DT, PLANNING_LIMITS
from hybrid_planner.robot.sphere_kinematics import sphere_positions
from hybrid_planner.robot.spheres import load_sphere_model
from hybrid_planner.smoothness import check_limits

ROBOT = load_panda()
SPHERES = load_sphere_model("panda")


class FixedPolicy:
    """Proposes the same (34, 7) trajectory every call."""

    def __init__(self, q):
        self.q = np.asarray(q, dtype=float)

    def sample(self, history, n=1, generator=None):
        return np.repeat(self.q[None], n, axis=0)


def turning(v=0.6):
    """(34, 7) rad: joint 1 turning at ``v`` rad/s from -0.8 rad; the rest at home."""
    q = np.repeat(HOME_Q[None], 34, axis=0)
    q[:, 0] = -0.8 + v * DT * np.arange(34)
    return q


def obstacle_on_the_way(q, step):
    """(1, 4) a 4 cm sphere where the hand of ``q`` is at ``step``."""
    s = sphere_positions(ROBOT, SPHERES, q[step])
    hand = s[np.array([i for i, ln in enumerate(SPHERES.links) if ln == "panda_hand"])]
    return np.array([[*hand[:, :3].mean(axis=0), 0.04]])


def obs_at(executed, t, obstacle, target=None):
    """The observation at step ``t``: ``executed[:t+1]`` rad, the target (default the pose of
    :func:`turning`'s end), the obstacle standing still."""
    ghost = np.repeat(np.repeat(obstacle, 61, axis=0)[None], t + 1, axis=0)  # a 61-sphere "arm" standing still
    target = ROBOT.ee_pose(turning()[-1]) if target is None else target
    return Observation.from_parts(joints=executed[: t + 1], target=target, ghost_spheres=ghost)


# ---------------------------------------------------------------------------- the contingency itself
def test_contingency_rows_follow_the_plan_then_brake_within_the_limits_and_hold():
    q = turning()
    rows = contingency_rows(np.zeros((0, 7)), q, 8, PLANNING_LIMITS, DT)
    assert rows.shape == (34, 7)
    np.testing.assert_array_equal(rows[:9], q[:9])
    assert np.all(np.diff(rows[8:, 0]) >= -1e-12)  # brakes along the motion, never back
    assert np.allclose(rows[-5:], rows[-1])  # and holds
    rep = check_limits(rows[5:], PLANNING_LIMITS, DT, rest_end=True)  # the differences that reach the stop
    assert rep.within, rep


def test_plan_contingency_is_certified_against_the_obstacles_it_was_planned_for():
    q = turning()
    refiner = get_refiner(RefineConfig())
    far = np.repeat(np.array([[3.0, 3.0, 3.0, 0.1]])[None], 34, axis=0)
    c = plan_contingency(refiner, np.zeros((0, 7)), q, 0, 8, ROBOT.ee_pose(q[-1]), far, None)
    assert isinstance(c, Contingency) and (c.t_made, c.t_from) == (0, 8) and not c.refined
    assert c.certificate.safe and c.certificate.target_reached is None  # clear, within limits; no target checked
    np.testing.assert_array_equal(c.q[:9], q[:9])
    # none where the phase ends before the next replan
    assert plan_contingency(refiner, np.zeros((0, 7)), q, 26, 8, ROBOT.ee_pose(q[-1]), far, None) is None


def test_a_stop_that_would_brake_into_an_obstacle_is_refined_and_the_better_one_kept():
    q = np.repeat(HOME_Q[None], 34, axis=0)
    q[:, 0] = np.minimum(-2.7 + 1.4 * DT * np.arange(34), 2.8)  # fast: braking takes 0.2 rad
    refiner = get_refiner(RefineConfig())
    straight = contingency_rows(np.zeros((0, 7)), q, 8, PLANNING_LIMITS, DT)
    obstacle = obstacle_on_the_way(straight, 33)  # where braking straight comes to rest
    obstacle[0, 3] = 0.02
    obst = np.repeat(obstacle[None], 34, axis=0)
    straight_cert = refiner.certify(straight, obst, n_fixed=9, collision_horizon=16)
    assert not straight_cert.safe
    c = plan_contingency(refiner, np.zeros((0, 7)), q, 0, 8, ROBOT.ee_pose(q[-1]), obst, None)
    assert c.refined and c.certificate.rank() < straight_cert.rank()
    np.testing.assert_allclose(c.q[:9], q[:9], atol=1e-9)  # the plan's rows up to the replan are kept


def test_applies_only_to_the_next_call_of_the_same_phase_that_followed_the_plan():
    q = turning()
    target = ROBOT.ee_pose(q[-1])
    c = Contingency(target, 0, 8, q.copy(), None, False)
    assert c.applies(8, target, q[:9])
    assert not c.applies(16, target, q[:17])  # another step
    other = target.copy()
    other[0] += 0.01
    assert not c.applies(8, other, q[:9])  # another phase
    off = q[:9].copy()
    off[4, 2] += 2 * FOLLOW_TOL_RAD
    assert not c.applies(8, target, off)  # the arm did not follow the plan
    near = q[:9].copy()
    near[4, 2] += 0.5 * FOLLOW_TOL_RAD
    assert c.applies(8, target, near)


# ---------------------------------------------------------------------------- in the planner
def planner_with_no_refinement_time(**kw):
    # a refinement budget too short for any QP solve: the call at t = 8 finds no safe plan
    planner = Planner(policy=FixedPolicy(turning()), forecast="static", refine=RefineConfig(max_time_s=1e-9),
                      deadline_s=1.0, reachable_steps=0, **kw)
    planner.warmup()  # numba's first compilation (a fresh clone has no cache) must not eat the 1 s deadline
    return planner


def test_the_next_call_returns_the_planned_stop_recertified_against_its_own_obstacles():
    q = turning()
    obstacle = obstacle_on_the_way(q, 22)
    planner = planner_with_no_refinement_time()
    first = planner.plan(obs_at(q, 0, obstacle))
    assert first.safe
    assert planner.prepare_next(None) > 0 and planner.next_stop is not None
    planned = planner.next_stop
    res = planner.plan(obs_at(first.q, 8, obstacle))  # the arm ran the first plan
    assert res.status == "fallback_stop" and res.safe and not res.certified
    assert "as planned at step 0" in res.message
    np.testing.assert_array_equal(res.q[:9], first.q[:9])
    np.testing.assert_array_equal(res.q, planned.q)
    # independent checks: clear of the obstacle and within the limits over the steps it covers
    d = signed_distances(sphere_positions(ROBOT, SPHERES, res.q[9:17]), obstacle)
    assert d.min() >= RefineConfig().margin_m - 1e-6
    assert check_limits(res.q[6:], PLANNING_LIMITS, DT, rest_end=True).within
    assert planner.next_stop is None  # used up; the next one is planned by prepare_next


def test_without_the_planned_stop_the_call_searches_for_its_own():
    q = turning()
    obstacle = obstacle_on_the_way(q, 22)
    for kw, follow in (({"contingency": False}, True), ({}, False)):
        planner = planner_with_no_refinement_time(**kw)
        first = planner.plan(obs_at(q, 0, obstacle))
        planner.prepare_next(None)
        q8 = first.q.copy()
        if not follow:
            q8[3:9, 1] += 0.05  # the arm was pushed off the plan: the planned stop does not apply
        res = planner.plan(obs_at(q8, 8, obstacle))
        assert res.status == "fallback_stop" and "as planned" not in res.message


def test_reset_forgets_the_planned_stop_and_warmup_leaves_it_alone():
    q = turning()
    obstacle = obstacle_on_the_way(q, 22)
    planner = planner_with_no_refinement_time()
    planner.plan(obs_at(q, 0, obstacle))
    planner.prepare_next(None)
    kept = planner.next_stop
    planner.warmup()
    assert planner.next_stop is kept
    planner.reset()
    assert planner.next_stop is None and planner.prepare_next() == 0.0


def test_prepare_next_and_the_option_are_checked():
    planner = Planner(forecast="static", deadline_s=None)
    with pytest.raises(OutOfRangeError, match="budget_s"):
        planner.prepare_next(0.0)
    with pytest.raises(InputError, match="contingency"):
        Planner(forecast="static", contingency="yes")
    assert planner.prepare_next() == 0.0  # nothing planned yet


def test_the_evaluation_adapter_passes_prepare_next_on():
    q = turning()
    planner = planner_with_no_refinement_time()
    adapter = PlannerAdapter(planner, "test", True, "static")
    adapter.plan(obs_at(q, 0, obstacle_on_the_way(q, 22)))
    assert adapter.prepare_next() > 0 and planner.next_stop is not None


def test_a_planned_stop_the_new_forecast_moved_into_is_mended_from_it_first():
    q = turning()
    planner = planner_with_no_refinement_time()
    first = planner.plan(obs_at(q, 0, obstacle_on_the_way(q, 22)))
    planner.prepare_next(None)
    planned = planner.next_stop.q
    starts = []
    inner = planner._stop

    def spy(call, deadline, start=None):
        starts.append(None if start is None else start.copy())
        return inner(call, deadline, start)

    planner._stop = spy
    moved = obstacle_on_the_way(planned, 20)  # the other arm now stands where the planned stop rests
    res = planner.plan(obs_at(first.q, 8, moved))
    assert starts and starts[0] is not None  # the mend starts from the planned stop, executed rows measured
    np.testing.assert_array_equal(starts[0], planned)
    # whatever was found is labelled honestly: a fallback stop only when it is clear of the moved obstacle
    if res.status == "fallback_stop":
        d = signed_distances(sphere_positions(ROBOT, SPHERES, res.q[9:17]), moved)
        assert d.min() >= RefineConfig().margin_m - 1e-6
    else:
        assert not res.safe


def test_the_stop_reserve_is_checked_and_a_stop_from_rows_a_hair_past_a_limit_is_refined():
    with pytest.raises(OutOfRangeError, match="stop_reserve_s"):
        Planner(forecast="static", stop_reserve_s=-0.01)
    with pytest.raises(OutOfRangeError, match="mend_extension_s"):
        Planner(forecast="static", mend_extension_s=2.0)
    planner = Planner(policy=FixedPolicy(turning()), forecast="static", deadline_s=None, reachable_steps=0)
    q = turning()
    obs = obs_at(q, 5, obstacle_on_the_way(q, 30))
    import time

    call = planner._prepare(obs, time.perf_counter())
    start = np.vstack([call.hist, np.repeat(q[5:6], 34, axis=0)])
    start[:, 3] = PLANNING_LIMITS.q_min[3] - 1e-6  # a measured row just past the joint stop, as the simulator gives
    rr, cert = planner._stop(call, None, start=start)  # no OutOfRangeError: clipped like the search's proposals
    assert np.all(rr.q[call.h + call.n_fixed:] >= PLANNING_LIMITS.q_min - 1e-12)

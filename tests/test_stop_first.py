"""``Planner(stop_first_s=...)``: on a call with no stop planned for it (a phase start), the stop is
verified before the search and returned when the search finds nothing safe — checked here with
independent sphere distances and finite differences, and the option's bad input."""

import time

import numpy as np
import pytest
from test_contingency import ROBOT, SPHERES, FixedPolicy, obs_at, obstacle_on_the_way, turning

from hybrid_planner import Planner
from hybrid_planner.errors import InputError, OutOfRangeError
from hybrid_planner.planner import STOP_FIRST_S
from hybrid_planner.refine import RefineConfig
from hybrid_planner.robot.collision import signed_distances
from hybrid_planner.robot.limits import DT, PLANNING_LIMITS
from hybrid_planner.robot.sphere_kinematics import sphere_positions
from hybrid_planner.smoothness import check_limits


def fast_turn():
    """(34, 7) rad: joint 1 turning at 1.2 rad/s from -1.8 rad (the obstacle it meets at step 6 is 7 cm from
    the start); the rest at home."""
    q = turning()
    q[:, 0] = -1.8 + 1.2 * DT * np.arange(34)
    return q


def planner_that_cannot_refine(**kw):
    """The search's refinement gets no time for a QP solve: a proposal that collides stays unsafe."""
    planner = Planner(policy=FixedPolicy(fast_turn()), forecast="static", refine=RefineConfig(max_time_s=1e-9),
                      deadline_s=1.0, reachable_steps=0, **kw)
    planner.warmup()  # numba's first compilation must not eat the deadline
    return planner


def spy_order(planner):
    """Record, in order, the planner's stop refinements (with their deadlines) and searches."""
    calls = []
    stop, search = planner._stop, planner._search

    def spy_stop(call, deadline, start=None):
        calls.append(("stop", deadline, time.perf_counter()))
        return stop(call, deadline, start)

    def spy_search(call):
        calls.append(("search", (call.t_start, call.hard), time.perf_counter()))
        return search(call)

    planner._stop, planner._search = spy_stop, spy_search
    return calls


def test_at_a_phase_start_the_stop_is_verified_before_the_search_and_returned_when_it_finds_nothing():
    q = fast_turn()
    obstacle = obstacle_on_the_way(q, 6)  # the proposal runs into it inside the horizon
    planner = planner_that_cannot_refine()
    calls = spy_order(planner)
    res = planner.plan(obs_at(q, 0, obstacle, ROBOT.ee_pose(q[-1])))
    assert [c[0] for c in calls] == ["stop", "search"]  # the stop first; no second stop after the search
    assert calls[0][1] <= calls[0][2] + STOP_FIRST_S  # within stop_first_s of the budget
    t_start, hard = calls[1][1]  # ... which the call's deadline gained: the search keeps its whole budget
    assert hard - t_start == pytest.approx(planner.deadline_s + res.timings["stop_s"], abs=1e-9)
    assert res.status == "fallback_stop" and res.safe and not res.certified
    assert "verified before the search" in res.message
    # independent checks: at rest, the arm holds where it is, clear of the obstacle, within the limits
    np.testing.assert_allclose(res.q, np.repeat(q[:1], 34, axis=0), atol=1e-9)
    d = signed_distances(sphere_positions(ROBOT, SPHERES, res.q[0]), obstacle)
    assert d.min() >= RefineConfig().margin_m
    assert check_limits(np.vstack([q[:1], q[:1], res.q]), PLANNING_LIMITS, DT, rest_end=True).within


def test_the_stop_verified_first_may_come_out_of_the_search_budget_instead():
    q = fast_turn()
    planner = planner_that_cannot_refine(stop_first_extends=False)
    calls = spy_order(planner)
    res = planner.plan(obs_at(q, 0, obstacle_on_the_way(q, 6), ROBOT.ee_pose(q[-1])))
    t_start, hard = calls[1][1]
    assert [c[0] for c in calls] == ["stop", "search"] and hard - t_start == planner.deadline_s
    assert res.status == "fallback_stop" and res.safe
    with pytest.raises(InputError, match="stop_first_extends"):
        Planner(forecast="static", stop_first_extends=1)


def test_switched_off_the_stop_is_searched_for_after_the_search():
    q = fast_turn()
    obstacle = obstacle_on_the_way(q, 6)
    planner = planner_that_cannot_refine(stop_first_s=None)
    calls = spy_order(planner)
    res = planner.plan(obs_at(q, 0, obstacle, ROBOT.ee_pose(q[-1])))
    assert [c[0] for c in calls] == ["search", "stop"]
    assert res.status == "fallback_stop" and res.safe and "after the search" in res.message


def test_a_call_with_a_stop_planned_for_it_does_not_verify_one_first():
    q = fast_turn()
    obstacle = obstacle_on_the_way(q, 22)
    planner = planner_that_cannot_refine()
    first = planner.plan(obs_at(q, 0, obstacle, ROBOT.ee_pose(q[-1])))
    planner.prepare_next(None)
    assert planner.next_stop is not None
    calls = spy_order(planner)
    res = planner.plan(obs_at(first.q, 8, obstacle, ROBOT.ee_pose(q[-1])))
    assert calls[0][0] == "search" and res.status == "fallback_stop" and "as planned" in res.message


def test_without_a_deadline_nothing_is_verified_first():
    q = turning()
    planner = Planner(policy=FixedPolicy(turning()), forecast="static", deadline_s=None, reachable_steps=0)
    calls = spy_order(planner)
    planner.plan(obs_at(q, 0, obstacle_on_the_way(q, 6)))
    assert calls[0][0] == "search"


@pytest.mark.parametrize("bad, error", [(-0.01, OutOfRangeError), (1.5, OutOfRangeError), ("40 ms", InputError),
                                        (float("nan"), InputError)])
def test_stop_first_s_is_checked(bad, error):
    with pytest.raises(error, match="stop_first_s"):
        Planner(forecast="static", stop_first_s=bad)


def test_a_planned_stop_is_rechecked_before_the_search_and_returned_as_planned():
    q = fast_turn()
    obstacle = obstacle_on_the_way(q, 22)
    target = ROBOT.ee_pose(q[-1])
    for first in (True, False):
        planner = planner_that_cannot_refine(planned_stop_first=first)
        res0 = planner.plan(obs_at(q, 0, obstacle, target))
        planner.prepare_next(None)
        planned = planner.next_stop
        order = []
        verify, search = planner._verify_planned, planner._search
        planner._verify_planned = lambda call, p, end: (order.append("verify"), verify(call, p, end))[1]
        planner._search = lambda call: (order.append(("search", call.hard - call.t_start)), search(call))[1]
        res = planner.plan(obs_at(res0.q, 8, obstacle, target))
        assert res.status == "fallback_stop" and "as planned at step 0" in res.message
        np.testing.assert_array_equal(res.q, planned.q)
        d = signed_distances(sphere_positions(ROBOT, SPHERES, res.q[9:17]), obstacle)  # independent: clear
        assert d.min() >= RefineConfig().margin_m - 1e-6
        if first:  # verified first, its time added to the deadline
            assert order[0] == "verify" and order[1][0] == "search" and order[1][1] > planner.deadline_s
        else:  # verified after the search, which kept planned_stop_reserve_s back for it
            assert order[0][0] == "search" and order[1] == "verify" and order[0][1] == planner.deadline_s
    with pytest.raises(InputError, match="planned_stop_first"):
        Planner(forecast="static", planned_stop_first="yes")

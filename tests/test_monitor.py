"""``Planner.monitor`` (is the running plan still clear under a forecast made now?) and the executor's
early replan (``EvalConfig(monitor=True)``), checked with independent sphere distances and hand-built
cases where the answer is known."""

import dataclasses

import numpy as np
import pytest
from test_contingency import ROBOT, SPHERES, FixedPolicy, obs_at, obstacle_on_the_way, turning

from hybrid_planner import MonitorResult, Planner
from hybrid_planner.errors import InputError, OutOfRangeError
from hybrid_planner.evaluation import EvalConfig, Executor, SimplePlan, synthetic_episodes
from hybrid_planner.evaluation.planners import PlannerAdapter
from hybrid_planner.evaluation.run import run_arrays
from hybrid_planner.refine import RefineConfig
from hybrid_planner.robot.collision import signed_distances
from hybrid_planner.robot.sphere_kinematics import sphere_positions

FAR = np.array([[3.0, 3.0, 3.0, 0.1]])
MARGIN = RefineConfig().margin_m


def planner(**kw):
    kw = {"forecast": "static", "deadline_s": None, "reachable_steps": 0, **kw}
    return Planner(policy=FixedPolicy(turning()), **kw)


def least_distance(q_rows, obstacle):
    """Independent: the least signed distance between the arm's spheres at ``q_rows`` and ``obstacle``."""
    return min(float(signed_distances(sphere_positions(ROBOT, SPHERES, q), obstacle).min()) for q in q_rows)


# ---------------------------------------------------------------------------- Planner.monitor
def test_a_plan_stays_clear_while_the_other_arm_keeps_away():
    p = planner()
    res = p.plan(obs_at(turning(), 0, FAR))
    assert res.certified and res.certificate.assumption.last_step == 8  # the default 8-step horizon
    mon = p.monitor(obs_at(res.q, 3, FAR), res)
    assert isinstance(mon, MonitorResult) and mon.clear
    assert (mon.step, mon.last_step, mon.forecast) == (3, 8, "static")
    # the least clearance it reports is a sample of what an independent check finds over those steps
    assert MARGIN <= mon.min_clearance_m <= least_distance(res.q[3:9], FAR) + 1e-9
    assert mon.timings["total_s"] >= mon.timings["check_s"] >= 0 and "still clear" in str(mon)


def test_an_obstacle_that_moved_onto_the_plan_makes_it_no_longer_clear():
    p = planner()
    res = p.plan(obs_at(turning(), 0, FAR))
    onto = obstacle_on_the_way(res.q, 6)  # seen at step 3 where the plan's hand will be at step 6
    assert least_distance(res.q[6:7], onto) < 0  # independent: the plan runs into it
    mon = p.monitor(obs_at(res.q, 3, onto), res)
    assert not mon.clear and mon.min_clearance_m < MARGIN and "replan" in str(mon)


def test_only_the_steps_the_certificate_covered_are_checked():
    p = planner()
    res = p.plan(obs_at(turning(), 0, FAR))
    later = obstacle_on_the_way(res.q, 20)  # on the plan, but after the certificate's last step (8)
    assert least_distance(res.q[20:21], later) < 0 and least_distance(res.q[3:9], later) > MARGIN
    assert p.monitor(obs_at(res.q, 3, later), res).clear


def test_with_nothing_left_to_check_the_plan_is_clear():
    p = planner(horizon_steps=2)
    res = p.plan(obs_at(turning(), 0, FAR))
    mon = p.monitor(obs_at(res.q, 5, obstacle_on_the_way(res.q, 6)), res)
    assert mon.clear and mon.last_step == 2 and mon.min_clearance_m == np.inf and "nothing left" in str(mon)


def test_bad_input_to_monitor_names_the_field():
    p = planner()
    res = p.plan(obs_at(turning(), 0, FAR))
    with pytest.raises(InputError, match="plan"):
        p.monitor(obs_at(res.q, 3, FAR), res.q)
    with pytest.raises(InputError, match="obs"):
        p.monitor(res, res)
    later = p.plan(obs_at(res.q, 5, FAR))  # a plan made at step 5 cannot be checked at step 3
    with pytest.raises(OutOfRangeError, match=r"obs\.t.*step 5.*step 3"):
        p.monitor(obs_at(res.q, 3, FAR), later)
    with pytest.raises(InputError, match="certificate"):  # nothing claimed, nothing to keep watching
        p.monitor(obs_at(res.q, 3, FAR), dataclasses.replace(res, certificate=None))


def test_the_evaluation_adapter_passes_monitor_on_only_where_the_planner_has_one():
    p = planner()
    assert PlannerAdapter(p, "x", True, "static").monitor == p.monitor
    assert not hasattr(PlannerAdapter(p, "raw", False, None), "monitor")  # a raw proposal claims nothing

    class NoMonitor:
        def plan(self, obs):
            raise AssertionError

        def reset(self):
            pass

    assert not hasattr(PlannerAdapter(NoMonitor(), "y", False, None), "monitor")


# ---------------------------------------------------------------------------- the executor's early replan
@pytest.fixture(scope="module")
def episode():
    return synthetic_episodes(1, seed=0)[0]


class ScriptedPlanner:
    """Plans the reference; its monitor reports "not clear" at the steps in ``unclear`` (once each per
    phase) and records every step it was asked at."""

    def __init__(self, unclear=(3,), fail=()):
        self.unclear, self.fail = set(unclear), set(fail)
        self.asked, self.planned = [], []

    def begin_phase(self, episode, phase):
        self.ref, self.phase, self.done = episode.reference_q[phase], phase, set()

    def plan(self, obs):
        self.planned.append((obs.phase, obs.t))
        q = self.ref.copy()
        q[: obs.t + 1] = obs.joints
        return _Result(q)

    def monitor(self, obs, result):
        assert isinstance(result, _Result)  # the executor passes the result it got, as it is
        self.asked.append((obs.phase, obs.t))
        if obs.t in self.fail:
            raise InputError("obs", "scripted failure")
        clear = obs.t not in self.unclear or obs.t in self.done
        self.done.add(obs.t)
        return MonitorResult(clear, obs.t, 8, 0.05, "scripted", MARGIN, MARGIN, {"total_s": 0.0})


class _Result(SimplePlan):
    def __init__(self, q):
        super().__init__(q=q, timings={"total_s": 0.001})
        self.certificate = object()  # the executor monitors plans that carry a certificate


def test_a_plan_no_longer_clear_is_replanned_at_once_and_the_grid_kept(episode):
    pl = ScriptedPlanner(unclear=(3,))
    with Executor(EvalConfig(mesh_check=False, monitor=True)) as ex:
        rec = ex.run_episode(pl, episode)
    assert pl.planned == [(p, t) for p in range(3) for t in (0, 3, 8, 16, 24, 32)]
    ph = rec.phases[0]
    assert [(c.step, c.early) for c in ph.plans] == [(0, False), (3, True), (8, False), (16, False), (24, False),
                                                    (32, False)]
    # asked at every step between two replans (none at a replan step, none after the last row)
    assert [t for p, t in pl.asked if p == 0] == [1, 2, 3, 4, 5, 6, 7] + [t for t in range(9, 33) if t % 8]
    assert [m.step for m in ph.monitors if not m.clear] == [3]
    assert all(c.result is None for c in ph.plans)  # the results are dropped once the phase is done
    # the command at step 4 follows the early plan (blended with the old one, as after any replan)
    assert ph.q.shape == (34, 7)
    # run files keep the early replans apart from the grid's slots
    from hybrid_planner.evaluation.metrics import episode_metrics

    cfg = EvalConfig(mesh_check=False, monitor=True)
    A = run_arrays([rec], [episode_metrics(rec, config=cfg)], cfg)
    assert A["early_index"].tolist() == [[0, p, 3] for p in range(3)]
    assert A["plans"].shape[2] == 5 and np.isfinite(A["plan_ms"]).all()  # the grid's five, untouched
    np.testing.assert_array_equal(A["early_plans"][0], ph.plans[1].q.astype(np.float32))
    assert A["monitor_ms"].size == len(pl.asked) and int((~A["monitor_clear"]).sum()) == 3


def test_without_monitor_the_executor_never_asks(episode):
    assert EvalConfig().monitor  # the default loop monitors; False is the thesis's protocol
    pl = ScriptedPlanner(unclear=range(34))
    with Executor(EvalConfig(mesh_check=False, monitor=False)) as ex:
        rec = ex.run_episode(pl, episode)
    assert pl.asked == [] and all(not c.early for ph in rec.phases for c in ph.plans)


def test_a_monitor_error_counts_as_not_clear(episode):
    pl = ScriptedPlanner(unclear=(), fail=(5,))
    with Executor(EvalConfig(mesh_check=False, monitor=True)) as ex:
        rec = ex.run_episode(pl, episode)
    bad = [m for m in rec.phases[0].monitors if m.error]
    assert [m.step for m in bad] == [5] and not bad[0].clear and "scripted failure" in bad[0].error
    assert (0, 5) in pl.planned


def test_monitor_option_is_checked():
    with pytest.raises(OutOfRangeError, match="monitor"):
        EvalConfig(monitor="yes")

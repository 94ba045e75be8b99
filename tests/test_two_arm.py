"""Two real Pandas, both planned (issue 18): the priority rule, a constructed deadlock, frames, typed errors."""

from __future__ import annotations

import numpy as np
import pytest

from hybrid_planner.errors import InputError, ShapeError, UnknownNameError
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.robot.pose import yaw_down_quat
from hybrid_planner.two_arm.coordinator import ArmTimeline, TwoArmConfig, TwoArmPlanner, plan_pair, priority_order
from hybrid_planner.two_arm.tasks import (ArmTask, BasesTooCloseError, TargetOutOfReachError, TaskOrderError,
                                          TwoArmTasks, sample_two_arm_tasks, task_order, to_world, validate_tasks)

DOWN = yaw_down_quat(np.array([0.0]))[0]


def pose(x, y, z):
    return np.r_[x, y, z, DOWN]


def home_tasks(**kw):
    r = load_panda()
    home = r.ee_pose(HOME_Q)
    return [ArmTask("retract", home, **kw)]


# ---------------------------------------------------------------------------- the priority rule
def test_priority_order_fewer_completed_first_ties_to_arm_0():
    assert priority_order((0, 0)) == (0, 1)
    assert priority_order((1, 0)) == (1, 0)
    assert priority_order((2, 3)) == (0, 1)
    assert priority_order((3, 3)) == (0, 1)
    with pytest.raises(InputError):
        priority_order((1,))


@pytest.fixture(scope="module")
def exact_planner():
    """Planners without a deadline (results independent of the machine), certified over the whole phase."""
    tp = TwoArmPlanner(TwoArmConfig(deadline_s=None, round_budget_s=None))
    return tp


def test_plan_pair_higher_priority_arm_reaches_and_the_other_yields(exact_planner):
    # both targets in the middle of the table, 4 cm apart in the world: only one arm can get there
    targets = np.array([pose(0.48, 0.0, 0.25), pose(0.48, 0.0, 0.25)])  # each in its own base frame
    assert np.allclose(to_world(1, targets[1, :3]), [0.52, 0.0, 0.25])
    for completed, high in (((0, 0), 0), ((1, 0), 1)):
        tp = TwoArmPlanner(exact_planner.config, planners=exact_planner.planners)
        pr = plan_pair(targets, completed=completed, planner=tp)
        assert pr.priority[0] == high and not pr.conflict
        first, second = pr.plans
        assert (first.arm, second.arm) == (high, 1 - high)
        # the higher-priority arm reaches its target, certified against the other's commitment when it planned
        assert first.result.certified and first.result.certificate.target_pos_err_m < 0.005
        # the lower-priority arm yields: it stops short, collision-free against the other's actual plan
        assert not second.certified and second.safe
        assert second.result.certificate.target_pos_err_m > 0.03
        assert second.certificate.assumption.forecast == "committed"
        # the earlier plan, re-certified against the yielding arm's actual plan, does not touch it
        assert first.certificate.min_clearance_m > 0.0


def test_timeline_is_measured_then_committed_then_held():
    tl = ArmTimeline(HOME_Q)
    q1 = np.asarray(HOME_Q) + 0.01
    tl.record(q1, np.zeros(7))
    tl.commit(2, np.array([q1 + 0.01, q1 + 0.02]))
    rows = tl.rows(0, 5)
    assert np.allclose(rows[0], HOME_Q) and np.allclose(rows[1], q1)
    assert np.allclose(rows[2], q1 + 0.01) and np.allclose(rows[3], q1 + 0.02) and np.allclose(rows[4], q1 + 0.02)
    tl.hold()
    assert np.allclose(tl.rows(2, 3), np.repeat((q1 + 0.01)[None], 3, axis=0))


# ---------------------------------------------------------------------------- a constructed deadlock
def deadlock_tasks() -> TwoArmTasks:
    """Arm 1 goes to the middle of the table and waits there for arm 0's first task (a handover); arm 0's
    first task waits for arm 1's and its target is 3 cm from arm 1's gripper: arm 0 cannot reach it while
    arm 1 stands there, and arm 1 will not leave before arm 0 has reached it. Orderable (1.0, 0.0, 1.1, 0.1),
    geometrically deadlocked."""
    r = load_panda()
    home = r.ee_pose(HOME_Q)
    a = (ArmTask("meet", pose(0.47, 0.0, 0.25), after=((1, 0),)), ArmTask("retract", home))
    b = (ArmTask("meet", pose(0.50, 0.0, 0.25)), ArmTask("retract", home, after=((0, 0),)))
    return TwoArmTasks((a, b), episode_id=7)


def test_constructed_deadlock_is_broken_by_the_lower_priority_arm_retreating(exact_planner):
    from hybrid_planner.two_arm.runner import run_episode

    tasks = deadlock_tasks()
    assert task_order(tasks) == [(1, 0), (0, 0), (0, 1), (1, 1)]
    rec = run_episode(tasks, planner=TwoArmPlanner(exact_planner.config, planners=exact_planner.planners))
    assert rec.finished and not rec.capped
    assert rec.retreats == [0, 1]  # arm 1 (more tasks done: lower priority) yields by detour, once
    kinds = [(p.arm, p.kind, p.outcome) for p in rec.phases]
    assert (1, "task", "completed") == kinds[0]
    assert (1, "retreat", "reached") in kinds
    i_retreat = kinds.index((1, "retreat", "reached"))
    i_a = max(i for i, k in enumerate(kinds) if k[0] == 0 and k[1] == "task" and rec.phases[i].task == 0)
    assert kinds[i_a][2] == "completed" and rec.phases[i_a].end >= rec.phases[i_retreat].start
    m = rec.metrics(mesh=False)
    assert not m.sphere_collides and not m.sphere_sub_collides and not m.scene_collides
    assert m.arms[0]["waiting_s"] > 0 and m.completed == 4


def test_constructed_deadlock_without_the_rule_does_not_finish(exact_planner):
    from hybrid_planner.two_arm.runner import run_episode

    cfg = TwoArmConfig(deadline_s=None, round_budget_s=None, deadlock_rule=False, max_attempts=1)
    rec = run_episode(deadlock_tasks(), planner=TwoArmPlanner(cfg, planners=exact_planner.planners))
    assert not rec.finished
    # arm 0 cannot reach its target beside arm 1; the task that waits for it fails with it
    assert rec.task_status == [["failed", "done"], ["done", "failed"]]
    assert rec.retreats == [0, 0]


# ---------------------------------------------------------------------------- frames
def test_second_arm_stands_rotated_180_degrees_in_pybullet_as_in_the_library():
    from hybrid_planner.two_arm.sim import TwoPandaSim

    q = np.array([HOME_Q, np.asarray(HOME_Q) + np.array([0.3, 0.2, 0.0, -0.2, 0.0, 0.1, 0.0])])
    r = load_panda()
    with TwoPandaSim(base_distance_m=1.2) as sim:
        sim.reset(q)
        for arm in range(2):
            expect = to_world(arm, r.ee_pose(q[arm])[:3], 1.2)
            assert np.allclose(sim.link_position(arm), expect, atol=1e-6)


# ---------------------------------------------------------------------------- bad input
def test_sampled_tasks_are_seeded_and_valid():
    a, b = sample_two_arm_tasks(3), sample_two_arm_tasks(np.random.default_rng(3))
    assert a.seed == 3 and [t.name for t in a.tasks[0]] == ["pick", "place", "retract"]
    for la, lb in zip(a.tasks, b.tasks):
        for ta, tb in zip(la, lb):
            assert np.array_equal(ta.target, tb.target)
    assert not np.allclose(a.tasks[0][0].target, a.tasks[1][0].target)
    assert len(validate_tasks(a)) == 6


def test_bases_too_close_is_a_typed_error_naming_the_field():
    lists = (tuple(home_tasks()), tuple(home_tasks()))
    with pytest.raises(BasesTooCloseError, match="base_distance_m.*overlap"):
        validate_tasks(TwoArmTasks(lists, base_distance_m=0.2), check_ik=False)
    with pytest.raises(BasesTooCloseError, match="base_distance_m.*apart"):
        validate_tasks(TwoArmTasks(lists, base_distance_m=0.55), check_ik=False)
    validate_tasks(TwoArmTasks(lists, base_distance_m=1.0), check_ik=False)


def test_target_out_of_reach_is_a_typed_error_naming_the_task():
    far = (ArmTask("pick", pose(1.1, 0.0, 0.3)),)
    with pytest.raises(TargetOutOfReachError, match=r"tasks\[1\]\[0\]\.target.*0\.855"):
        validate_tasks(TwoArmTasks((tuple(home_tasks()), far)), check_ik=False)
    low = (ArmTask("pick", pose(0.4, 0.0, -0.05)),)
    with pytest.raises(TargetOutOfReachError, match="below the table"):
        validate_tasks(TwoArmTasks((low, tuple(home_tasks()))), check_ik=False)


def test_unorderable_task_list_is_a_typed_error():
    home = load_panda().ee_pose(HOME_Q)
    cyc = TwoArmTasks(((ArmTask("a", home, after=((1, 0),)),), (ArmTask("b", home, after=((0, 0),)),)))
    with pytest.raises(TaskOrderError, match="cycle"):
        task_order(cyc)
    missing = TwoArmTasks(((ArmTask("a", home, after=((1, 5),)),), (ArmTask("b", home),)))
    with pytest.raises(TaskOrderError, match=r"tasks\[0\]\[0\]\.after\[0\].*does not exist"):
        validate_tasks(missing, check_ik=False)
    with pytest.raises(TaskOrderError, match="after"):
        ArmTask("a", home, after=(("x", 1),))


def test_bad_config_and_shapes_are_typed_errors():
    with pytest.raises(UnknownNameError, match="mode"):
        TwoArmConfig(mode="parallel")
    with pytest.raises(InputError, match="deadline_s"):
        TwoArmConfig(deadline_s=-1.0)
    with pytest.raises(ShapeError, match="tasks"):
        TwoArmTasks((tuple(home_tasks()),))
    with pytest.raises(ShapeError, match="targets"):
        plan_pair(np.zeros((3, 7)))

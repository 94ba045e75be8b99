"""The expert optimiser: optimality against a closed-form reference, limits, goal, clearance, modes."""

import numpy as np
import pytest

from hybrid_planner.robot.collision import min_clearance
from hybrid_planner.errors import InputError, OutOfRangeError, UnknownNameError
from hybrid_planner.expert import ExpertConfig, obstacle_schedule, plan_joint_goal, plan_phase
from hybrid_planner.robot.limits import DATASHEET_LIMITS, DT, PLANNING_LIMITS, STEPS_PER_PHASE
from hybrid_planner.robot.pose import pose_error, yaw_down_quat
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.smoothness import check_limits, finite_differences
from hybrid_planner.robot.spheres import load_sphere_model
from hybrid_planner.robot.sphere_kinematics import sphere_positions

TARGET = np.r_[0.45, 0.35, 0.15, yaw_down_quat(0.0)]


@pytest.fixture(scope="module")
def robot():
    return load_panda()


@pytest.fixture(scope="module")
def free_plan():
    return plan_phase(HOME_Q, TARGET, seed=0)


def test_free_plan_reaches_goal_at_rest_within_limits(robot, free_plan):
    r = free_plan
    assert r.success and r.status == "converged"
    assert r.q.shape == (STEPS_PER_PHASE, 7)
    np.testing.assert_allclose(r.q[0], HOME_Q, atol=1e-9)
    pe, ae = pose_error(robot.ee_pose(r.q[-1]), TARGET)
    assert pe <= 1e-3 and np.rad2deg(ae) <= 0.1
    for lim in (PLANNING_LIMITS, DATASHEET_LIMITS):
        assert check_limits(r.q, lim, DT, rest_start=True, rest_end=True).within
    v, a, j = finite_differences(r.q, DT, rest_start=True, rest_end=True)
    assert np.abs(v[0]).max() < 0.5 and np.abs(v[-1]).max() < 0.5  # gentle start and stop


def test_free_plan_is_the_closed_form_optimum(free_plan):
    """Without obstacles and with inactive limits, the plan is the equality-constrained least-squares
    optimum of the acceleration + jerk cost, solved here independently with a dense KKT system."""
    cfg = ExpertConfig()
    T, n = STEPS_PER_PHASE, 7
    q0, qT = free_plan.q[0], free_plan.q[-1]
    # padded sequence: q0, q0, q_0..q_{T-1}, qT, qT ; differences per joint (joints decouple)
    def diff_mat(order):
        Tp = T + 4
        P = np.zeros((Tp, T))
        for r in range(Tp):
            P[r, min(max(r - 2, 0), T - 1)] = 1.0
        D = np.diff(np.eye(Tp), order, axis=0)
        return D @ P / DT**order
    D2, D3 = diff_mat(2), diff_mat(3)
    H = cfg.w_acc * D2.T @ D2 + cfg.w_jerk * D3.T @ D3
    E = np.zeros((2, T))
    E[0, 0] = E[1, -1] = 1.0
    K = np.block([[2 * H, E.T], [E, np.zeros((2, 2))]])
    ref = np.empty((T, n))
    for j in range(n):
        sol = np.linalg.solve(K, np.r_[np.zeros(T), q0[j], qT[j]])
        ref[:, j] = sol[:T]
    np.testing.assert_allclose(free_plan.q, ref, atol=1e-5)


def test_static_obstacle_is_avoided_with_margin(robot, free_plan):
    spheres = load_sphere_model("panda")
    mid = robot.ee_pose(free_plan.q[17])[:3]
    obstacle = np.array([[*mid, 0.06]])
    # the free plan goes through it
    assert min_clearance(sphere_positions(robot, spheres, free_plan.q), obstacle[None]).min() < 0
    cfg = ExpertConfig()
    r = plan_phase(HOME_Q, TARGET, static_obstacles=obstacle, seed=0, config=cfg)
    assert r.success, r.message
    d = min_clearance(sphere_positions(robot, spheres, r.q), np.broadcast_to(obstacle, (STEPS_PER_PHASE, 1, 4)))
    assert d.min() >= cfg.margin - cfg.tol_violation
    # and between the steps (joints interpolated linearly)
    qm = 0.5 * (r.q[1:] + r.q[:-1])
    assert min_clearance(sphere_positions(robot, spheres, qm), np.broadcast_to(obstacle, (STEPS_PER_PHASE - 1, 1, 4))).min() > 0
    assert check_limits(r.q, PLANNING_LIMITS, DT, rest_start=True, rest_end=True).within
    pe, ae = pose_error(robot.ee_pose(r.q[-1]), TARGET)
    assert pe <= 1e-3 and np.rad2deg(ae) <= 0.1


def test_time_indexed_avoids_what_static_initial_hits(robot, free_plan):
    """An obstacle that sweeps into the path mid-phase: frozen at its initial position it is harmless,
    so the static_initial plan collides with the moving obstacle; the time_indexed plan does not."""
    spheres = load_sphere_model("panda")
    T = STEPS_PER_PHASE
    mid = robot.ee_pose(free_plan.q[17])[:3]
    t = np.arange(T)
    centres = mid[None] + np.outer(np.clip((17 - t) / 8.0, 0, None), [0.0, 0.0, 0.9])  # comes down, stays
    moving = np.concatenate([centres, np.full((T, 1), 0.06)], axis=1)[:, None, :]
    res = {}
    for mode in ("static_initial", "time_indexed"):
        res[mode] = plan_phase(HOME_Q, TARGET, moving_obstacles=moving, obstacle_mode=mode, seed=0)
        assert res[mode].success, res[mode].message
    hit = lambda q: min_clearance(sphere_positions(robot, spheres, q), moving).min()
    assert hit(res["static_initial"].q) < 0
    assert hit(res["time_indexed"].q) >= 0


def test_obstacle_schedule_modes():
    T = 5
    moving = np.random.default_rng(0).uniform(0.1, 1.0, size=(T, 3, 4))
    static = np.array([[0.5, 0.0, 0.2, 0.05]])
    ti = obstacle_schedule(T, static, moving, "time_indexed")
    si = obstacle_schedule(T, static, moving, "static_initial")
    assert ti.shape == si.shape == (T, 4, 4)
    np.testing.assert_array_equal(ti[:, 1:], moving)
    np.testing.assert_array_equal(si[:, 1:], np.broadcast_to(moving[:1], moving.shape))
    np.testing.assert_array_equal(ti[:, 0], np.broadcast_to(static, (T, 4)))


def test_unreachable_target_fails_without_raising():
    r = plan_phase(HOME_Q, np.r_[2.5, 0.0, 0.2, yaw_down_quat(0.0)], seed=0)
    assert not r.success and r.status == "ik_failed" and r.q is None


def test_start_in_collision_is_reported(robot):
    spheres = load_sphere_model("panda")
    c = sphere_positions(robot, spheres, HOME_Q)[40, :3]
    r = plan_phase(HOME_Q, TARGET, static_obstacles=[[*c, 0.05]], seed=0)
    assert not r.success and r.status in ("start_in_collision", "ik_failed")
    g = plan_phase(HOME_Q, TARGET, seed=0).q_goal
    r2 = plan_joint_goal(HOME_Q, g, np.broadcast_to(np.array([[*c, 0.05]]), (STEPS_PER_PHASE, 1, 4)))
    assert r2.status == "start_in_collision" and not r2.success


def test_bad_input_raises():
    with pytest.raises(UnknownNameError):
        plan_phase(HOME_Q, TARGET, obstacle_mode="sometimes")
    with pytest.raises(OutOfRangeError):
        plan_phase(np.r_[HOME_Q[:6], 5.0], TARGET)
    with pytest.raises(InputError):
        plan_phase(HOME_Q, np.r_[0.4, 0.0, 0.2, 2.0, 0.0, 0.0, 0.0])  # unnormalised quaternion
    with pytest.raises(InputError):
        plan_phase(HOME_Q, TARGET, moving_obstacles=np.zeros((3, 2, 4)))  # wrong number of steps
    with pytest.raises(OutOfRangeError):
        plan_phase(HOME_Q, TARGET, static_obstacles=[[0.5, 0.0, 0.2, -0.1]])
    for kw in ({"margin": 1.0}, {"substeps": 0}, {"max_iterations": 0}, {"w_acc": 0.0, "w_jerk": 0.0},
               {"qp_solver": "nope"}, {"via_seeds": ((9.0,) * 7,)}):
        with pytest.raises(InputError):
            ExpertConfig(**kw)


def test_expert_picks_its_solver_through_the_shared_selection():
    """The expert's solver names and options come from hybrid_planner.solvers (one selection for the
    expert and the refiner): the same keyword dicts the expert passed to qpsolvers before."""
    import qpsolvers

    from hybrid_planner.expert.optimizer import EXPERT_QP_TOLERANCES, QP_SOLVERS
    from hybrid_planner.solvers.base import (
        AUTO_QPSOLVERS,
        QPSOLVERS_NAMES,
        SOLVER_CHOICES,
        resolve_qpsolvers_solver,
        tolerance_options,
    )

    assert QP_SOLVERS == ("auto", *QPSOLVERS_NAMES)
    assert {f"qpsolvers:{n}" for n in QPSOLVERS_NAMES} <= set(SOLVER_CHOICES)
    assert tolerance_options("piqp", *EXPERT_QP_TOLERANCES["piqp"]) == {"eps_abs": 1e-8, "eps_rel": 1e-8}
    assert tolerance_options("clarabel", *EXPERT_QP_TOLERANCES["clarabel"]) == {
        "tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}
    assert tolerance_options("osqp", *EXPERT_QP_TOLERANCES["osqp"]) == {
        "eps_abs": 1e-7, "eps_rel": 1e-7, "max_iter": 20000, "polishing": True, "verbose": False}
    assert tolerance_options("proxqp", 1e-6, 4000) == {"eps_abs": 1e-6, "eps_rel": 0.0, "max_iter": 4000}
    assert resolve_qpsolvers_solver("clarabel") == "clarabel"
    assert resolve_qpsolvers_solver("auto") == next(s for s in AUTO_QPSOLVERS if s in qpsolvers.available_solvers)

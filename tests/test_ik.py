"""Inverse kinematics: accuracy against independent FK, limits, failures, determinism, collisions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybrid_planner.errors import NonFiniteError, OutOfRangeError, QuaternionError, ShapeError
from hybrid_planner.robot.ik import IK_STATUSES, IKConfig, reach_radius, solve_ik, solve_ik_batch, solve_ik_trajectory
from hybrid_planner.robot import HOME_Q, load_panda

POS_TOL = 1e-3  # m
ANG_TOL = math.radians(0.1)  # rad


@pytest.fixture(scope="module")
def robot():
    return load_panda()


def _errors(robot, q, target):
    """Position (m) and angle (rad) error of FK(q) against a pose, computed from the transforms."""
    T = robot.frame_transforms(q)
    w, i, j, k = target[3:]
    R_t = np.array([
        [1 - 2 * (j * j + k * k), 2 * (i * j - k * w), 2 * (i * k + j * w)],
        [2 * (i * j + k * w), 1 - 2 * (i * i + k * k), 2 * (j * k - i * w)],
        [2 * (i * k - j * w), 2 * (j * k + i * w), 1 - 2 * (i * i + j * j)],
    ])
    cos = np.clip((np.trace(T[:3, :3].T @ R_t) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.linalg.norm(T[:3, 3] - target[:3])), float(np.arccos(cos))


def _random_q(robot, rng, shrink=0.05):
    lo, hi = robot.limits.q_min, robot.limits.q_max
    pad = shrink * (hi - lo)
    return rng.uniform(lo + pad, hi - pad)


def _assert_solved(robot, res, target):
    assert res.success, res.message
    assert res.status == "converged"
    pe, ae = _errors(robot, res.q, target)
    assert pe <= POS_TOL and ae <= ANG_TOL
    assert abs(pe - res.pos_error_m) < 1e-9 and abs(ae - res.ang_error_rad) < 1e-6
    assert np.all(res.q >= robot.limits.q_min) and np.all(res.q <= robot.limits.q_max)


def test_reaches_fk_targets_of_random_configurations(robot):
    rng = np.random.default_rng(0)
    for n in range(40):
        target = robot.ee_pose(_random_q(robot, rng))
        res = solve_ik(target, seed=n)
        _assert_solved(robot, res, target)
        assert res.min_clearance_m is None


def test_reaches_sampled_area_targets_of_both_scenes(robot):
    from hybrid_planner.scenes import COLLISION_AVOIDANCE_SCENE, GHOST_RECORDING_SCENE, sample_target

    rng = np.random.default_rng(1)
    for scene in (GHOST_RECORDING_SCENE, COLLISION_AVOIDANCE_SCENE):
        for area in (scene.pick_area, scene.place_area):
            for n in range(10):
                target = sample_target(area, rng)
                _assert_solved(robot, solve_ik(target, seed=n), target)


def test_default_tolerances_are_tight(robot):
    cfg = IKConfig()
    assert cfg.tolerance_pos <= 1e-4 and cfg.tolerance_ang <= math.radians(0.01)
    target = robot.ee_pose(_random_q(robot, np.random.default_rng(5)))
    res = solve_ik(target, seed=0)
    assert res.pos_error_m <= cfg.tolerance_pos and res.ang_error_rad <= cfg.tolerance_ang


def test_reach_radius_bounds_every_configuration(robot):
    rng = np.random.default_rng(2)
    Q = rng.uniform(robot.limits.q_min, robot.limits.q_max, size=(300, 7))
    p = robot.ee_pose(Q)[:, :3]
    d = np.linalg.norm(p - np.array([0.0, 0.0, 0.333]), axis=1)
    assert reach_radius(robot) >= d.max()
    assert reach_radius(robot) == pytest.approx(0.316 + 0.0825 + math.hypot(0.0825, 0.384) + 0.088 + 0.212, abs=1e-9)


def test_unreachable_target_reports_failure(robot):
    res = solve_ik([3.0, 0.0, 0.5, 0.0, 1.0, 0.0, 0.0], seed=0)
    assert not res.success and res.status == "unreachable"
    assert "reach" in res.message
    assert res.pos_error_m > 1.5
    assert res.q.shape == (7,)
    assert np.all(res.q >= robot.limits.q_min) and np.all(res.q <= robot.limits.q_max)
    assert res.status in IK_STATUSES


def test_target_inside_reach_but_not_solvable_fails_cleanly():
    # Directly below the base, inside the reach sphere but unreachable within the joint limits.
    res = solve_ik([0.0, 0.0, -0.3, 0.0, 1.0, 0.0, 0.0], seed=0, config=IKConfig(max_restarts=3))
    assert not res.success and res.status == "max_iterations"
    assert res.restarts == 3


def test_seeded_restarts_are_deterministic(robot):
    # A short iteration budget forces restarts, which draw from the seed.
    cfg = IKConfig(max_iterations=6, max_restarts=30)
    target = robot.ee_pose(_random_q(robot, np.random.default_rng(3)))
    a = solve_ik(target, seed_q=HOME_Q, seed=11, config=cfg)
    b = solve_ik(target, seed_q=HOME_Q, seed=11, config=cfg)
    assert a.restarts > 0
    np.testing.assert_array_equal(a.q, b.q)
    assert (a.status, a.restarts, a.iterations) == (b.status, b.restarts, b.iterations)
    c, d = solve_ik(target, config=cfg), solve_ik(target, config=cfg)  # default seed: reproducible too
    np.testing.assert_array_equal(c.q, d.q)
    with pytest.raises(OutOfRangeError) as info:
        solve_ik(target, seed="x")
    assert info.value.field == "seed"


def test_solution_stays_near_the_seed(robot):
    q_true = _random_q(robot, np.random.default_rng(4))
    target = robot.ee_pose(q_true)
    seed_q = np.clip(q_true + 0.05, robot.limits.q_min, robot.limits.q_max)
    res = solve_ik(target, seed_q=seed_q, seed=0)
    _assert_solved(robot, res, target)
    assert res.restarts == 0
    assert np.max(np.abs(res.q - q_true)) < 0.2


def _world_spheres(robot, q):
    from hybrid_planner.robot.spheres import load_sphere_model
    from hybrid_planner.robot.sphere_kinematics import sphere_positions

    return sphere_positions(robot, load_sphere_model("panda"), q)


def _clearance(a, b):
    """Least surface distance between two sphere sets, by brute force."""
    d = np.linalg.norm(a[:, None, :3] - b[None, :, :3], axis=-1) - a[:, None, 3] - b[None, :, 3]
    return float(d.min())


def test_solution_touching_an_obstacle_is_rejected(robot):
    target = np.array([0.5, -0.3, 0.15, 0.0, 1.0, 0.0, 0.0])
    free = solve_ik(target, seed=0)
    _assert_solved(robot, free, target)
    # An obstacle sphere centred on the first solution's elbow (a link4 sphere).
    from hybrid_planner.robot.spheres import load_sphere_model

    elbow = _world_spheres(robot, free.q)[load_sphere_model("panda").indices_of("panda_link4")[0]]
    obstacle = np.array([[*elbow[:3], 0.06]])
    assert _clearance(_world_spheres(robot, free.q), obstacle) < 0.0
    cfg = IKConfig(collision_margin=0.01)
    res = solve_ik(target, seed=0, obstacle_spheres=obstacle, config=cfg)
    _assert_solved(robot, res, target)
    clearance = _clearance(_world_spheres(robot, res.q), obstacle)
    assert clearance >= cfg.collision_margin
    assert res.min_clearance_m == pytest.approx(clearance, abs=1e-9)
    assert res.restarts >= 1


def test_obstacle_on_the_target_gives_in_collision(robot):
    target = np.array([0.5, -0.3, 0.15, 0.0, 1.0, 0.0, 0.0])
    obstacle = np.array([[0.5, -0.3, 0.15, 0.05]])
    res = solve_ik(target, seed=0, obstacle_spheres=obstacle, config=IKConfig(max_restarts=4))
    assert not res.success and res.status == "in_collision"
    assert res.min_clearance_m is not None and res.min_clearance_m < 0.01
    assert res.pos_error_m <= POS_TOL  # the pose was reached, the clearance was not


@pytest.mark.parametrize("pose, err, field", [
    ([0.5, 0.0, 0.2, 0.0, 2.0, 0.0, 0.0], QuaternionError, "target_pose"),
    ([0.5, np.nan, 0.2, 0.0, 1.0, 0.0, 0.0], NonFiniteError, "target_pose"),
    ([0.5, 0.0, 0.2, 1.0, 0.0, 0.0], ShapeError, "target_pose"),
    ([[0.5, 0.0, 0.2, 0.0, 1.0, 0.0, 0.0]], ShapeError, "target_pose"),
])
def test_bad_target_raises(pose, err, field):
    with pytest.raises(err) as info:
        solve_ik(pose)
    assert info.value.field == field


def test_bad_seed_and_obstacles_raise():
    target = [0.5, 0.0, 0.2, 0.0, 1.0, 0.0, 0.0]
    bad = np.array(HOME_Q)
    bad[3] = 0.5  # joint 4 must be <= -0.0698
    with pytest.raises(OutOfRangeError) as info:
        solve_ik(target, seed_q=bad)
    assert info.value.field == "seed_q" and "joint 4" in str(info.value)
    with pytest.raises(ShapeError):
        solve_ik(target, seed_q=HOME_Q[:6])
    with pytest.raises(ShapeError) as info:
        solve_ik(target, obstacle_spheres=np.zeros((2, 3)))
    assert info.value.field == "obstacle_spheres"
    with pytest.raises(OutOfRangeError):
        solve_ik(target, obstacle_spheres=[[0.0, 0.0, 0.0, -0.1]])


@pytest.mark.parametrize("kwargs, field", [
    ({"max_iterations": 0}, "max_iterations"),
    ({"max_restarts": -1}, "max_restarts"),
    ({"damping": 0.0}, "damping"),
    ({"tolerance_pos": -1e-3}, "tolerance_pos"),
    ({"tolerance_ang": float("nan")}, "tolerance_ang"),
    ({"max_step": 0.0}, "max_step"),
    ({"perturb_every": 1.5}, "perturb_every"),
])
def test_config_validation(kwargs, field):
    with pytest.raises(Exception) as info:
        IKConfig(**kwargs)
    assert getattr(info.value, "field", None) == field


def test_batch_matches_shape(robot):
    rng = np.random.default_rng(6)
    targets = robot.ee_pose(np.array([_random_q(robot, rng) for _ in range(3)]))
    results = solve_ik_batch(targets, seed=0)
    assert len(results) == 3
    for res, target in zip(results, targets):
        _assert_solved(robot, res, target)


def test_trajectory_recovers_a_smooth_fk_path(robot):
    rng = np.random.default_rng(7)
    q_a = _random_q(robot, rng, shrink=0.2)
    q_b = np.clip(q_a + rng.uniform(-0.6, 0.6, 7), robot.limits.q_min + 0.05, robot.limits.q_max - 0.05)
    s = np.linspace(0.0, 1.0, 34)
    s = 10 * s**3 - 15 * s**4 + 6 * s**5  # minimum-jerk timing
    Q = q_a + s[:, None] * (q_b - q_a)
    poses = robot.ee_pose(Q)
    out = solve_ik_trajectory(poses, q_a, seed=0)
    assert out.q.shape == (34, 7) and out.all_success
    for t in range(34):
        pe, ae = _errors(robot, out.q[t], poses[t])
        assert pe <= POS_TOL and ae <= ANG_TOL
    # Warm starts keep the path on one branch: no jumps larger than the generating path's.
    assert out.joint_step_rad.max() < 2.0 * np.abs(np.diff(Q, axis=0)).max() + 1e-3
    with pytest.raises(QuaternionError):
        solve_ik_trajectory(poses * np.r_[1, 1, 1, 2, 2, 2, 2], q_a)

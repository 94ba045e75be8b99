"""Pose utilities: quaternion/matrix round trips, canonical sign, angles."""

import numpy as np
import pytest

from hybrid_planner.errors import QuaternionError, ShapeError
from hybrid_planner.robot.limits import DATASHEET_LIMITS, PLANNING_LIMITS, JointLimits
from hybrid_planner.errors import OutOfRangeError
from hybrid_planner.robot.pose import (
    canonical_quat,
    matrix_to_quat,
    pose_error,
    quat_angle,
    quat_to_matrix,
    transform_from_pose,
    pose_from_transform,
    validate_pose,
    yaw_down_quat,
)


def random_unit(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_matrix_quat_round_trip():
    rng = np.random.default_rng(0)
    q = canonical_quat(random_unit(rng, 200))
    R = quat_to_matrix(q)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(matrix_to_quat(R), q, atol=1e-12)


def test_canonical_sign_and_angle():
    rng = np.random.default_rng(1)
    q = random_unit(rng, 50)
    c = canonical_quat(q)
    assert np.all(c[:, 0] >= 0)
    np.testing.assert_allclose(quat_angle(q, c), 0.0, atol=1e-7)
    # known answer: 90 deg about z
    qz = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    assert quat_angle(np.array([1.0, 0, 0, 0]), qz) == pytest.approx(np.pi / 2, abs=1e-12)
    assert quat_angle(qz, qz) == pytest.approx(0.0, abs=1e-12)
    # tiny angles are resolved accurately
    e = 1e-7
    qe = np.array([np.cos(e / 2), np.sin(e / 2), 0, 0])
    assert quat_angle(np.array([1.0, 0, 0, 0]), qe) == pytest.approx(e, rel=1e-6)


def test_top_down_quaternions():
    yaw = np.linspace(-np.pi, np.pi, 13)
    q = yaw_down_quat(yaw)
    R = quat_to_matrix(q)
    np.testing.assert_allclose(R[:, :, 2], np.tile([0, 0, -1.0], (13, 1)), atol=1e-12)
    np.testing.assert_allclose(np.arctan2(R[:, 1, 0], R[:, 0, 0]), np.arctan2(np.sin(yaw), np.cos(yaw)), atol=1e-12)
    assert np.all(q[:, 0] >= 0)
    # w = 0 boundary: the tie-break keeps the sign unique
    np.testing.assert_allclose(canonical_quat(-q), q)


def test_pose_transform_round_trip_and_errors():
    rng = np.random.default_rng(2)
    pose = np.concatenate([rng.normal(size=(10, 3)), canonical_quat(random_unit(rng, 10))], axis=1)
    np.testing.assert_allclose(pose_from_transform(transform_from_pose(pose)), pose, atol=1e-12)
    d, a = pose_error(pose, pose + np.r_[0.3, 0.4, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(d, 0.5)
    np.testing.assert_allclose(a, 0.0, atol=1e-7)


def test_validate_pose():
    with pytest.raises(QuaternionError, match="target"):
        validate_pose("target", [0, 0, 0, 2, 0, 0, 0])
    with pytest.raises(ShapeError, match="target"):
        validate_pose("target", [0, 0, 0, 1, 0, 0])
    out = validate_pose("target", [0, 0, 0, -1, 0, 0, 0])
    assert out[3] == 1.0


def test_limits_are_consistent():
    assert np.all(PLANNING_LIMITS.j_max <= DATASHEET_LIMITS.j_max)
    assert np.all(PLANNING_LIMITS.a_max <= DATASHEET_LIMITS.a_max)
    np.testing.assert_array_equal(PLANNING_LIMITS.q_min, DATASHEET_LIMITS.q_min)
    with pytest.raises(OutOfRangeError, match="q_min"):
        JointLimits(np.ones(7), np.zeros(7), np.ones(7), np.ones(7), np.ones(7))
    with pytest.raises(OutOfRangeError, match="v_max"):
        JointLimits(np.zeros(7), np.ones(7), -np.ones(7), np.ones(7), np.ones(7))

"""The network coordinates of Cartesian actions (hybrid_planner.policies.actions)."""

import numpy as np
import pytest

from hybrid_planner.errors import OutOfRangeError, UnknownNameError
from hybrid_planner.policies.actions import decode_actions, encode_actions
from hybrid_planner.policies.config import PolicyConfig, preset
from hybrid_planner.robot.pose import canonical_quat, quat_angle, quat_to_matrix, yaw_down_quat


def _poses(rng, n):
    """Top-down grasps with yaw in [-pi/2, pi/2], tilted by up to ~20 deg."""
    yaw = rng.uniform(-np.pi / 2, np.pi / 2, n)
    q = yaw_down_quat(yaw) + rng.normal(0.0, 0.1, (n, 4))
    q = canonical_quat(q / np.linalg.norm(q, axis=-1, keepdims=True))
    return np.concatenate([rng.uniform(-0.5, 0.5, (n, 3)), q], axis=-1)


@pytest.mark.parametrize("rotation", ["world", "grasp"])
def test_round_trip(rotation):
    poses = _poses(np.random.default_rng(0), 200)
    back = decode_actions(encode_actions(poses, "cartesian", rotation), "cartesian", rotation)
    np.testing.assert_allclose(back[:, :3], poses[:, :3], atol=0)
    assert np.degrees(quat_angle(back[:, 3:], poses[:, 3:])).max() < 1e-6
    assert np.all(back[:, 3] >= 0.0)


def test_grasp_coordinates_are_continuous_where_world_flips():
    # a yaw sweep through the top-down grasp, slightly tilted: the w >= 0 quaternion flips sign
    yaw = np.linspace(-1.2, 1.2, 241)
    tilt = np.array([np.cos(0.05), 0.0, np.sin(0.05), 0.0])  # 0.1 rad about y
    R = quat_to_matrix(yaw_down_quat(yaw)) @ quat_to_matrix(tilt)
    from hybrid_planner.robot.pose import matrix_to_quat

    poses = np.concatenate([np.zeros((yaw.size, 3)), matrix_to_quat(R)], axis=-1)
    world = encode_actions(poses, "cartesian", "world")[:, 3:]
    grasp = encode_actions(poses, "cartesian", "grasp")[:, 3:]
    assert np.abs(np.diff(world, axis=0)).max() > 1.0  # the flip this module exists for
    assert np.abs(np.diff(grasp, axis=0)).max() < 0.01  # 0.01 rad steps, no jump
    assert grasp[:, 0].min() > 0.8  # within ~70 deg of the grasp


def test_joints_pass_through_and_bad_names_raise():
    q = np.random.default_rng(1).normal(size=(34, 7))
    np.testing.assert_array_equal(encode_actions(q, "joint"), q)
    np.testing.assert_array_equal(decode_actions(q, "joint"), q)
    with pytest.raises(UnknownNameError, match="rotation"):
        encode_actions(q, "cartesian", "euler")
    with pytest.raises(UnknownNameError, match="space"):
        decode_actions(q, "task")


def test_config_rotation():
    assert preset("cartesian-transformer").rotation == "grasp"
    assert preset("joint-unet").rotation == "world"
    old = preset("cartesian-unet").to_dict()
    del old["rotation"]  # a checkpoint written before the option
    assert PolicyConfig.from_dict(old).rotation == "world"
    with pytest.raises(OutOfRangeError, match="rotation"):
        PolicyConfig(space="joint", rotation="grasp")

"""Robot model: FK against PyBullet, Jacobians against finite differences, bad input."""

import numpy as np
import pybullet as p
import pytest

from hybrid_planner import DATASHEET_LIMITS, HOME_Q, load_panda
from hybrid_planner.errors import NonFiniteError, OutOfRangeError, ShapeError, UnknownNameError
from hybrid_planner.robot.limits import FINGER_OPENING
from hybrid_planner.robot.pose import quat_angle
from hybrid_planner.robot import panda_urdf_path

FRAMES = ["panda_link1", "panda_link3", "panda_link5", "panda_link7", "panda_hand", "panda_leftfinger", "panda_grasptarget"]


@pytest.fixture(scope="module")
def robot():
    return load_panda()


@pytest.fixture(scope="module")
def bullet():
    cid = p.connect(p.DIRECT)
    body = p.loadURDF(panda_urdf_path(), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
    links = {p.getJointInfo(body, j, physicsClientId=cid)[12].decode(): j for j in range(p.getNumJoints(body, physicsClientId=cid))}
    joints = {p.getJointInfo(body, j, physicsClientId=cid)[1].decode(): j for j in range(p.getNumJoints(body, physicsClientId=cid))}
    yield cid, body, links, joints
    p.disconnect(cid)


def random_q(rng, n):
    lim = DATASHEET_LIMITS
    return rng.uniform(lim.q_min, lim.q_max, size=(n, 7))


def test_fk_matches_pybullet(robot, bullet):
    cid, body, links, joints = bullet
    rng = np.random.default_rng(0)
    Q = random_q(rng, 120)
    T = robot.frame_transforms(Q, FRAMES)  # (120, F, 4, 4)
    max_pos, max_ang = 0.0, 0.0
    for n, q in enumerate(Q):
        for i in range(7):
            p.resetJointState(body, joints[f"panda_joint{i + 1}"], q[i], physicsClientId=cid)
        for f in ("panda_finger_joint1", "panda_finger_joint2"):
            p.resetJointState(body, joints[f], FINGER_OPENING, physicsClientId=cid)
        for k, frame in enumerate(FRAMES):
            st = p.getLinkState(body, links[frame], computeForwardKinematics=True, physicsClientId=cid)
            pos = np.array(st[4])
            x, y, z, w = st[5]
            quat_pb = np.array([w, x, y, z])
            from hybrid_planner.robot.pose import matrix_to_quat
            quat_pin = matrix_to_quat(T[n, k, :3, :3])
            max_pos = max(max_pos, np.linalg.norm(pos - T[n, k, :3, 3]))
            max_ang = max(max_ang, float(quat_angle(quat_pb, quat_pin)))
    assert max_pos <= 1e-6
    assert max_ang <= 1e-5


def test_ee_pose_batched_equals_single(robot):
    rng = np.random.default_rng(1)
    Q = random_q(rng, 5)
    batched = robot.ee_pose(Q)
    assert batched.shape == (5, 7)
    for n in range(5):
        np.testing.assert_allclose(robot.ee_pose(Q[n]), batched[n], atol=1e-12)
    assert np.all(batched[:, 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(batched[:, 3:], axis=1), 1.0, atol=1e-12)


def test_home_pose_points_down(robot):
    T = robot.frame_transforms(HOME_Q)
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-5)


@pytest.mark.parametrize("link", ["panda_link2", "panda_link5", "panda_hand", "panda_rightfinger"])
def test_point_jacobians_match_finite_differences(robot, link):
    rng = np.random.default_rng(2)
    Q = random_q(rng, 4) * 0.9
    pts = rng.uniform(-0.1, 0.1, size=(3, 3))
    J = robot.point_jacobians(Q, link, pts)
    assert J.shape == (4, 3, 3, 7)
    eps = 1e-6
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = eps
        fd = (robot.points_world(Q + dq, link, pts) - robot.points_world(Q - dq, link, pts)) / (2 * eps)
        np.testing.assert_allclose(J[..., i], fd, atol=1e-7)


def test_frame_jacobian_linear_part_matches_point_jacobian(robot):
    q = HOME_Q + 0.2
    Jf = robot.frame_jacobian(q)
    Jp = robot.point_jacobians(q, robot.ee_frame, np.zeros((1, 3)))[0]
    np.testing.assert_allclose(Jf[:3], Jp, atol=1e-12)


def test_bad_input_raises_typed_errors(robot):
    with pytest.raises(ShapeError, match="q"):
        robot.ee_pose(np.zeros(6))
    with pytest.raises(NonFiniteError, match="q"):
        robot.ee_pose(np.array([np.nan, 0, 0, -1, 0, 1, 0]))
    with pytest.raises(OutOfRangeError, match="joint 4"):
        robot.ee_pose(np.zeros(7))  # joint 4 upper limit is -0.0698
    with pytest.raises(UnknownNameError, match="panda_link9"):
        robot.frame_transforms(HOME_Q, "panda_link9")
    with pytest.raises(ShapeError, match="points_link"):
        robot.point_jacobians(HOME_Q, "panda_link1", np.zeros((3, 2)))

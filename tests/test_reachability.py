"""The strict flag's maths: the other arm's joints from its spheres, reachable-set covers that contain
every motion within the limits (Monte Carlo against an independent simulation), and the check."""

import numpy as np
import pytest

from hybrid_planner.errors import OutOfRangeError, ShapeError
from hybrid_planner.robot.limits import DATASHEET_LIMITS, DT
from hybrid_planner.robot.mesh_distance import apply_placement_spheres, placement_matrix
from hybrid_planner.reachability import (JOINT_FIT_TOLERANCE_M, joints_from_spheres, reachable_check,
                                         reachable_covers)
from hybrid_planner.refinement.geometry import SphereGeometry
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.robot.spheres import load_sphere_model
from hybrid_planner.robot.sphere_kinematics import sphere_positions

ROBOT = load_panda()
SPHERES = load_sphere_model("panda")
LIM = DATASHEET_LIMITS


def placed(q, placement="mirror_x"):
    return apply_placement_spheres(sphere_positions(ROBOT, SPHERES, q, check_limits=False), placement, 1.0)


@pytest.mark.parametrize("placement", ["mirror_x", "rotate_180"])
def test_joints_are_recovered_from_placed_spheres(placement):
    rng = np.random.default_rng(3)
    M = placement_matrix(placement, 1.0)
    for _ in range(4):
        q = np.clip(HOME_Q + rng.normal(0, 0.6, 7), LIM.q_min + 0.05, LIM.q_max - 0.05)
        est, res = joints_from_spheres(placed(q, placement), M)
        assert res <= JOINT_FIT_TOLERANCE_M
        # the same spheres (the fit is judged by what it explains, not by the joint values)
        np.testing.assert_allclose(placed(est, placement), placed(q, placement), atol=1e-6)


def test_spheres_of_no_configuration_are_not_explained():
    sp = placed(HOME_Q)
    sp[20:, :3] += 0.05  # half the arm moved rigidly away from the rest: no configuration explains it
    _, res = joints_from_spheres(sp, placement_matrix("mirror_x", 1.0))
    assert res > JOINT_FIT_TOLERANCE_M
    with pytest.raises(ShapeError, match="spheres"):
        joints_from_spheres(sp[:10], placement_matrix("mirror_x", 1.0))


def _simulate(q0, v0, rng, steps, sub=20):
    """Joint paths within the datasheet velocity, acceleration and position limits: random
    bang-bang-ish accelerations, integrated finely (an independent model of the other arm)."""
    h = DT / sub
    q, v = q0.copy(), v0.copy()
    out = [q.copy()]
    for _ in range(steps * sub):
        a = rng.choice([-1.0, 1.0], 7) * LIM.a_max * rng.uniform(0.5, 1.0, 7)
        v_new = np.clip(v + a * h, -LIM.v_max, LIM.v_max)
        q_new = q + 0.5 * (v + v_new) * h
        hit = (q_new < LIM.q_min) | (q_new > LIM.q_max)
        q_new[hit], v_new[hit] = q[hit], 0.0  # stop at a position limit (decelerating instantly is a bound)
        q, v = q_new, v_new
        out.append(q.copy())
    return np.array(out)


def test_covers_contain_every_motion_within_the_limits():
    rng = np.random.default_rng(11)
    M = placement_matrix("mirror_x", 1.0)
    k = 3
    worst = -np.inf
    for trial in range(12):
        q_prev = np.clip(HOME_Q + rng.normal(0, 0.5, 7), LIM.q_min + 0.3, LIM.q_max - 0.3)
        v = rng.uniform(-0.5, 0.5, 7) * LIM.v_max
        path = _simulate(q_prev, v, rng, k + 1)  # row 20 = one step later: that is "now"
        q_before, q_now = path[0], path[20]
        covers = reachable_covers(q_now, q_before, k, M)
        future = path[20:]  # from now on, 20 rows per step
        for i in range(k):
            rows = future[i * 20:(i + 1) * 20 + 1]  # the whole interval i
            sp = placed(rows)
            d = np.linalg.norm(sp[..., :3] - covers[i, None, :, :3], axis=-1) + sp[..., 3] - covers[i, None, :, 3]
            worst = max(worst, float(d.max()))
    assert worst <= 1e-9  # every sphere of every simulated configuration lies inside its cover


def test_covers_without_velocity_use_the_velocity_limit_only():
    M = placement_matrix("mirror_x", 1.0)
    a = reachable_covers(HOME_Q, None, 1, M)
    b = reachable_covers(HOME_Q, HOME_Q, 1, M)  # at rest: the acceleration limit is tighter
    assert np.all(a[..., 3] >= b[..., 3] - 1e-12) and np.any(a[..., 3] > b[..., 3] + 1e-3)
    with pytest.raises(OutOfRangeError, match="steps"):
        reachable_covers(HOME_Q, None, 0, M)


def test_reachable_check_false_near_and_true_far():
    geom = SphereGeometry(ROBOT, SPHERES)
    M = placement_matrix("mirror_x", 1.0)
    ghost_q = HOME_Q.copy()
    covers = reachable_covers(ghost_q, ghost_q, 1, M)  # the other arm at home, at rest
    # our arm at home is about 40 cm from the mirrored one: within what the other arm can reach in 0.1 s
    near = np.repeat(HOME_Q[None], 3, axis=0)
    safe, lb = reachable_check(geom, near, 1, covers)
    assert safe is False and lb < 0
    # the same arm against the other one standing 2.5 m away: outside anything it can reach in 0.1 s
    far_covers = reachable_covers(ghost_q, ghost_q, 1, placement_matrix("mirror_x", 2.5))
    safe, lb = reachable_check(geom, near, 1, far_covers)
    assert safe is True and lb > 0
    # and the lower bound is a bound: the exact clearance at the samples is at least it
    own = sphere_positions(ROBOT, SPHERES, HOME_Q)
    c = far_covers[0]
    exact = (np.linalg.norm(own[:, None, :3] - c[None, :, :3], axis=-1) - own[:, None, 3] - c[None, :, 3]).min()
    assert lb <= exact + 1e-9

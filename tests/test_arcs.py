"""The chord-arc bound (hybrid_planner.arcs) against dense forward kinematics, and the forecasts and
certificates that use it: a certified plan must stay clear of a real arm that moves on arcs."""

import numpy as np
import pytest

from hybrid_planner.arcs import (chord_deviation, grow_radii, implied_speed_ratio, joint_path_from_spheres,
                                 speed_limit_deviation)
from hybrid_planner.errors import ShapeError
from hybrid_planner.forecast import STRAIGHT_LINES, OracleForecast
from hybrid_planner.robot.limits import DATASHEET_LIMITS
from hybrid_planner.robot.mesh_distance import placement_matrix
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.robot.spheres import load_sphere_model
from hybrid_planner.robot.sphere_kinematics import sphere_positions

ROBOT, SM = load_panda(), load_sphere_model("panda")


def _dense_deviation(q0, dq, n=401):
    s = np.linspace(0.0, 1.0, n)
    P = sphere_positions(ROBOT, SM, q0 + s[:, None] * dq, check_limits=False)[..., :3]
    chord = (1 - s)[:, None, None] * P[0] + s[:, None, None] * P[-1]
    return np.linalg.norm(P - chord, axis=-1).max(axis=0)


@pytest.mark.parametrize("substeps", [1, 2, 4])
def test_bound_holds_against_dense_kinematics(substeps):
    rng = np.random.default_rng(7)
    lim = ROBOT.limits
    for _ in range(40):
        q0 = rng.uniform(lim.q_min, lim.q_max)
        dq = rng.uniform(-1, 1, 7) * DATASHEET_LIMITS.v_max * 0.1 * rng.uniform(0.1, 2.0)  # up to 2x the datasheet
        bound = chord_deviation(np.vstack([q0, q0 + dq]), substeps=substeps)[0]
        true = _dense_deviation(q0, dq)
        assert np.all(true <= bound + 1e-9)


def test_one_joint_gives_the_sagitta_and_substeps_tighten_it():
    dq = np.zeros(7)
    dq[0] = 0.2175  # joint 1 at the datasheet speed for 0.1 s
    q = np.vstack([HOME_Q, HOME_Q + dq])
    true = _dense_deviation(HOME_Q, dq)
    # a point at distance R from joint 1's axis leaves its chord by R (1 - cos(θ/2)) ≈ θ² R / 8
    P = sphere_positions(ROBOT, SM, HOME_Q, check_limits=False)[:, :3]
    R = np.hypot(P[:, 0], P[:, 1])  # joint 1's axis is the base's z axis through the origin
    moving = np.array([link != "panda_link0" for link in SM.links])  # the base's spheres stay
    np.testing.assert_allclose(true[moving], R[moving] * (1 - np.cos(dq[0] / 2)), atol=2e-6)
    assert np.all(true[~moving] < 1e-12)
    b1, b4 = chord_deviation(q, substeps=1)[0], chord_deviation(q, substeps=4)[0]
    assert np.all(b4 <= b1 + 1e-12)
    assert b4.max() < 1.25 * true.max()
    stretched = HOME_Q.copy()
    stretched[1], stretched[3] = 1.0, -0.4  # the arm reaching out: its hand about 0.8 m from joint 1's axis
    assert _dense_deviation(stretched, dq).max() > 3e-3  # more than the 2.5 mm the certificate proves between samples


def test_still_arm_has_no_deviation_and_speed_limits_give_a_large_one():
    q = np.repeat(HOME_Q[None], 3, axis=0)
    np.testing.assert_array_equal(chord_deviation(q), 0.0)
    assert chord_deviation(q[:1]).shape == (0, SM.n_spheres)
    worst = speed_limit_deviation()
    assert worst.shape == (SM.n_spheres,) and worst.max() > 0.05  # why the joints are needed


def test_grow_radii_uses_both_neighbouring_intervals():
    sp = np.zeros((4, 2, 4))
    dev = np.array([[1.0, 0.0], [0.0, 2.0], [3.0, 0.0]])
    out = grow_radii(sp, dev)
    np.testing.assert_array_equal(out[..., 3], [[1, 0], [1, 2], [3, 2], [3, 0]])
    out = grow_radii(sp, dev[1:], first_row=1)
    np.testing.assert_array_equal(out[..., 3], [[0, 0], [0, 2], [3, 2], [3, 0]])
    with pytest.raises(ShapeError, match="deviation"):
        grow_radii(sp, -dev)


def test_implied_speed_ratio():
    q = np.vstack([HOME_Q, HOME_Q + np.r_[0.2175 * 2, 0, 0, 0, 0, 0, 0]])
    assert implied_speed_ratio(q) == pytest.approx(2.0)
    assert implied_speed_ratio(q[:1]) == 0.0


def _placed_spheres(q, placement="mirror_x"):
    M = placement_matrix(placement)
    S = sphere_positions(ROBOT, SM, q, check_limits=False)
    S[..., :3] = S[..., :3] @ M[:3, :3].T + M[:3, 3]
    return S, M


def test_joint_path_is_recovered_and_foreign_spheres_are_not():
    rng = np.random.default_rng(3)
    q = HOME_Q + np.cumsum(rng.normal(0, 0.05, (6, 7)), axis=0)
    S, M = _placed_spheres(q, "rotate_180")
    np.testing.assert_allclose(joint_path_from_spheres(S, M), q, atol=1e-7)
    S2 = S.copy()
    S2[3, 40, :3] += 0.01
    assert joint_path_from_spheres(S2, M) is None


def test_oracle_grows_radii_by_the_arcs_of_a_fast_arm():
    q = np.repeat(HOME_Q[None], 35, axis=0)
    q[:, 0] = HOME_Q[0] + np.arange(35) * 0.2175 * 2 * 0.5  # joint 1 at the datasheet speed
    S, _ = _placed_spheres(q)
    f = OracleForecast(S)
    out = f(S[:3], 34)
    grow = out[..., 3] - S[:34, :, 3]
    np.testing.assert_array_equal(grow[:2], 0.0)  # the past is not grown
    dense = _dense_deviation(q[5], q[6] - q[5])
    assert np.all(grow[5] >= dense - 1e-9) and np.all(grow[6] >= dense - 1e-9)
    assert "joint-linearly" in f.between_steps
    # spheres that are no Panda's: the forecast says it takes the chords
    junk = np.random.default_rng(0).uniform(0, 1, (35, 61, 4))
    g = OracleForecast(junk)
    np.testing.assert_array_equal(g(junk[:3], 34), junk[:34])
    assert g.between_steps.startswith(STRAIGHT_LINES)

"""Finite differences and limit checks on trajectories with known answers."""

import numpy as np
import pytest

from hybrid_planner.robot import HOME_Q
from hybrid_planner.smoothness import check_limits, difference_matrix, finite_differences


def test_known_answers_for_polynomials():
    dt = 0.1
    t = np.arange(34) * dt
    # q = c t^3 on joint 1: third difference / dt^3 = 6 c exactly
    q = np.tile(HOME_Q, (34, 1))
    q[:, 0] = 0.5 * t**3
    v, a, j = finite_differences(q, dt)
    np.testing.assert_allclose(j[:, 0], 3.0, rtol=1e-9)
    np.testing.assert_allclose(j[:, 1:], 0.0, atol=1e-9)
    assert v.shape == (33, 7) and a.shape == (32, 7) and j.shape == (31, 7)


@pytest.mark.parametrize("rest_start,rest_end", [(False, False), (True, False), (True, True)])
@pytest.mark.parametrize("order", [1, 2, 3])
def test_difference_matrix_matches_finite_differences(order, rest_start, rest_end):
    rng = np.random.default_rng(order)
    q = rng.normal(size=(34, 7))
    D = difference_matrix(34, order, 0.1, rest_start=rest_start, rest_end=rest_end)
    ref = finite_differences(q, 0.1, rest_start=rest_start, rest_end=rest_end)[order - 1]
    np.testing.assert_allclose(D @ q.ravel(), ref.ravel(), rtol=1e-12, atol=1e-9)


def test_check_limits_counts_violations():
    q = np.tile(HOME_Q, (34, 1))
    rep = check_limits(q, rest_start=True, rest_end=True)
    assert rep.within and rep.violations_j == 0
    # a 0.1 rad step at dt 0.1 s: velocity 1 rad/s (within 2.175)
    q2 = q.copy()
    q2[17:, 3] += 0.1
    rep2 = check_limits(q2, rest_start=True, rest_end=True)
    # jerk of a unit step s: third differences (1, -2, 1)*s / dt^3 -> max 2 * 0.1 / 1e-3 = 200 rad/s^3
    assert rep2.max_abs_j[3] == pytest.approx(200.0, rel=1e-9)
    assert rep2.max_abs_a[3] == pytest.approx(10.0, rel=1e-9)
    assert rep2.violations_j == 0 and rep2.violations_a == 0 and rep2.within
    q3 = q.copy()
    q3[17:, 3] += 0.3  # jerk 600 > 500, acc 30 > 12.5 -> violations
    rep3 = check_limits(q3, rest_start=True, rest_end=True)
    assert not rep3.within
    assert rep3.violations_j == 1 and rep3.violations_a == 2  # jerk (300, -600, 300), acc (30, -30)
    assert rep3.ratio_j[3] == pytest.approx(600.0 / 500.0)


def test_min_jerk_is_at_rest_at_both_ends_and_exact_in_between():
    from hybrid_planner.errors import OutOfRangeError
    from hybrid_planner.smoothness import min_jerk

    q0, q1 = np.zeros(7), np.arange(1.0, 8.0)
    q = min_jerk(q0, q1, 35)
    assert q.shape == (35, 7)
    np.testing.assert_array_equal(q[0], q0)
    np.testing.assert_allclose(q[-1], q1, atol=1e-14)
    np.testing.assert_allclose(q[17], 0.5 * (q0 + q1), atol=1e-14)  # symmetric about the middle
    t = np.linspace(0, 1, 35)
    np.testing.assert_allclose(q[:, 2], 3 * (10 * t**3 - 15 * t**4 + 6 * t**5), atol=1e-12)
    # at rest at both ends: the first step moves by 10 h^3 of the way (h = 1/34), not h
    np.testing.assert_allclose(q[1], 10 * (1 / 34) ** 3 * (q1 - q0), rtol=0.05)
    np.testing.assert_allclose(q[-1] - q[-2], q[1] - q[0], atol=1e-12)
    with pytest.raises(OutOfRangeError, match="n"):
        min_jerk(q0, q1, 1)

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

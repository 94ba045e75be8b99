"""Forecasts: known answers (a translating sphere set is predicted exactly), inflation, oracle, errors."""

import numpy as np
import pytest

from hybrid_planner.errors import InputError, OutOfRangeError, ShapeError, UnknownNameError
from hybrid_planner.forecast import (ConstantVelocityForecast, Forecast, OracleForecast, StaticForecast,
                                     make_forecast)
from hybrid_planner.robot.limits import DT


def translating(v=(0.3, -0.1, 0.05), T=34, N=61, seed=0):
    rng = np.random.default_rng(seed)
    base = np.concatenate([rng.uniform(-1, 1, (N, 3)), rng.uniform(0.01, 0.1, (N, 1))], axis=1)
    shift = np.arange(T)[:, None, None] * DT * np.r_[v, 0.0][None, None]
    return base[None] + shift


@pytest.mark.parametrize("t", [1, 2, 5, 20])
def test_constant_velocity_is_exact_for_translation(t):
    truth = translating()
    f = ConstantVelocityForecast(radius_growth_m_per_s=0.0, speed_growth=0.0, max_extrapolation_s=None)
    pred = f(truth[: t + 1])
    np.testing.assert_allclose(pred, truth, atol=1e-12)
    np.testing.assert_allclose(f.velocity(truth[: t + 1]), np.tile([0.3, -0.1, 0.05], (61, 1)), atol=1e-12)


def test_constant_velocity_radius_grows_with_lookahead():
    truth = translating()
    f = ConstantVelocityForecast(radius_growth_m_per_s=0.05, speed_growth=0.2, max_extrapolation_s=None)
    t = 4
    pred = f(truth[: t + 1])
    np.testing.assert_array_equal(pred[: t + 1], truth[: t + 1])  # the seen rows unchanged
    speed = np.linalg.norm([0.3, -0.1, 0.05])
    h = np.arange(1, 34 - t)[:, None] * DT
    expected = truth[t, :, 3][None] + 0.05 * h + 0.2 * speed * h
    np.testing.assert_allclose(pred[t + 1:, :, 3], expected, atol=1e-12)
    assert np.all(np.diff(pred[t:, :, 3], axis=0) > 0)
    np.testing.assert_allclose(pred[t + 1:, :, :3], truth[t + 1:, :, :3], atol=1e-12)  # centres still exact


def test_constant_velocity_stops_extrapolating():
    truth = translating()
    f = ConstantVelocityForecast(radius_growth_m_per_s=0.0, speed_growth=0.0, max_extrapolation_s=0.5)
    pred = f(truth[:3])
    np.testing.assert_allclose(pred[:8], truth[:8], atol=1e-12)  # 5 steps = 0.5 s exact
    np.testing.assert_allclose(pred[8:], np.broadcast_to(truth[7], pred[8:].shape), atol=1e-12)


def test_constant_velocity_least_squares_window_and_cap():
    truth = translating(v=(3.0, 0.0, 0.0))
    capped = ConstantVelocityForecast(max_speed_m_per_s=1.0, window=4)
    v = capped.velocity(truth[:6])
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0)
    noisy = truth.copy()
    noisy[:, :, :3] += np.random.default_rng(1).normal(0, 1e-3, noisy[:, :, :3].shape)
    v5 = ConstantVelocityForecast(window=8, max_speed_m_per_s=None).velocity(noisy[:10])
    assert np.abs(v5[:, 0] - 3.0).max() < 0.05
    # one observation: no velocity, inflation only
    one = ConstantVelocityForecast()(truth[:1])
    np.testing.assert_allclose(one[:, :, :3], np.broadcast_to(truth[0, :, :3], one[:, :, :3].shape))


def test_static_and_oracle():
    truth = translating()
    s = StaticForecast()(truth[:3])
    np.testing.assert_array_equal(s[:3], truth[:3])
    np.testing.assert_array_equal(s[3:], np.broadcast_to(truth[2], s[3:].shape))
    o = make_forecast("oracle", truth=truth)
    np.testing.assert_array_equal(o(truth[:3]), truth)
    for f in (StaticForecast(), ConstantVelocityForecast(), o):
        assert isinstance(f, Forecast) and f.name in ("static", "constant_velocity", "oracle")
        assert f(truth[:34]).shape == (34, 61, 4)


def test_forecast_errors():
    truth = translating()
    with pytest.raises(UnknownNameError, match="constant_velocity"):
        make_forecast("kalman")
    with pytest.raises(InputError, match="truth"):
        make_forecast("oracle")
    with pytest.raises(ShapeError, match="observed"):
        StaticForecast()(truth[0])
    with pytest.raises(OutOfRangeError, match="horizon"):
        StaticForecast()(truth[:5], horizon=3)
    with pytest.raises(OutOfRangeError, match="window"):
        ConstantVelocityForecast(window=1)
    bad = truth[:3].copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(InputError, match="observed"):
        ConstantVelocityForecast()(bad)
    with pytest.raises(ShapeError):
        make_forecast("oracle", truth=truth)(truth[:3, :10])


def test_with_terminal_hold_layout():
    from hybrid_planner.forecast import with_terminal_hold

    rng = np.random.default_rng(0)
    spheres = rng.uniform(0.0, 1.0, (36, 5, 4))  # 34 rows + 2 after the phase
    out = with_terminal_hold(spheres, 34)
    assert out.shape == (34, 15, 4)
    for s in range(33):  # own spheres, three times
        np.testing.assert_array_equal(out[s], np.tile(spheres[s], (3, 1)))
    np.testing.assert_array_equal(out[33], spheres[33:].reshape(-1, 4))
    np.testing.assert_array_equal(with_terminal_hold(spheres[:34], 34), spheres[:34])
    with pytest.raises(ShapeError, match="spheres"):
        with_terminal_hold(spheres[:30], 34)

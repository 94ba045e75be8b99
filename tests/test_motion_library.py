"""The motion-library forecast: known answers on recordings it holds, translation, distinct
neighbours, held-out evaluation ghosts, validation."""

import numpy as np
import pytest

from hybrid_planner.errors import InputError, OutOfRangeError, ShapeError
from hybrid_planner.forecast import FORECAST_NAMES, make_forecast
from hybrid_planner.motion_library import (MotionLibraryForecast, PlacementNotRecognisedError, build_library,
                                          default_library, detect_placement)
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.robot.spheres import load_sphere_model
from hybrid_planner.robot.sphere_kinematics import sphere_positions
from hybrid_planner.robot.mesh_distance import apply_placement_spheres

ROBOT = load_panda()
SPHERES = load_sphere_model("panda")


def recordings(n=4, steps=60, seed=0):
    """(n, steps, 7) smooth, distinct joint motions around home."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * 0.1
    amp = rng.uniform(0.2, 0.5, (n, 1, 7))
    w = rng.uniform(0.5, 1.5, (n, 1, 7))
    ph = rng.uniform(0, 2 * np.pi, (n, 1, 7))
    return HOME_Q + amp * np.sin(w * t[None, :, None] + ph)


def placed(q):
    return apply_placement_spheres(sphere_positions(ROBOT, SPHERES, q, check_limits=False), "mirror_x", 1.0)


@pytest.fixture(scope="module")
def rec():
    return recordings()


@pytest.fixture(scope="module")
def lib(rec):
    return build_library(rec, pad=5)


def test_a_recorded_motion_is_found_and_continued_exactly(rec, lib):
    f = MotionLibraryForecast(lib, k=1, window=4, radius_growth_m_per_s=0.0, arcs=True)
    truth = placed(rec[2])
    seen = truth[20:25]  # 5 rows seen, the 6th.. predicted
    e, i, cost = f.neighbours(seen)
    assert lib.episodes[e[0]] == 2 and i[0] == 24 + 5  # the library row of the last seen step (5 rows of padding)
    assert cost[0] < 1e-8
    pred = f(seen, horizon=15)
    assert pred.shape == (15, 61, 4)
    np.testing.assert_array_equal(pred[:4], seen[:4])
    np.testing.assert_allclose(pred[4:, :, :3], truth[24:35, :, :3], atol=1e-5)
    # from the current row on, the radii grow by the recorded arcs' deviation from their chords
    from hybrid_planner.arcs import chord_deviation, grow_radii

    want = grow_radii(truth[24:35], chord_deviation(rec[2][24:35]))[..., 3]
    np.testing.assert_allclose(pred[4:, :, 3], want, atol=1e-5)
    assert np.all(want >= truth[24:35, :, 3])


def test_a_translated_motion_is_predicted_translated(rec, lib):
    # the prediction starts where the ghost was last seen: a shifted copy is continued shifted (its
    # base moved too, so the placement is given: detection would not recognise it)
    f = MotionLibraryForecast(lib, k=1, radius_growth_m_per_s=0.0, placement="mirror_x")
    with pytest.raises(PlacementNotRecognisedError, match="panda_link0"):
        MotionLibraryForecast(lib, k=1)(placed(rec[1])[30:34] + np.array([0.03, 0, 0, 0]), horizon=10)
    truth = placed(rec[1])
    shift = np.array([0.03, -0.02, 0.01])
    seen = truth[30:34].copy()
    seen[..., :3] += shift
    pred = f(seen, horizon=10)
    np.testing.assert_allclose(pred[4:, :, :3], truth[34:40, :, :3] + shift, atol=1e-4)


def test_placement_is_detected_from_the_base_spheres(rec, lib):
    # the same recording seen under both named placements: detected, and continued exactly in each
    grown = {}
    for name in ("mirror_x", "rotate_180"):
        truth = apply_placement_spheres(sphere_positions(ROBOT, SPHERES, rec[3], check_limits=False), name, 1.0)
        assert detect_placement(truth[7]) == name
        pred = MotionLibraryForecast(lib, k=1, radius_growth_m_per_s=0.0, arcs=True)(truth[20:24], horizon=12)
        np.testing.assert_allclose(pred[4:, :, :3], truth[24:32, :, :3], atol=1e-5)
        grown[name] = pred[3:, :, 3] - truth[23:32, :, 3]
        straight = MotionLibraryForecast(lib, k=1, radius_growth_m_per_s=0.0)(truth[20:24], horizon=12)  # the default
        np.testing.assert_allclose(straight[4:], truth[24:32], atol=1e-5)
    # the arcs' deviation does not depend on where the arm stands
    np.testing.assert_allclose(grown["mirror_x"], grown["rotate_180"], atol=1e-9)
    assert grown["mirror_x"].min() >= 0 and grown["mirror_x"].max() > 0
    own = sphere_positions(ROBOT, SPHERES, rec[3, 0], check_limits=False)  # not placed: an unknown base
    assert detect_placement(own) is None
    assert detect_placement(apply_placement_spheres(own, "mirror_x", 1.2)) is None
    assert detect_placement(apply_placement_spheres(own, "mirror_x", 1.2), x_offset=1.2) == "mirror_x"
    with pytest.raises(InputError, match="placement.*mirror_x"):
        MotionLibraryForecast(lib, placement="sideways")


def test_union_of_distinct_recordings_and_growing_radii(rec, lib):
    f = MotionLibraryForecast(lib, k=3, radius_growth_m_per_s=0.1, radius_growth_max_m=0.25, arcs=False)
    seen = placed(rec[0])[10:14]
    e, _, cost = f.neighbours(seen)
    assert len(set(e.tolist())) == 3 and np.all(np.diff(cost) >= 0)
    pred = f(seen, horizon=10)
    assert pred.shape == (10, 3 * 61, 4)
    np.testing.assert_array_equal(pred[:4], np.tile(seen, (1, 3, 1)))
    grow = pred[4:, :61, 3] - seen[-1, :, 3]
    np.testing.assert_allclose(grow, np.tile(0.1 * 0.1 * np.arange(1, 7)[:, None], (1, 61)), atol=1e-12)
    capped = MotionLibraryForecast(lib, k=1, radius_growth_m_per_s=1.0, radius_growth_max_m=0.05,
                                   arcs=False)(seen, horizon=10)
    assert np.allclose(capped[4:, :, 3] - seen[-1, :, 3], np.minimum(0.1 * np.arange(1, 7), 0.05)[:, None])


def test_validation(lib):
    with pytest.raises(OutOfRangeError, match="k"):
        MotionLibraryForecast(lib, k=0)
    with pytest.raises(OutOfRangeError, match="radius_growth_m_per_s"):
        MotionLibraryForecast(lib, radius_growth_m_per_s=-1.0)
    with pytest.raises(InputError, match="library"):
        MotionLibraryForecast("not a library")
    f = MotionLibraryForecast(lib)
    with pytest.raises(ShapeError, match="observed"):
        f(np.zeros((3, 10, 4)))
    with pytest.raises(ShapeError, match="recorded_q"):
        build_library(np.zeros((2, 1, 7)))
    with pytest.raises(OutOfRangeError, match="pad"):
        build_library(recordings(1), pad=-1)


def test_default_library_holds_out_the_evaluation_ghosts():
    from hybrid_planner.datasets.storage import load_dataset

    assert "library" in FORECAST_NAMES
    ca = load_dataset("collision_avoidance")
    lib = default_library()
    used = {int(ca.arrays["ghost_episode"][e]) for e in np.asarray(ca.split("eval"))}
    assert used and not used & set(lib.episodes.tolist())
    assert lib.n_episodes == ca.ghost_source.episodes - len(used)
    f = make_forecast("library")
    assert isinstance(f, MotionLibraryForecast) and f.library is lib

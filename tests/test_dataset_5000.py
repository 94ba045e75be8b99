"""The shipped 5,000-episode collision-avoidance training set (data/collision_avoidance_5000/, issue 14):
it loads, it keeps the shipped dataset's evaluation split (the same 101 eval episodes: targets,
ghost recordings and offsets), and every added episode is training data."""

from pathlib import Path

import numpy as np

from hybrid_planner.datasets.storage import load_dataset

LARGE = Path(__file__).resolve().parents[1] / "data" / "collision_avoidance_5000"


def test_the_large_set_keeps_the_shipped_split_and_adds_training_episodes():
    small = load_dataset("collision_avoidance")
    large = load_dataset("collision_avoidance", LARGE)
    n = small.arrays["targets"].shape[0]
    assert large.arrays["q"].shape == (5000, 3, 34, 7)
    for key in ("attempt", "targets", "ghost_episode", "ghost_offset", "pick_area", "place_area", "split"):
        np.testing.assert_array_equal(large.arrays[key][:n], small.arrays[key], err_msg=key)
    split = large.arrays["split"]
    assert np.count_nonzero(small.arrays["split"] == 1) == 101  # 1: the eval split, 0: training
    assert np.all(split[n:] == 0)  # every added episode is a training episode
    assert np.all(np.isfinite(large.arrays["q"]))

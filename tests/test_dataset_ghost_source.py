"""A collision-avoidance file without its ghost dataset beside it falls back to the shipped ghost
dataset only when that is the one it was generated against (the recorded hash), else says so."""

import shutil

import numpy as np
import pytest

from hybrid_planner.datasets import load_dataset
from hybrid_planner.datasets.storage import dataset_path
from hybrid_planner.errors import MissingFileError


def test_the_shipped_ghost_is_used_when_it_is_the_one_the_file_was_made_with(tmp_path):
    shutil.copy(dataset_path("collision_avoidance"), tmp_path / "collision_avoidance.npz")
    ds = load_dataset("collision_avoidance", tmp_path)
    assert not (tmp_path / "ghost.npz").exists()
    ghost = ds.ghost_source
    np.testing.assert_array_equal(ghost.arrays["q"], load_dataset("ghost").arrays["q"])


def test_a_foreign_ghost_hash_is_refused_with_the_reason(tmp_path):
    shutil.copy(dataset_path("collision_avoidance"), tmp_path / "collision_avoidance.npz")
    ds = load_dataset("collision_avoidance", tmp_path)
    ds.meta["ghost_dataset_sha256"] = "0" * 64  # as if generated against another ghost dataset
    with pytest.raises(MissingFileError, match="not the one it was generated against"):
        ds.ghost_source

"""hybrid_planner.evaluation.hard: the shipped problems are what the generator makes from their seeds,
each is really blocked for the straight joint path (checked here by brute force over all sphere
pairs, independently of the compiled checker), has >= 2 witness classes, and bad input raises typed errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hybrid_planner.errors import FileFormatError, MissingFileError, OutOfRangeError, UnknownNameError
from hybrid_planner.evaluation import hard


@pytest.fixture(scope="module")
def problems():
    return hard.load_hard_problems("all")


def brute_min_clearance(q: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """(M,) m by the certificate geometry's sphere positions and every pair."""
    from hybrid_planner.refinement.config import RefineConfig
    from hybrid_planner.refinement.scp import get_refiner

    P = get_refiner(RefineConfig()).geometry.positions(q)
    d = np.linalg.norm(P[:, :, None, :3] - obstacles[None, None, :, :3], axis=-1) - P[:, :, None, 3] \
        - obstacles[None, None, :, 3]
    return d.min(axis=(1, 2))


def test_shipped_splits_and_families(problems):
    for split, (first, n) in hard.HARD_SPLITS.items():
        ps = [p for p in problems if p.split == split]
        assert len(ps) == n
        assert [p.seed for p in ps] == list(range(first, first + n))
        assert {p.family for p in ps} == set(hard.HARD_FAMILIES)
    val = {p.seed for p in problems if p.split == "validation"}
    assert not val & {p.seed for p in problems if p.split == "test"}


def test_every_problem_is_blocked_and_its_ends_are_clear(problems):
    for p in problems[::3]:  # a third of them (every family), brute force
        ob = p.obstacles()
        d = brute_min_clearance(hard.straight_path(p.q_start, p.goal_q), ob)
        assert d.min() < 0.0, p.problem_id
        assert d.min() == pytest.approx(p.straight_clearance_m, abs=1e-9)
        assert d[0] >= hard.MARGIN_M and d[-1] >= hard.MARGIN_M
        assert len(p.classes) >= 2 and set(p.classes) <= {"over", "under", "inner", "outer", "through"}
    # the straight goal is what the linear policy (the min-jerk start) proposes
    from hybrid_planner.planner import LinearInterpolationPolicy

    p = problems[0]
    prop = LinearInterpolationPolicy().sample(p.observation().history, 1).joints[0]
    np.testing.assert_allclose(prop[-1], p.goal_q, atol=1e-9)


def test_regenerates_from_seed(problems):
    for split, k in (("validation", 1), ("test", 2)):  # a bar and a gap problem
        fresh = hard.generate_problem(split, k)
        shipped = next(p for p in problems if p.problem_id == f"{split}-{k}")
        a, b = fresh.to_dict(), shipped.to_dict()
        for key in ("q_start", "target", "ghost_q", "goal_q", "straight_clearance_m"):
            np.testing.assert_allclose(a.pop(key), b.pop(key), atol=1e-9, err_msg=key)
        assert a == b
        again = hard.generate_problem(split, k)
        assert json.dumps(again.to_dict()) == json.dumps(fresh.to_dict())


def test_crossing_classes_on_a_box():
    wall = np.array([[0.4, 0.0, 0.1, 0.1], [0.4, 0.0, 0.5, 0.05]])  # two spheres with a gap between
    assert hard.point_class(0.4, 0.7, wall) == "over"
    assert hard.point_class(0.4, 0.3, wall) == "through"
    assert hard.point_class(0.1, 0.1, wall) == "inner"
    assert hard.point_class(0.7, 0.1, wall) == "outer"
    assert hard.point_class(0.4, 0.1, np.array([[0.4, 0.0, 0.5, 0.1]])) == "under"
    assert hard.point_class(0.4, 0.1, np.array([[0.4, 0.5, 0.5, 0.1]])) is None  # nothing in the slab


def test_observation_and_obstacles(problems):
    p = next(p for p in problems if p.family == "gap")
    obs = p.observation()
    assert obs.t == 0 and obs.other_plan.shape[0] == 35
    np.testing.assert_allclose(obs.ghost_spheres[0], p.obstacles()[:61], atol=1e-12)
    assert p.obstacles().shape == (61 + hard.bar_spheres().shape[0], 4)
    assert next(q for q in problems if q.family == "ghost").static_spheres().shape == (0, 4)


def test_typed_errors(tmp_path):
    with pytest.raises(UnknownNameError):
        hard.load_hard_problems("train")
    with pytest.raises(UnknownNameError):
        hard.generate_problem("nope", 0)
    with pytest.raises(OutOfRangeError):
        hard.generate_problem("test", 10_000)
    with pytest.raises(MissingFileError):
        hard.load_hard_problems("test", path=tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(FileFormatError):
        hard.load_hard_problems("test", path=bad)
    bad.write_text(json.dumps({"format": "other", "problems": []}))
    with pytest.raises(FileFormatError):
        hard.load_hard_problems("test", path=bad)
    good = json.loads(hard.HARD_DATA_PATH.read_text())
    good["problems"][0]["q_start"] = [0.0, 1.0]
    bad.write_text(json.dumps(good))
    with pytest.raises(FileFormatError):
        hard.load_hard_problems("test", path=bad)

"""The evaluation protocol (issue 13, item 6): the validation / test halves of the eval split, the
fresh episode sets (unseen seeds, fresh ghost recordings, cached), and their selection by name."""

import hashlib
import re
from pathlib import Path

import numpy as np
import pytest

from hybrid_planner.datasets.storage import load_dataset
from hybrid_planner.errors import InputError, OutOfRangeError
from hybrid_planner.evaluation import EvalConfig, load_episode_set, validation_test_split
from hybrid_planner.evaluation.episodes import (EPISODE_SETS, FRESH_SETS, SPLIT_RULE, UnknownEpisodeSetError,
                                                fresh_episodes)

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def dataset():
    return load_dataset("collision_avoidance")


@pytest.fixture(scope="module")
def fresh_pair(tmp_path_factory):
    """One episode of each fresh set, generated into a new cache folder."""
    cache = tmp_path_factory.mktemp("episode_cache")
    return cache, {name: fresh_episodes(name, 1, cache_dir=cache) for name in FRESH_SETS}


def test_the_validation_and_test_halves_are_disjoint_and_cover_the_eval_split(dataset):
    ids = np.asarray(dataset.split("eval"))
    assert len(ids) == 101
    val, test = validation_test_split(ids)
    assert len(val) == 50 and len(test) == 51
    assert not set(val) & set(test) and sorted(set(val) | set(test)) == list(range(101))
    # the documented rule, written out independently: sort by the hex digest, first half validation
    digest = {int(e): hashlib.sha256(f"hybrid_planner/eval-split/v1:{int(e)}".encode()).hexdigest() for e in ids}
    by_key = sorted(ids.tolist(), key=digest.get)
    assert SPLIT_RULE == "hybrid_planner/eval-split/v1"
    assert set(ids[val].tolist()) == set(by_key[:50]) and set(ids[test].tolist()) == set(by_key[50:])
    # frozen: the halves never change silently
    assert hashlib.sha256(str(sorted(ids[val].tolist())).encode()).hexdigest()[:12] == _VALIDATION_IDS_SHA
    # the rule depends on the ids, not their order
    perm = np.random.default_rng(0).permutation(len(ids))
    v2, _ = validation_test_split(ids[perm])
    assert set(ids[perm][v2].tolist()) == set(ids[val].tolist())
    # the named sets: the same episodes, in eval order
    for name, pos in (("validation", val), ("test", test), ("eval", np.arange(101))):
        eps, desc = load_episode_set(name, config=EvalConfig(), dataset=dataset)
        assert [e.episode_id for e in eps] == ids[pos].tolist()
        assert "eval split" in desc and str(len(pos)) in desc
    eps, _ = load_episode_set("test", 3, dataset=dataset)
    assert [e.episode_id for e in eps] == ids[test[:3]].tolist()


_VALIDATION_IDS_SHA = "b0bfeba43ab2"  # of the 50 validation ids (docs/evaluation.md lists them)


def test_unknown_or_bad_set_requests_say_what_is_allowed(dataset):
    with pytest.raises(UnknownEpisodeSetError) as err:
        load_episode_set("holdout")
    assert isinstance(err.value, InputError)
    assert all(n in str(err.value) for n in EPISODE_SETS) and "name" in str(err.value)
    with pytest.raises(OutOfRangeError, match="n"):
        load_episode_set("validation", 60, dataset=dataset)
    with pytest.raises(InputError, match="n"):
        load_episode_set("test", 0, dataset=dataset)
    with pytest.raises(OutOfRangeError, match="config.ghost_placement"):
        load_episode_set("fresh_rotate180", 1, EvalConfig(ghost_placement="mirror_x"))


def test_fresh_sets_are_deterministic_for_their_seed_and_cached(fresh_pair, tmp_path):
    cache, first = fresh_pair
    for name, eps in first.items():
        spec = FRESH_SETS[name]
        files = list((Path(cache)).glob(f"{name}_seed{spec.seed}_n1_*.npz"))
        assert len(files) == 1
        # generated again from scratch elsewhere: the same episode
        again = fresh_episodes(name, 1, cache_dir=tmp_path / name, use_cache=False)
        # loaded from the cache: the same episode
        cached, desc = load_episode_set(name, 1, cache_dir=cache)
        assert str(spec.seed) in desc and spec.placement in desc
        for other in (again, cached):
            a, b = eps[0], other[0]
            assert a.placement == b.placement == spec.placement and a.source == b.source == "synthetic"
            for k in ("q_start", "targets", "ghost_q", "ghost_spheres", "reference_q"):
                np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
            assert a.ghost_offset == b.ghost_offset and a.episode_id == b.episode_id == 0
    # the two sets are different episodes
    assert not np.allclose(first["fresh"][0].ghost_q, first["fresh_rotate180"][0].ghost_q)


def test_fresh_ghost_recordings_are_not_in_the_shipped_ghost_dataset(fresh_pair, dataset):
    from hybrid_planner.robot import HOME_Q

    ghost = dataset.ghost_source
    D = ghost.arrays["q"].astype(np.float64).reshape(-1, 7)
    d2 = np.einsum("ij,ij->i", D, D)
    for name, eps in fresh_pair[1].items():
        P = eps[0].ghost_q.reshape(-1, 7)
        P = P[np.abs(P - np.array(HOME_Q)).max(axis=1) > 1e-3]  # every recording starts at home
        assert len(P) > 50
        near = np.full(len(P), np.inf)
        for lo in range(0, len(D), 50_000):
            chunk = D[lo:lo + 50_000]
            dist2 = d2[lo:lo + 50_000][None] + np.einsum("ij,ij->i", P, P)[:, None] - 2 * P @ chunk.T
            near = np.minimum(near, dist2.min(axis=1))
        # no configuration of the fresh ghost appears in any recorded ghost episode
        assert np.sqrt(np.maximum(near, 0)).min() > 1e-4, name


def test_the_rotated_fresh_set_places_its_ghost_by_rotate_180(fresh_pair):
    from hybrid_planner.robot.mesh_distance import apply_placement_spheres
    from hybrid_planner.robot import load_panda
    from hybrid_planner.robot.spheres import load_sphere_model
    from hybrid_planner.robot.sphere_kinematics import sphere_positions

    ep = fresh_pair[1]["fresh_rotate180"][0]
    assert ep.placement == "rotate_180" and ep.x_offset == 1.0
    want = apply_placement_spheres(sphere_positions(load_panda(), load_sphere_model("panda"), ep.ghost_q[1]),
                                   "rotate_180", 1.0)
    np.testing.assert_allclose(ep.ghost_spheres[1], want, atol=1e-9)
    # its expert plan avoids that ghost
    from hybrid_planner.robot.collision import min_clearance

    own = sphere_positions(load_panda(), load_sphere_model("panda"), ep.reference_q[1])
    assert np.min(min_clearance(own, ep.ghost_spheres[1])) > 0


def test_fresh_seeds_are_used_nowhere_else():
    seeds = {s.seed for s in FRESH_SETS.values()}
    assert len(seeds) == len(FRESH_SETS)
    text = "\n".join(p.read_text(errors="ignore") for d in ("tests", "benchmarks", "examples", "scripts")
                     for p in (ROOT / d).rglob("*") if p.is_file() and p.suffix in (".py", ".sh")
                     and p.name != "test_eval_protocol.py")
    used = {int(v) for v in re.findall(r"seed\w*\s*[=:]\s*(\d+)", text)}
    assert used and not seeds & used


def test_the_cli_picks_an_episode_set_by_name(dataset, tmp_path):
    import json

    from hybrid_planner.cli import main

    rc = main(["eval", "--model", "expert", "--episodes", "validation", "--n", "1", "--no-mesh",
               "--out", str(tmp_path), "--json", str(tmp_path / "row.json")])
    assert rc == 0
    meta = json.loads((tmp_path / "expert.json").read_text())
    val, _ = validation_test_split(np.asarray(dataset.split("eval")))
    assert meta["episode_ids"] == [int(dataset.split("eval")[val[0]])] and "validation half" in meta["source"]
    row = json.loads((tmp_path / "row.json").read_text())
    assert row["success_rate_substep"] == 1.0 and row["collisions_mesh_substep"] is None
    with pytest.raises(SystemExit):
        main(["eval", "--episodes", "holdout"])

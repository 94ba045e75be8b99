"""Dataset generation (a few episodes), resume, storage, wide tables, export, histories, bad input."""

import dataclasses
import json

import numpy as np
import pytest

from hybrid_planner.robot.collision import min_clearance
from hybrid_planner.columns import COLLISION_AVOIDANCE_TABLE, GHOST_TABLE
from hybrid_planner.datasets import load_dataset
from hybrid_planner.datasets.generate import (GenerationConfig, GenerationError, assemble, default_config, generate,
                                              load_chunks)
from hybrid_planner.datasets.verify import verify_dataset
from hybrid_planner.errors import InputError, OutOfRangeError
from hybrid_planner.robot.limits import FINGER_OPENING, STEPS_PER_PHASE
from hybrid_planner.robot.mesh_distance import apply_placement_spheres
from hybrid_planner.observation import OBS_LAYOUT
from hybrid_planner.robot.pose import pose_error
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.scenes import Area, ghost_step_index
from hybrid_planner.robot.sphere_kinematics import sphere_positions

T = STEPS_PER_PHASE


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    """A ghost dataset of 3 episodes and a collision-avoidance dataset of 3 (1 eval) against it."""
    root = tmp_path_factory.mktemp("ds")
    generate(default_config("ghost", 3, chunk_size=2), root / "work", workers=1, out_dir=root, progress=False)
    generate(default_config("collision_avoidance", 3, chunk_size=2, n_eval=1, ghost_dir=str(root)),
             root / "work", workers=1, out_dir=root, progress=False)
    return root


def test_ghost_dataset_wide_table(data_dir):
    ds = load_dataset("ghost", data_dir)
    robot = load_panda()
    assert ds.episodes == 3 and ds.arrays["q"].dtype == np.float32
    W = ds.wide_table()
    L = GHOST_TABLE
    assert W.shape == (3 * 3 * T, 282) == (3 * 102, L.n_columns)
    np.testing.assert_array_equal(W[:102, L.index("step")], np.arange(102))
    np.testing.assert_array_equal(W[:, L.index("episode")], np.repeat(np.arange(3), 102))
    np.testing.assert_array_equal(W[:102, L.index("phase")], np.repeat([1, 2, 3], T))
    q = W[:, L["joints"]]
    np.testing.assert_allclose(q[:, 7:], FINGER_OPENING)
    np.testing.assert_allclose(W[:, L["ee_pose"]], robot.ee_pose(q[:, :7]), atol=1e-9)
    np.testing.assert_allclose(W[:, L["panda_spheres"]].reshape(-1, 61, 4),
                               sphere_positions(robot, ds.sphere_model, q[:, :7]), atol=1e-9)
    np.testing.assert_allclose(W[:, L["static_sphere"]], np.repeat(ds.arrays["static_sphere"], 102, axis=0))
    # every episode starts at home, phases join at rest, each phase ends on its target
    qq = ds.q
    np.testing.assert_allclose(qq[:, 0, 0], np.broadcast_to(HOME_Q, (3, 7)), atol=1e-6)
    np.testing.assert_allclose(qq[:, 1:, 0], qq[:, :-1, -1], atol=1e-6)
    pe, ae = pose_error(robot.ee_pose(qq[:, :, -1].reshape(-1, 7)), ds.arrays["targets"].reshape(-1, 7))
    assert pe.max() <= 1e-3 and np.rad2deg(ae.max()) <= 0.1
    # targets: pick in the pick area, place in the place area, retract = home pose
    pick, place = ds.arrays["pick_area"][0], ds.arrays["place_area"][0]
    tg = ds.arrays["targets"]
    assert np.all((tg[:, 0, 0] >= pick[0]) & (tg[:, 0, 0] <= pick[1]) & (tg[:, 0, 1] >= pick[2]) & (tg[:, 0, 1] <= pick[3]))
    assert np.all((tg[:, 1, 0] >= place[0]) & (tg[:, 1, 0] <= place[1]) & (tg[:, 1, 1] >= place[2]) & (tg[:, 1, 1] <= place[3]))
    np.testing.assert_allclose(tg[:, 2], np.broadcast_to(robot.ee_pose(HOME_Q), (3, 7)), atol=1e-9)


def test_ghost_dataset_is_clear_of_static_obstacles(data_dir):
    ds = load_dataset("ghost", data_dir)
    robot = load_panda()
    for ep in range(ds.episodes):
        obs = ds.static_obstacles(ep)
        S = sphere_positions(robot, ds.sphere_model, ds.q[ep].reshape(-1, 7))
        assert min_clearance(S, obs[None]).min() >= 0.0


def test_collision_avoidance_dataset(data_dir):
    ds = load_dataset("collision_avoidance", data_dir)
    ghost = load_dataset("ghost", data_dir)
    robot = load_panda()
    assert ds.episodes == 3
    assert len(ds.split("train")) == 2 and len(ds.split("eval")) == 1
    assert set(ds.split("train")) | set(ds.split("eval")) == {0, 1, 2}
    W = ds.wide_table()
    L = COLLISION_AVOIDANCE_TABLE
    assert W.shape == (306, 522)
    np.testing.assert_array_equal(W[:102, L.index("step")], np.tile(np.arange(T), 3))
    for ep in range(ds.episodes):
        g, off = int(ds.arrays["ghost_episode"][ep]), int(ds.arrays["ghost_offset"][ep])
        gq = ghost.q[g].reshape(-1, 7)
        rec = sphere_positions(robot, ghost.sphere_model, gq)
        expected = apply_placement_spheres(rec, "mirror_x")[ghost_step_index(np.arange(102), off)]
        rows = W[ep * 102:(ep + 1) * 102]
        np.testing.assert_allclose(rows[:, L["ghost_spheres"]].reshape(102, 61, 4), expected, atol=1e-9)
        # mirror_x: (1 - x, y, z)
        np.testing.assert_allclose(expected[..., 0], 1.0 - rec[ghost_step_index(np.arange(102), off)][..., 0])
        # kept phases are collision-free against the moving ghost at every step
        ours = rows[:, L["panda_spheres"]].reshape(102, 61, 4)
        assert min_clearance(ours, expected).min() >= 0.0
        p = ds.phase(ep, 1)
        assert p.q.shape == (T, 7) and p.target.shape == (7,) and p.ghost_spheres.shape == (T, 61, 4)
        np.testing.assert_allclose(p.ghost_spheres, expected[T:2 * T])


def test_history(data_dir):
    ds = load_dataset("collision_avoidance", data_dir)
    p = ds.phase(0, 2)
    h = ds.history(0, 2, 5)
    assert h.shape == (T, 509)
    np.testing.assert_allclose(h[:6, OBS_LAYOUT["joints"]], p.q[:6])
    np.testing.assert_allclose(h[:, OBS_LAYOUT["target"]], np.broadcast_to(p.target, (T, 7)))
    np.testing.assert_allclose(h[:6, OBS_LAYOUT["ghost_spheres"]].reshape(6, 61, 4), p.ghost_spheres[:6])
    rest = np.delete(h[6:], np.r_[OBS_LAYOUT["target"]], axis=1)
    assert not np.any(rest)
    H = ds.histories(0, 2)
    np.testing.assert_allclose(H[5], h)
    with pytest.raises(OutOfRangeError):
        ds.history(0, 2, 34)
    with pytest.raises(OutOfRangeError):
        ds.phase(3, 0)
    with pytest.raises(OutOfRangeError):
        ds.phase(0, 3)


def test_export_round_trip(data_dir, tmp_path):
    pd = pytest.importorskip("pandas")
    ds = load_dataset("ghost", data_dir)
    W = ds.wide_table([1])
    csv = ds.to_csv(tmp_path / "g.csv", [1])
    back = pd.read_csv(csv).to_numpy()
    np.testing.assert_allclose(back, W, rtol=1e-8, atol=1e-9)
    pytest.importorskip("pyarrow")
    pq = ds.to_parquet(tmp_path / "g.parquet", [1])
    df = pd.read_parquet(pq)
    assert list(df.columns[:2]) == ["episode", "step"] and df.shape == (102, 282)
    np.testing.assert_allclose(df.to_numpy(dtype=float), W)


def test_resume_loses_and_duplicates_nothing(data_dir, tmp_path):
    """Regenerating with a chunk deleted (an interrupted run) and asking for more episodes reproduces the
    same episodes bit for bit and appends new ones."""
    cfg2 = default_config("ghost", 2, chunk_size=1)
    work = tmp_path / "w"
    generate(cfg2, work, workers=1, out_dir=tmp_path, progress=False)
    first = load_dataset("ghost", tmp_path).arrays["q"].copy()
    (work / "ghost" / "chunk_00001.npz").unlink()  # lost in an interruption
    generate(default_config("ghost", 3, chunk_size=1), work, workers=1, out_dir=tmp_path, progress=False)
    again = load_dataset("ghost", tmp_path)
    np.testing.assert_array_equal(again.arrays["q"][:2], first)
    att = again.arrays["attempt"]
    assert len(set(att.tolist())) == len(att) == 3 and np.all(np.diff(att) > 0)
    # the same attempts as the module fixture's (chunk size 2): outcomes depend on the attempt only
    np.testing.assert_array_equal(again.arrays["q"], load_dataset("ghost", data_dir).arrays["q"])
    # a different configuration in the same work folder is refused
    with pytest.raises(InputError):
        _resume_other(work, tmp_path)


def _resume_other(work, out):
    cfg = default_config("ghost", 3, chunk_size=1)
    cfg = dataclasses.replace(cfg, bar_sphere_radius=0.05)
    generate(cfg, work, workers=1, out_dir=out, progress=False)


def test_failed_plans_are_logged_and_resampled(tmp_path, monkeypatch):
    import hybrid_planner.datasets.generate as G

    real = G.plan_phase
    calls = {"n": 0}

    def flaky(*a, **k):
        calls["n"] += 1
        r = real(*a, **k)
        if calls["n"] == 2:  # the first place attempt fails
            return dataclasses.replace(r, success=False, status="solver_failed", message="injected")
        return r

    monkeypatch.setattr(G, "plan_phase", flaky)
    cfg = default_config("ghost", 1, chunk_size=1)
    generate(cfg, tmp_path / "w", workers=1, out_dir=tmp_path, progress=False)
    arrays, logs = load_chunks(cfg, tmp_path / "w")
    phases = logs[0]["phases"]
    assert [(p["phase"], p["kept"]) for p in phases] == [(0, True), (1, False), (1, True), (2, True)]
    assert phases[1]["plan"]["status"] == "solver_failed"
    assert arrays["q"].shape == (1, 3, T, 7)
    ds = load_dataset("ghost", tmp_path)
    assert ds.meta["stats"]["phase_rejected_fraction"] == pytest.approx(0.25)


def test_verify_reports(data_dir):
    r = verify_dataset(load_dataset("collision_avoidance", data_dir), mesh_check=True, max_mesh_episodes=1)
    assert r["episodes"] == 3 and r["goal_error"]["within_1mm_0.1deg"]
    assert r["limits"]["curobo"]["within"] and r["limits"]["datasheet"]["within"]
    assert r["clearance_m"]["phases_below_0"] == 0
    assert r["mesh_check"]["phases_checked"] == 3
    json.dumps(r)


def test_bad_input():
    for kw in ({"n_episodes": 0}, {"n_episodes": -3}, {"n_episodes": 2.5}):
        with pytest.raises(OutOfRangeError):
            GenerationConfig(name="ghost", **kw)
    with pytest.raises(InputError):
        GenerationConfig(name="nope", n_episodes=1)
    with pytest.raises(InputError):
        Area(0.6, 0.4, 0.0, 0.1, 0.15)  # x_min > x_max
    with pytest.raises(OutOfRangeError):
        GenerationConfig(name="collision_avoidance", n_episodes=5, n_eval=5)
    cfg = default_config("ghost", 2)
    far = dataclasses.replace(cfg.scene, pick_area=Area(1.8, 2.0, 0.0, 0.2, 0.15))
    with pytest.raises(OutOfRangeError, match="pick_area"):
        generate(default_config("ghost", 2, scene=far), "/nonexistent-should-not-be-created", progress=False)
    with pytest.raises(OutOfRangeError):
        generate(cfg, "/tmp/unused", workers=0, progress=False)
    with pytest.raises(InputError):
        load_dataset("ghost", "/nonexistent")


def test_unplannable_scene_stops_with_a_clear_error(tmp_path):
    """Targets within reach but always in collision (a sphere over the pick area) never loop forever."""
    from hybrid_planner.scenes import SphereObstacle

    cfg = default_config("ghost", 1)
    a = cfg.scene.pick_area
    blocker = SphereObstacle(float(a.center[0]), float(a.center[1]), a.z, 0.35)
    scene = dataclasses.replace(cfg.scene, static_obstacles=cfg.scene.static_obstacles + (blocker,))
    bad = default_config("ghost", 1, scene=scene, max_phase_attempts=1, chunk_size=5, max_attempts_factor=1)
    with pytest.raises(GenerationError):
        generate(bad, tmp_path, workers=1, progress=False, assemble_output=False)


def test_two_workers_give_the_same_episodes(data_dir, tmp_path):
    generate(default_config("ghost", 3, chunk_size=1), tmp_path / "w", workers=2, out_dir=tmp_path, progress=False)
    np.testing.assert_array_equal(load_dataset("ghost", tmp_path).arrays["q"],
                                  load_dataset("ghost", data_dir).arrays["q"])


def test_cli(data_dir, tmp_path, capsys):
    from hybrid_planner.cli import main

    with pytest.raises(SystemExit) as ei:  # argparse's usage error, before any work
        main(["data", "generate", "--dataset", "ghost", "--episodes", "0", "--out-dir", str(tmp_path)])
    assert ei.value.code == 2 and "--episodes" in capsys.readouterr().err
    assert main(["data", "verify", "--out-dir", str(data_dir), "--json", str(tmp_path / "v.json"),
                 "--mesh-episodes", "1"]) == 0
    report = json.loads((tmp_path / "v.json").read_text())
    assert report["episodes"] == {"ghost": 3, "collision_avoidance": 3}
    assert set(report["rejected_fraction_per_mode"]) == {"static_initial", "time_indexed"}
    assert 0.0 <= report["naive_collision_rate"] <= 1.0
    assert "ghost" in report["throughput"]
    out = tmp_path / "g.csv"
    assert main(["data", "export", "--dataset", "ghost", "--format", "csv", "--out", str(out),
                 "--out-dir", str(data_dir), "--episodes", "1"]) == 0
    assert out.read_text().count("\n") == 103


def test_a_larger_dataset_keeps_the_smaller_ones_evaluation_split(data_dir):
    """``split_from``: growing the collision-avoidance set (same seed, same work folder) keeps the first
    episodes and their evaluation split bit for bit; every added episode is training."""
    small = load_dataset("collision_avoidance", data_dir)
    out = data_dir / "grown"
    cfg = default_config("collision_avoidance", 5, chunk_size=2, n_eval=1, split_from=3, ghost_dir=str(data_dir))
    generate(cfg, data_dir / "work", workers=1, out_dir=out, progress=False)
    big = load_dataset("collision_avoidance", out)
    np.testing.assert_array_equal(big.arrays["q"][:3], small.arrays["q"])
    np.testing.assert_array_equal(big.arrays["split"][:3], small.arrays["split"])
    assert big.arrays["split"][3:].tolist() == [0, 0] and int(big.arrays["split"].sum()) == 1
    with pytest.raises(OutOfRangeError, match="split_from"):
        default_config("collision_avoidance", 5, n_eval=1, split_from=6)
    with pytest.raises(OutOfRangeError, match="split_from"):
        default_config("collision_avoidance", 5, n_eval=3, split_from=3)
    with pytest.raises(InputError, match="split_from"):
        default_config("ghost", 5, split_from=3)

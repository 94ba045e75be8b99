"""Diffusion policies end to end on tiny models and synthetic phases: shapes, over-fitting,
determinism, checkpoint round trips, resume, bad input, the registry and the size presets."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("diffusers")

from hybrid_planner.errors import NonFiniteError, OutOfRangeError, ShapeError, UnknownNameError
from hybrid_planner.policies import MODEL_NAMES, CheckpointNotShippedError, load_policy, preset, shipped_models
from hybrid_planner.policies.config import EncoderConfig, PolicyConfig, TransformerConfig, UNetConfig

torch.set_num_threads(1)


def tiny(name, **train):
    cfg = preset(name, "cpu-small")
    tr = dict(epochs=2, batch_size=64, warmup_steps=2, eval_every=1, eval_phases=4, eval_steps=2, num_threads=1,
              max_minutes=0.0)
    tr.update(train)
    return cfg.replace(encoder=EncoderConfig(row_hidden=32, row_dim=8, cond_dim=32, step_embed_dim=8),
                       unet=UNetConfig(down_dims=(16, 32), n_groups=4, step_embed_dim=16),
                       transformer=TransformerConfig(n_layer=1, n_head=2, n_emb=32),
                       train=cfg.train.replace(**tr), size="custom")


@pytest.fixture(scope="module")
def phases():
    from hybrid_planner.policies.data import synthetic_phases

    return synthetic_phases(6, seed=0), synthetic_phases(3, seed=1)


def make_policy(name, phases):
    from hybrid_planner.policies.diffusion import DiffusionModel
    from hybrid_planner.policies.policy import DiffusionPolicy
    from hybrid_planner.policies.train import fit_normalizers

    torch.manual_seed(0)
    cfg = tiny(name)
    return DiffusionPolicy(DiffusionModel(cfg, *fit_normalizers(phases[0], cfg.space, cfg.rotation)))


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_shapes_single_and_batched(name, phases):
    pol = make_policy(name, phases)
    h = phases[1].history(0, 5)
    a = pol.sample_actions(h, n=3, generator=torch.Generator().manual_seed(0))
    assert a.shape == (3, 34, 7) and np.all(np.isfinite(a))
    hb = np.stack([phases[1].history(0, 0), phases[1].history(1, 20)])
    ab = pol.sample_actions(hb, n=2, generator=torch.Generator().manual_seed(0))
    assert ab.shape == (2, 2, 34, 7)
    if name.startswith("cartesian"):
        np.testing.assert_allclose(np.linalg.norm(ab[..., 3:], axis=-1), 1.0, atol=1e-9)
        assert np.all(ab[..., 3] >= 0)
    # the network itself: (B, 34, 7) noise for (B, 34, 7) samples
    m = pol.model
    obs = m.normalize_history(torch.tensor(hb), torch.tensor([0, 20]))
    eps = m.net(torch.randn(2, 34, 7), torch.tensor([3, 97]), m.net.encode(obs, torch.tensor([0, 20])))
    assert eps.shape == (2, 34, 7)


def test_sampling_is_deterministic_for_a_fixed_generator(phases):
    pol = make_policy("joint-transformer", phases)
    h = phases[1].history(2, 8)
    a = pol.sample_actions(h, n=4, generator=torch.Generator().manual_seed(7))
    b = pol.sample_actions(h, n=4, generator=torch.Generator().manual_seed(7))
    c = pol.sample_actions(h, n=4, generator=torch.Generator().manual_seed(8))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert not np.allclose(a[0], a[1])  # n proposals draw different noise


def test_joint_proposals_carry_fk_poses(phases):
    from hybrid_planner.robot import load_panda

    pol = make_policy("joint-unet", phases)
    p = pol.sample(phases[1].history(0, 3), n=2, generator=pol.make_generator(0))
    assert p.joints.shape == p.poses.shape == (2, 34, 7) and p.t == 3 and p.ik_success.all()
    np.testing.assert_allclose(p.poses[1, 10], load_panda().ee_pose(p.joints[1, 10], check_limits=False), atol=1e-12)


def test_cartesian_proposals_become_joints_by_warm_started_ik(phases):
    from hybrid_planner.robot.ik import IKConfig
    from hybrid_planner.policies.policy import DiffusionPolicy

    pol = make_policy("cartesian-transformer", phases)
    pol = DiffusionPolicy(pol.model, ik_kwargs={"config": IKConfig(max_restarts=0, max_iterations=40)})
    ps = phases[1]
    t = 30
    p = pol.sample(ps.history(0, t), n=1, generator=pol.make_generator(0))
    assert p.joints.shape == (1, 34, 7) and p.poses.shape == (1, 34, 7)
    np.testing.assert_array_equal(p.joints[0, : t + 1], ps.q[0, : t + 1])  # the executed past is kept
    assert np.all(np.isfinite(p.joints)) and p.ik_success.shape == (1, 34)
    # IK on a reachable path: feed the ground-truth poses, expect the ground-truth joints back
    res = pol._ik(ps.ee_pose[0, t + 1:], ps.q[0, t], seed=0)
    assert res.all_success
    np.testing.assert_allclose(res.q, ps.q[0, t + 1:], atol=2e-3)


def test_bad_observations_raise_clear_errors(phases):
    pol = make_policy("joint-transformer", phases)
    h = phases[1].history(0, 5)
    with pytest.raises(ShapeError, match="history"):
        pol.sample(h[:, :500])
    with pytest.raises(ShapeError, match="history"):
        pol.sample(h[None, None])
    bad = h.copy()
    bad[3, 40] = np.nan
    with pytest.raises(NonFiniteError, match="history"):
        pol.sample(bad)
    with pytest.raises(ShapeError, match="row 0"):
        pol.sample(np.zeros((34, 509)))
    with pytest.raises(OutOfRangeError, match="n"):
        pol.sample(h, n=0)
    with pytest.raises(OutOfRangeError, match="generator"):
        pol.sample(h, generator=np.random.default_rng(0))


def test_checkpoint_round_trip_gives_identical_outputs(phases, tmp_path):
    from hybrid_planner.policies.checkpoint import load_model

    pol = make_policy("cartesian-unet", phases)
    pol.save(tmp_path / "m", training={"note": "test"})
    meta = json.loads((tmp_path / "m" / "config.json").read_text())
    assert meta["name"] == "cartesian-unet" and meta["training"] == {"note": "test"}
    assert len(meta["normalizer"]["obs"]["min"]) == 509 and meta["n_parameters"] == pol.n_parameters
    back = load_policy("cartesian-unet", path=tmp_path / "m")
    h = phases[1].history(1, 12)
    a = pol.sample_actions(h, n=2, generator=torch.Generator().manual_seed(3))
    b = back.sample_actions(h, n=2, generator=torch.Generator().manual_seed(3))
    np.testing.assert_array_equal(a, b)
    # a corrupted weights file is refused
    w = tmp_path / "m" / "model.safetensors"
    blob = bytearray(w.read_bytes())
    blob[-1] ^= 0xFF
    w.write_bytes(bytes(blob))
    with pytest.raises(Exception, match="sha256"):
        load_model(tmp_path / "m")


def test_loss_falls_tenfold_when_overfitting_a_tiny_set(phases):
    from hybrid_planner.policies.data import PhaseBatcher
    from hybrid_planner.policies.diffusion import DiffusionModel
    from hybrid_planner.policies.train import _tensors, fit_normalizers

    one = phases[0].subset([0])
    torch.manual_seed(0)
    cfg = tiny("joint-transformer")
    model = DiffusionModel(cfg, *fit_normalizers(one, "joint"))
    rows, act = _tensors(one, model, "cpu")
    b = PhaseBatcher(rows, act, 34)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3, weight_decay=0.0)
    gen = torch.Generator().manual_seed(0)
    steps = torch.arange(136) % 34
    fixed = b.batch(torch.zeros(136, dtype=torch.long), steps)

    def eval_loss():
        model.eval()
        with torch.no_grad():
            return float(model.loss(*fixed, torch.Generator().manual_seed(123)))

    first = eval_loss()
    model.train()
    for step in range(300):
        loss = model.loss(*b.batch(torch.zeros(68, dtype=torch.long), steps[:68]), gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
    last = eval_loss()
    assert last < first / 10, (first, last)


def test_training_resumes_to_the_same_weights(phases, tmp_path):
    from hybrid_planner.policies.checkpoint import load_model
    from hybrid_planner.policies.train import train

    cfg = tiny("joint-transformer", epochs=2, eval_every=1)
    full = train(cfg, phases[0], phases[1], tmp_path / "a", progress=False, log=lambda *a: None)
    part = train(cfg, phases[0], phases[1], tmp_path / "b", progress=False, log=lambda *a: None, stop_after_epochs=1)
    assert part.status == "stopped" and part.epochs_done == 1
    rest = train(cfg, phases[0], phases[1], tmp_path / "b", progress=False, log=lambda *a: None)
    assert rest.resumed_from_epoch == 1 and rest.epochs_done == 2 and rest.steps == full.steps
    ma, meta = load_model(tmp_path / "a")
    mb, _ = load_model(tmp_path / "b")
    for (ka, va), (kb, vb) in zip(ma.net.state_dict().items(), mb.net.state_dict().items()):
        torch.testing.assert_close(va, vb, rtol=0, atol=0, msg=ka)
    hist = json.loads((tmp_path / "b" / "history.json").read_text())
    assert [e["epoch"] for e in hist["epochs"]] == [1, 2] and len(hist["evals"]) == 2
    ev = hist["evals"][-1]
    assert {"final_pos_cm_median", "final_ang_deg_median", "traj_rmse_mean"} <= set(ev)
    assert meta["training"]["epochs"] == 2 and (tmp_path / "a" / "loss.png").is_file()
    # a different config in the same folder is refused, not silently mixed
    with pytest.raises(Exception, match="different config"):
        train(tiny("joint-transformer", lr=5e-3), phases[0], None, tmp_path / "b", progress=False, log=lambda *a: None)


def test_registry_names_and_missing_checkpoints():
    with pytest.raises(UnknownNameError, match="joint-transformer"):
        load_policy("joint-lstm")
    for name in set(MODEL_NAMES) - set(shipped_models()):
        with pytest.raises(CheckpointNotShippedError, match="hybrid-planner train"):
            load_policy(name)


def test_configs_validate_and_round_trip():
    for name in MODEL_NAMES:
        for size in ("cpu-small", "thesis"):
            cfg = preset(name, size)
            assert PolicyConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(OutOfRangeError, match="n_head"):
        TransformerConfig(n_emb=64, n_head=5)
    with pytest.raises(OutOfRangeError, match="kernel_size"):
        UNetConfig(kernel_size=4)
    with pytest.raises(UnknownNameError, match="space"):
        PolicyConfig(space="task")
    with pytest.raises(UnknownNameError, match="size"):
        preset("joint-unet", "huge")
    with pytest.raises(UnknownNameError, match="unknown fields"):
        PolicyConfig.from_dict({"spaces": "joint"})


def test_preset_sizes():
    from hybrid_planner.policies.networks import build_network

    counts = {}
    for name in ("joint-unet", "joint-transformer"):
        for size in ("cpu-small", "thesis"):
            with torch.device("meta"):
                counts[name, size] = sum(p.numel() for p in build_network(preset(name, size)).parameters())
    assert counts["joint-transformer", "thesis"] == pytest.approx(119e6, rel=0.02)
    assert counts["joint-unet", "thesis"] == pytest.approx(472e6, rel=0.02)
    assert counts["joint-transformer", "cpu-small"] * 4 < 4e6 and counts["joint-unet", "cpu-small"] * 4 < 10e6


def test_golden_outputs_of_the_shipped_default():
    from pathlib import Path

    # both are shipped: a packaging regression that drops either must fail here, not skip
    assert "joint-transformer" in shipped_models()
    golden = Path(__file__).parent / "data" / "golden_joint_transformer.json"
    assert golden.is_file(), "tests/data/golden_joint_transformer.json (benchmarks/bench_policy.py --write-golden)"
    g = json.loads(golden.read_text())
    pol = load_policy("joint-transformer")
    out = pol.sample_actions(np.asarray(g["history"]), n=2, generator=torch.Generator().manual_seed(g["seed"]))
    np.testing.assert_allclose(out, np.asarray(g["actions"]), atol=1e-4)


def test_train_and_policy_eval_commands(tmp_path, capsys):
    from hybrid_planner.cli import main

    out = tmp_path / "run"
    assert main(["train", "--model", "joint-transformer", "--synthetic", "8", "--epochs", "1", "--batch-size", "128",
                 "--eval-phases", "2", "--threads", "1", "--no-progress", "--out", str(out)]) == 0
    assert (out / "model.safetensors").is_file() and (out / "config.json").is_file()
    assert main(["policy-eval", "--path", str(out), "--synthetic", "8", "--max-phases", "1", "--n", "1",
                 "--steps", "0", "--threads", "1", "--json", str(tmp_path / "m.json")]) == 0
    m = json.loads((tmp_path / "m.json").read_text())[0]
    assert m["model"] == "joint-transformer" and m["overall"]["proposals"] == 1
    assert 0.0 <= m["overall"]["ghost_hit_fraction"] <= 1.0
    with pytest.raises(SystemExit):
        main(["train", "--model", "joint-lstm"])

"""Issue 15 (reliability): every goal certified, caps that name themselves, validation at construction,
damaged files as typed errors naming the file, and a command line that fails early and never hangs."""

import json
import pickle
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from hybrid_planner.errors import (CapExceededError, DeviceUnavailableError, FileFormatError, InputError,
                                   MissingFileError, NonFiniteError, OutOfRangeError, ShapeError, UnknownNameError)
from hybrid_planner.refine import MAX_OBSTACLE_SPHERES, RefineConfig, certify, refine
from hybrid_planner.refinement.crafted import crafted_problem
from hybrid_planner.robot import HOME_Q


@pytest.fixture(scope="module")
def prob():
    return crafted_problem(0)


def _far(prob):
    far = prob.obstacles.copy()
    far[..., 0] += 5.0  # the ghost far away: only the goals matter
    return far


# ---------------------------------------------------------------------------- A: every goal is certified
def test_goal_q_is_checked_by_the_certificate_and_pursued(prob):
    home = np.asarray(HOME_Q)
    far = _far(prob)
    assert np.abs(prob.proposal[-1] - home).max() > 0.5  # the proposal ends far from HOME_Q
    # the certificate checks the joint goal: the proposal reaches the pose target but not goal_q
    c = certify(prob.proposal, far, target_pose=prob.target_pose, goal_q=home)
    assert c.target_reached and c.goal_reached is False and not c.certified
    assert c.goal_err_rad == pytest.approx(np.abs(prob.proposal[-1] - home).max())
    assert any("goal_q" in r for r in c.reasons)
    # both goals given and they disagree: not certified, the plan goes to goal_q, the message says why
    res = refine(prob.proposal, far, target_pose=prob.target_pose, goal_q=home)
    assert not res.certified and res.status == "uncertified_target" and res.goal_reached
    assert np.abs(res.q[-1] - home).max() <= RefineConfig().goal_tol_rad
    assert "goal_q and target_pose disagree" in res.message
    # goal_q alone is honoured and certified
    res = refine(prob.proposal, far, goal_q=home)
    assert res.certified and res.goal_reached and res.certificate.goal_reached
    assert np.abs(res.q[-1] - home).max() <= RefineConfig().goal_tol_rad
    # both given and consistent: certified, as before
    res = refine(prob.proposal, far, target_pose=prob.target_pose, goal_q=prob.goal_q)
    assert res.certified and res.goal_reached
    # the tolerance is a validated config field
    with pytest.raises(OutOfRangeError, match="goal_tol_rad"):
        RefineConfig(goal_tol_rad=-1e-3)


# ---------------------------------------------------------------------------- B: caps
def test_caps_raise_typed_errors_naming_the_cap(prob):
    T = prob.proposal.shape[0]
    many = np.zeros((MAX_OBSTACLE_SPHERES + 1, 4))
    many[:, 0], many[:, 3] = 5.0, 0.01
    for call in (lambda: refine(prob.proposal, many), lambda: certify(prob.proposal, many),
                 lambda: refine(prob.proposal, np.broadcast_to(many, (T,) + many.shape))):
        with pytest.raises(CapExceededError, match="MAX_OBSTACLE_SPHERES") as ei:
            call()
        assert ei.value.field == "obstacles" and ei.value.limit == MAX_OBSTACLE_SPHERES
    assert MAX_OBSTACLE_SPHERES >= 4 * 366  # far above the planner's largest use
    certify(prob.proposal, many[:MAX_OBSTACLE_SPHERES])  # at the cap: accepted

    from hybrid_planner.policies import load_policy
    from hybrid_planner.policies.config import MAX_SAMPLES

    from hybrid_planner.datasets import load_dataset

    pol = load_policy("joint-transformer")
    h = load_dataset("collision_avoidance").history(0, 0, t=0)
    with pytest.raises(CapExceededError, match="MAX_SAMPLES") as ei:
        pol.sample(h, n=MAX_SAMPLES + 1)
    assert ei.value.field == "n"
    with pytest.raises(CapExceededError, match="MAX_SAMPLES"):
        pol.sample_actions(np.stack([h, h]), n=MAX_SAMPLES // 2 + 1)  # histories x n counts


# ---------------------------------------------------------------------------- C: validation at construction
def test_construction_validation_names_the_public_field(prob):
    from hybrid_planner import Observation, Planner
    from hybrid_planner.forecast import CommittedPlanForecast, OracleForecast
    from hybrid_planner.planner import LinearInterpolationPolicy

    truth = np.ones((34, 3, 4))
    truth[5, 1, 3] = -0.01
    with pytest.raises(OutOfRangeError, match="truth"):
        OracleForecast(truth)
    truth[5, 1, 3] = np.nan
    with pytest.raises(NonFiniteError, match="truth"):
        OracleForecast(truth)
    with pytest.raises(OutOfRangeError, match="plan"):
        CommittedPlanForecast(-np.ones((34, 3, 4)))
    # complex numbers are refused, not silently truncated
    with pytest.raises(ShapeError, match="proposal.*complex"):
        refine(prob.proposal + 1e-3j, prob.obstacles)
    with pytest.raises(ShapeError, match="goal_q.*complex"):
        refine(prob.proposal, prob.obstacles, goal_q=np.asarray(HOME_Q) + 0j)
    with pytest.raises(ShapeError, match="joints.*complex"):
        Observation.from_parts(np.asarray(HOME_Q) + 1j, prob.target_pose, np.zeros((61, 4)))
    for bad, err in ((-1.0, OutOfRangeError), (float("nan"), NonFiniteError)):
        with pytest.raises(err, match="trust_region_rad"):
            RefineConfig(trust_region_rad=bad)
    for seed in (2**70, -1, 1.5):
        with pytest.raises(OutOfRangeError, match="seed"):
            Planner(policy=LinearInterpolationPolicy(), forecast="static", seed=seed)
    from hybrid_planner.policies.policy import DiffusionPolicy

    with pytest.raises(OutOfRangeError, match="seed"):
        DiffusionPolicy.make_generator(2**70)


# ---------------------------------------------------------------------------- D: damaged files
def test_errors_survive_pickling():
    """A worker's error reaches the parent intact (multiprocessing pickles it)."""
    from hybrid_planner.motion_library import PlacementNotRecognisedError
    from hybrid_planner.policies import CheckpointNotShippedError

    for e in (OutOfRangeError("x", "bad"), UnknownNameError("x", "bad"), MissingFileError("dataset", "/a/b", "gone"),
              CapExceededError("n", 5, "MAX_SAMPLES", 4), PlacementNotRecognisedError("m"),
              CheckpointNotShippedError("name", "none")):
        back = pickle.loads(pickle.dumps(e))
        assert type(back) is type(e) and str(back) == str(e) and back.__dict__ == e.__dict__


@pytest.fixture()
def checkpoint(tmp_path):
    from hybrid_planner.policies import checkpoint_dir

    d = tmp_path / "jt"
    shutil.copytree(checkpoint_dir("joint-transformer"), d)
    return d


def _edit_json(d, fn):
    p = d / "config.json"
    meta = json.loads(p.read_text())
    fn(meta)
    p.write_text(json.dumps(meta))


def test_shipped_checkpoints_record_and_pass_their_sha256():
    import hashlib

    from hybrid_planner.policies import checkpoint_dir, shipped_models
    from hybrid_planner.policies.checkpoint import load_model, read_model_meta

    assert len(shipped_models()) == 4
    for name in shipped_models():
        meta = read_model_meta(checkpoint_dir(name))
        blob = (checkpoint_dir(name) / "model.safetensors").read_bytes()
        assert meta["weights_sha256"] == hashlib.sha256(blob).hexdigest()
        load_model(checkpoint_dir(name))


def test_damaged_checkpoints_raise_typed_errors_naming_the_file(checkpoint):
    import hashlib

    from hybrid_planner.policies.checkpoint import load_model

    w = checkpoint / "model.safetensors"
    blob = w.read_bytes()

    def expect(match, file="model.safetensors", err=FileFormatError):
        with pytest.raises(err, match=match) as ei:
            load_model(checkpoint)
        assert file in str(ei.value) and ei.value.field == "checkpoint"

    # bit flip and truncation: the recorded sha256 catches them
    w.write_bytes(blob[:-1] + bytes([blob[-1] ^ 1]))
    expect("sha256")
    w.write_bytes(blob[: len(blob) // 2])
    expect("sha256")
    # truncated, with the hash edited to match: not a readable safetensors file (SafetensorError before)
    _edit_json(checkpoint, lambda m: m.update(weights_sha256=hashlib.sha256(blob[: len(blob) // 2]).hexdigest()))
    expect("safetensors")
    w.write_bytes(blob)
    _edit_json(checkpoint, lambda m: m.update(weights_sha256=hashlib.sha256(blob).hexdigest()))
    load_model(checkpoint)  # restored
    # a config that does not fit the weights (a torch size-mismatch RuntimeError before)
    _edit_json(checkpoint, lambda m: m["config"]["transformer"].update(n_emb=32))
    expect("do not fit")
    # no recorded hash: refused
    _edit_json(checkpoint, lambda m: (m["config"]["transformer"].update(n_emb=64), m.pop("weights_sha256")))
    expect("weights_sha256", "config.json")
    # missing keys (KeyError before), bad JSON (JSONDecodeError before)
    _edit_json(checkpoint, lambda m: (m.update(weights_sha256=hashlib.sha256(blob).hexdigest()), m.pop("normalizer")))
    expect("normalizer", "config.json")
    (checkpoint / "config.json").write_text('{"format": "hybrid_planner.policy/1", "name": ')
    expect("not valid JSON", "config.json")
    (checkpoint / "config.json").unlink()
    expect("no such file", "config.json", MissingFileError)


def test_unavailable_or_unknown_device_is_a_typed_error(checkpoint):
    from hybrid_planner.policies import load_policy

    missing = "cuda:99" if torch.cuda.is_available() else "cuda"
    with pytest.raises(DeviceUnavailableError, match="CUDA") as ei:
        load_policy("joint-transformer", device=missing)
    assert ei.value.field == "device"
    with pytest.raises(UnknownNameError, match="tpu"):
        load_policy("joint-transformer", device="tpu")
    from hybrid_planner.policies.config import preset
    from hybrid_planner.policies.train import train

    with pytest.raises(DeviceUnavailableError, match="CUDA"):
        train(preset("joint-transformer"), None, None, checkpoint / "run", device=missing)


def test_damaged_resume_files_raise_typed_errors_naming_the_file(checkpoint, tmp_path):
    from safetensors.torch import save

    from hybrid_planner.policies.checkpoint import TRAIN_FORMAT, TRAIN_STATE_KEYS, load_train_state
    from hybrid_planner.policies.config import preset
    from hybrid_planner.policies.train import RESUME_FILE, train

    p = tmp_path / "last.safetensors"

    def expect(match):
        with pytest.raises(FileFormatError, match=match) as ei:
            load_train_state(p)
        assert str(p) in str(ei.value) and ei.value.field == "resume"

    p.write_bytes(b"\x00" * 5)
    expect("not a readable safetensors")
    shutil.copy(checkpoint / "model.safetensors", p)  # a model, not a resume file
    expect("not a hybrid_planner.policy-train/1 file")
    tensors = {"model.w": torch.ones(2), "ema.w": torch.ones(2), "rng.torch": torch.get_rng_state(),
               "rng.generator": torch.Generator().get_state()}
    p.write_bytes(save(tensors, metadata={"state": json.dumps({"format": TRAIN_FORMAT})}))
    expect("lacks the key")
    meta = {k: {} for k in TRAIN_STATE_KEYS}
    meta.update(format=TRAIN_FORMAT, tensors_sha256="0" * 64)
    p.write_bytes(save(tensors, metadata={"state": json.dumps(meta)}))
    expect("sha256")
    p.write_bytes(save(tensors, metadata={"state": "{not json"}))
    expect("not valid JSON")
    # train() resuming from a damaged file says which file, before any data is touched
    run = tmp_path / "run"
    run.mkdir()
    (run / RESUME_FILE).write_bytes(b"garbage")
    with pytest.raises(FileFormatError, match=RESUME_FILE):
        train(preset("joint-transformer"), None, None, run)


def test_damaged_datasets_raise_typed_errors_naming_the_file(tmp_path):
    from hybrid_planner.datasets import load_dataset
    from hybrid_planner.datasets.storage import save_npz_atomic

    ds = load_dataset("ghost")
    arrays = {k: v[:3] for k, v in ds.arrays.items()}
    meta = np.array(json.dumps({"format": ds.meta["format"], "name": "ghost"}))
    p = tmp_path / "ghost.npz"

    def write(**over):
        a = dict(arrays, meta=meta)
        a.update(over)
        save_npz_atomic(p, **{k: v for k, v in a.items() if v is not None})

    def expect(match, err=FileFormatError):
        with pytest.raises(err, match=match) as ei:
            load_dataset("ghost", tmp_path)
        assert "ghost.npz" in str(ei.value)

    write()
    assert load_dataset("ghost", tmp_path).episodes == 3
    good = p.read_bytes()
    p.write_bytes(good[: len(good) // 2])  # BadZipFile before
    expect("not a readable .npz")
    p.write_bytes(b"")  # EOFError before
    expect("truncated or damaged")
    bad = bytearray(good)
    bad[len(bad) // 3] ^= 0xFF  # a damaged member: a CRC error
    p.write_bytes(bytes(bad))
    expect("ghost.npz")
    write(targets=None)  # KeyError before
    expect("'targets'")
    write(q=arrays["q"][:, :2])
    expect("shape")
    write(meta=np.array("{oops"))
    expect("not valid JSON")
    np.save(tmp_path / "x.npy", np.zeros(3))
    shutil.move(tmp_path / "x.npy", p)
    expect("not an .npz")
    p.unlink()
    with pytest.raises(MissingFileError, match="ghost.npz"):
        load_dataset("ghost", tmp_path)
    assert issubclass(MissingFileError, FileNotFoundError) and issubclass(MissingFileError, InputError)


# ---------------------------------------------------------------------------- E: the command line
def _usage_error(argv, capsys, option):
    from hybrid_planner.cli import main

    with pytest.raises(SystemExit) as ei:
        main(argv)
    err = capsys.readouterr().err
    assert ei.value.code == 2 and "usage:" in err and option in err, err
    return err


def test_cli_rejects_bad_arguments_with_usage_errors(tmp_path, capsys):
    missing_cuda = "cuda:99" if torch.cuda.is_available() else "cuda"
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    cases = [
        (["policy-eval", "--threads", "0"], "--threads"),
        (["policy-eval", "--n", "0"], "--n"),
        (["policy-eval", "--device", "tpu"], "--device"),
        (["train", "--model", "joint-unet", "--device", "tpu"], "--device"),
        (["train", "--model", "joint-unet", "--device", missing_cuda], "CUDA is not available" if missing_cuda == "cuda"
         else "--device"),
        (["train", "--model", "joint-unet", "--threads", "0"], "--threads"),
        (["train", "--model", "joint-unet", "--eval-every", "0"], "--eval-every"),
        (["train", "--model", "joint-unet", "--seed", "-1"], "--seed"),
        (["train", "--model", "joint-unet", "--out", str(a_file)], "--out"),
        (["eval", "--threads", "0"], "--threads"),
        (["eval", "--replan-every", "0"], "--replan-every"),
        (["eval", "--out", str(a_file / "sub")], "--out"),
        (["eval", "--json", str(a_file / "x.json")], "--json"),
        (["data", "generate", "--workers", "0"], "--workers"),
        (["data", "generate", "--episodes", "0"], "--episodes"),
        (["data", "generate", "--out-dir", str(a_file)], "--out-dir"),
        (["data", "verify", "--out-dir", str(tmp_path / "missing")], "--out-dir"),
        (["data", "verify", "--json", str(a_file / "v.json")], "--json"),
        (["data", "export", "--dataset", "ghost", "--out", str(a_file / "g.csv")], "--out"),
    ]
    for argv, option in cases:
        _usage_error(argv, capsys, option)


def test_data_verify_exits_nonzero_without_datasets(tmp_path, capsys):
    from hybrid_planner.cli import main

    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["data", "verify", "--out-dir", str(empty), "--json", str(tmp_path / "v.json")]) == 1
    assert "ghost.npz" in capsys.readouterr().err


def test_data_generate_never_writes_into_the_package_by_default():
    from pathlib import Path

    import hybrid_planner
    from hybrid_planner.cli import build_parser

    args = build_parser("data").parse_args(["data", "generate"])
    out = Path(args.out_dir).resolve()
    assert out == (Path.cwd() / "datasets").resolve()
    assert Path(hybrid_planner.__file__).resolve().parent not in (out, *out.parents)


def test_generate_without_the_ghost_dataset_fails_at_once(tmp_path):
    """Was a hang: at the default 2 workers each worker died setting up and was respawned forever."""
    proc = subprocess.run([sys.executable, "-m", "hybrid_planner.cli", "data", "generate", "--dataset",
                           "collision_avoidance", "--episodes", "2", "--out-dir", str(tmp_path), "--no-progress"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and "ghost.npz" in proc.stderr and "ghost_dir" in proc.stderr, proc.stderr
    assert not (tmp_path / "_work").exists()  # failed before any work


def test_worker_errors_reach_the_parent(tmp_path):
    """With the parent's check bypassed, the workers' own set-up error is raised in the parent (no respawn loop)."""
    script = textwrap.dedent(f"""
        import sys
        import hybrid_planner.datasets.generate as G
        from hybrid_planner.errors import MissingFileError
        G._preflight = lambda cfg: None
        cfg = G.default_config("collision_avoidance", 2, n_eval=0, ghost_dir={str(tmp_path)!r})
        try:
            G.generate(cfg, {str(tmp_path / "work")!r}, workers=2, progress=False, out_dir={str(tmp_path)!r})
        except MissingFileError as exc:
            print("raised", type(exc).__name__, exc)
            sys.exit(3)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 3 and "raised MissingFileError" in proc.stdout and "ghost.npz" in proc.stdout, \
        proc.stdout + proc.stderr

"""Scale-out (issue #19): data generation and evaluation on Ray, training under torchrun / DDP.

* a local Ray (``num_cpus=2``) makes a dataset and an evaluation run bit-identical to the local
  backend's (arrays; fields that hold wall times may differ, as between two local runs);
* a Ray worker killed in the middle of its task loses and duplicates nothing: past its retries the run
  stops with ``WorkerDiedError`` and the rerun resumes to the same dataset, which verifies; within its
  retries Ray reruns the task and the run just finishes;
* ``torchrun --nproc_per_node 2`` on the CPU (gloo) trains one epoch whose loss matches one process at
  the same global batch, keeps the ranks' weights equal, resumes exactly, and writes the same
  checkpoint format; the command line does it too;
* bad input: ``--num-cpus 0``, a malformed or unreachable ``--address``, ``--backend ray`` without ray,
  ``--distributed`` outside torchrun (and torchrun without ``--distributed``).

The Ray tests skip only when the ``cluster`` extra is absent (CI installs it: scripts/setup.sh).
This file is also the script the torchrun test starts (``__main__`` below).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hybrid_planner.cluster import ClusterUnreachableError, RayConfig, RaySession, ray_available, require_ray
from hybrid_planner.datasets import load_dataset
from hybrid_planner.datasets.generate import (TEST_KILL_AT_CHUNK_ENV, TEST_KILL_ONCE_ENV, default_config, generate,
                                              read_attempt_log)
from hybrid_planner.errors import InputError, OptionalDependencyError, OutOfRangeError, WorkerDiedError

TIMEOUT_S = 240  # a torchrun that hangs fails the test here
needs_ray = pytest.mark.skipif(not ray_available(), reason="the cluster extra is not installed: "
                                                           "pip install 'hybrid-planner[cluster]'")
_TIMING_KEYS = {"time_ik_s", "time_opt_s", "plan_ms", "plan_ms_parts", "substep_seconds", "wall_s"}


def _without_timings(obj):
    """``obj`` without the fields that hold wall times (they differ between two local runs too)."""
    if isinstance(obj, dict):
        return {k: _without_timings(v) for k, v in obj.items()
                if k not in _TIMING_KEYS and not (k.endswith("_s") and isinstance(v, float))}
    if isinstance(obj, list):
        return [_without_timings(v) for v in obj]
    return obj


def _assert_same_dataset(name: str, got_dir: Path, ref_dir: Path) -> None:
    got, ref = load_dataset(name, got_dir), load_dataset(name, ref_dir)
    assert sorted(got.arrays) == sorted(ref.arrays)
    for k in ref.arrays:
        np.testing.assert_array_equal(got.arrays[k], ref.arrays[k], err_msg=k)
    log = _without_timings(read_attempt_log(name, got_dir))
    assert log == _without_timings(read_attempt_log(name, ref_dir))
    assert [e["attempt"] for e in log] == list(range(len(log)))  # every attempt once, in order


# ============================================================================ bad input (no Ray started)
def test_ray_config_is_validated():
    with pytest.raises(OutOfRangeError, match="num_cpus"):
        RayConfig(num_cpus=0)
    with pytest.raises(InputError, match="address: expected 'auto', 'HOST:PORT'"):
        RayConfig(address="head-node")
    with pytest.raises(InputError, match="num_cpus: sets the CPUs of a local Ray only"):
        RayConfig(address="10.0.0.1:6379", num_cpus=4)
    with pytest.raises(OutOfRangeError, match="max_retries"):
        RayConfig(max_retries=-1)
    with pytest.raises(OutOfRangeError, match="connect_timeout_s"):
        RayConfig(connect_timeout_s=0)
    assert RayConfig(address="ray://head:10001").address == "ray://head:10001"


def _main(argv, capsys) -> tuple[int, str]:
    from hybrid_planner.cli import main

    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's usage error
        rc = exc.code
    return rc, capsys.readouterr().err


@pytest.mark.parametrize("command", [["data", "generate", "--dataset", "ghost"], ["eval"]])
def test_bad_backend_options_are_usage_errors(command, capsys, tmp_path):
    out = ["--out-dir", str(tmp_path)] if command[0] == "data" else ["--out", str(tmp_path)]
    rc, err = _main(command + out + ["--num-cpus", "0"], capsys)
    assert rc == 2 and "--num-cpus: must be an integer >= 1, got 0" in err, err
    rc, err = _main(command + out + ["--address", "head-node"], capsys)
    assert rc == 2 and "--address" in err and "HOST:PORT" in err, err
    rc, err = _main(command + out + ["--backend", "spark"], capsys)
    assert rc == 2 and "--backend" in err, err
    rc, err = _main(command + out + ["--address", "127.0.0.1:6379"], capsys)  # without --backend ray
    assert rc == 2 and "--address: goes with --backend ray" in err, err
    assert not list(tmp_path.iterdir())  # nothing ran


def test_backend_ray_without_ray_installed(monkeypatch, capsys, tmp_path):
    import hybrid_planner.cluster as cluster

    monkeypatch.setattr(cluster, "ray_available", lambda: False)
    rc, err = _main(["data", "generate", "--backend", "ray", "--out-dir", str(tmp_path)], capsys)
    assert rc == 2 and "--backend" in err and "pip install 'hybrid-planner[cluster]'" in err, err
    monkeypatch.setitem(sys.modules, "ray", None)  # what a machine without the extra sees
    with pytest.raises(OptionalDependencyError, match=r"pip install 'hybrid-planner\[cluster\]'"):
        require_ray()


@needs_ray
def test_unreachable_address_is_a_typed_error(capsys, tmp_path):
    cfg = RayConfig(address="127.0.0.1:1", connect_timeout_s=2.0)  # nothing listens on port 1
    with pytest.raises(ClusterUnreachableError, match=r"address: no Ray cluster answers at '127.0.0.1:1'"):
        with RaySession(cfg):
            pass
    rc, err = _main(["data", "generate", "--dataset", "ghost", "--episodes", "1", "--out-dir", str(tmp_path),
                     "--backend", "ray", "--address", "127.0.0.1:1", "--no-progress"], capsys)
    assert rc == 2 and "no Ray cluster answers at '127.0.0.1:1'" in err and "ray start --head" in err, err
    assert not (tmp_path / "ghost.npz").exists()


def test_eval_gui_does_not_go_with_ray(capsys, tmp_path):
    if not ray_available():
        pytest.skip("the cluster extra is not installed: pip install 'hybrid-planner[cluster]'")
    rc, err = _main(["eval", "--backend", "ray", "--gui", "--out", str(tmp_path)], capsys)
    assert rc == 2 and "--gui" in err, err


def test_distributed_needs_torchrun(monkeypatch, capsys, tmp_path):
    pytest.importorskip("torch")
    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(k, raising=False)
    argv = ["train", "--model", "joint-unet", "--synthetic", "4", "--out", str(tmp_path / "r")]
    rc, err = _main(argv + ["--distributed"], capsys)
    assert rc == 2 and "--distributed: needs the processes torchrun starts" in err, err
    assert "torchrun --nproc_per_node" in err, err
    monkeypatch.setenv("RANK", "0"), monkeypatch.setenv("WORLD_SIZE", "2"), monkeypatch.setenv("LOCAL_RANK", "0")
    rc, err = _main(argv, capsys)  # torchrun started 2 processes: without --distributed both would write r/
    assert rc == 2 and "without --distributed" in err, err
    rc, err = _main(argv + ["--distributed", "--batch-size", "7"], capsys)
    assert rc == 2 and "batch_size: is the global batch" in err, err
    assert not (tmp_path / "r").exists()


# ============================================================================ Ray: data and evaluation
@pytest.fixture(scope="module")
def ray_cluster():
    """One local Ray with 2 CPUs for the module (the backend joins a Ray already started here)."""
    if not ray_available():
        pytest.skip("the cluster extra is not installed: pip install 'hybrid-planner[cluster]'")
    with RaySession(RayConfig(num_cpus=2)) as session:
        yield session


@pytest.fixture(scope="module")
def local_ghost(tmp_path_factory) -> Path:
    """3 ghost episodes (chunks of 1 attempt) from the local backend, one process."""
    root = tmp_path_factory.mktemp("local_ghost")
    generate(default_config("ghost", 3, chunk_size=1), root / "work", workers=1, out_dir=root, progress=False)
    return root


@needs_ray
def test_ray_dataset_is_bit_identical_to_local(ray_cluster, local_ghost, tmp_path):
    s = generate(default_config("ghost", 3, chunk_size=1), tmp_path / "work", out_dir=tmp_path, progress=False,
                 cluster=RayConfig(num_cpus=2))
    assert s["backend"] == "ray" and s["workers"] == 2 and s["cluster_cpus"] == 2, s
    _assert_same_dataset("ghost", tmp_path, local_ghost)
    runs = load_dataset("ghost", tmp_path).meta["runs"]
    assert runs[-1]["backend"] == "ray" and runs[-1]["address"] == "local"
    # the chunk files too (not only the assembled prefix): same arrays, same attempts
    for p in sorted((local_ghost / "work" / "ghost").glob("chunk_*.npz")):
        with np.load(p) as a, np.load(tmp_path / "work" / "ghost" / p.name) as b:
            for k in a.files:
                if k != "meta":
                    np.testing.assert_array_equal(a[k], b[k], err_msg=f"{p.name}: {k}")


@needs_ray
def test_killed_ray_worker_loses_and_duplicates_nothing(ray_cluster, local_ghost, tmp_path, monkeypatch):
    from hybrid_planner.datasets.verify import verify_dataset

    cfg = default_config("ghost", 3, chunk_size=1)
    work = tmp_path / "work" / "ghost"
    # past its retries: the worker that starts chunk 1 is SIGKILLed (every try), the run stops
    monkeypatch.setenv(TEST_KILL_AT_CHUNK_ENV, "1")
    with pytest.raises(WorkerDiedError) as ei:
        generate(cfg, tmp_path / "work", out_dir=tmp_path, progress=False, cluster=RayConfig(max_retries=0))
    err = ei.value
    assert err.field == "backend" and err.task == "chunk 1" and 1 in err.lost and err.path == str(work), err
    for text in ("a Ray worker died while generating chunk 1", "run the same command again to resume", str(work)):
        assert text in str(err), str(err)
    assert not (work / "chunk_00001.npz").exists() and not (tmp_path / "ghost.npz").exists()
    kept = {p.name: p.read_bytes() for p in work.glob("chunk_*.npz")}
    monkeypatch.delenv(TEST_KILL_AT_CHUNK_ENV)
    generate(cfg, tmp_path / "work", out_dir=tmp_path, progress=False, cluster=RayConfig())  # the rerun resumes
    assert {n: (work / n).read_bytes() for n in kept} == kept  # finished chunks kept, not redone
    assert not list(work.glob(".*.tmp"))
    report = verify_dataset(load_dataset("ghost", tmp_path), mesh_check=False)
    assert report["episodes"] == 3 and report["goal_error"]["within_1mm_0.1deg"], report
    assert report["phases_continuous"] and report["clearance_m"]["phases_below_0"] == 0, report
    _assert_same_dataset("ghost", tmp_path, local_ghost)

    # within its retries: the worker of chunk 2 is killed once, Ray reruns the task, the run finishes
    again = tmp_path / "again"
    monkeypatch.setenv(TEST_KILL_ONCE_ENV, f"2:{tmp_path / 'killed-once'}")
    generate(cfg, again / "work", out_dir=again, progress=False, cluster=RayConfig(max_retries=2))
    assert (tmp_path / "killed-once").exists()  # the kill happened
    _assert_same_dataset("ghost", again, local_ghost)


@needs_ray
def test_cli_collision_avoidance_on_ray_matches_local(ray_cluster, tmp_path, capsys):
    from hybrid_planner.datasets.storage import default_dataset_dir

    ghost = str(default_dataset_dir())
    cfg = default_config("collision_avoidance", 2, chunk_size=1, ghost_dir=ghost, n_eval=1)
    generate(cfg, tmp_path / "local" / "work", workers=1, out_dir=tmp_path / "local", progress=False)
    rc, err = _main(["data", "generate", "--dataset", "collision_avoidance", "--episodes", "2", "--n-eval", "1",
                     "--chunk-size", "1", "--ghost-dir", ghost, "--out-dir", str(tmp_path / "ray"), "--backend", "ray",
                     "--no-progress"], capsys)
    assert rc == 0, err
    _assert_same_dataset("collision_avoidance", tmp_path / "ray", tmp_path / "local")


@needs_ray
def test_ray_evaluation_is_bit_identical_to_local(ray_cluster, tmp_path, capsys):
    from hybrid_planner.evaluation.config import EvalConfig
    from hybrid_planner.evaluation.episodes import load_eval_episodes
    from hybrid_planner.evaluation.planners import make_planner
    from hybrid_planner.evaluation.run import load_run, run_config

    cfg = EvalConfig()  # what `hybrid-planner eval` runs by default
    episodes, _ = load_eval_episodes(2, seed=0, config=cfg, prefer="dataset")
    run_config("expert", make_planner("expert"), episodes, cfg, out_dir=tmp_path / "local", progress=False)
    rc, err = _main(["eval", "--model", "expert", "--episodes", "2", "--out", str(tmp_path / "ray"), "--backend", "ray",
                     "--no-resume"], capsys)
    assert rc == 0, err
    a, b = load_run(tmp_path / "local" / "expert.json"), load_run(tmp_path / "ray" / "expert.json")
    assert b.extra["backend"]["backend"] == "ray" and "backend" not in a.extra
    assert sorted(a.arrays) == sorted(b.arrays)
    for k in a.arrays:
        if k != "plan_ms":  # the planner's wall time
            np.testing.assert_array_equal(a.arrays[k], b.arrays[k], err_msg=k)
    assert _without_timings(a.episodes) == _without_timings(b.episodes)
    assert _without_timings(a.summary) == _without_timings(b.summary)
    assert a.summary["episodes"] == 2 and a.arrays["q"].shape[0] == 2


# ============================================================================ torchrun / DDP
def _tiny_config(**train):
    from hybrid_planner.policies import preset
    from hybrid_planner.policies.config import EncoderConfig, TransformerConfig, UNetConfig

    cfg = preset("joint-unet", "cpu-small")
    tr = dict(epochs=1, batch_size=16, lr=3e-3, warmup_steps=2, eval_every=1, eval_phases=2, eval_steps=1,
              num_threads=1, max_minutes=0.0, seed=0)
    tr.update(train)
    return cfg.replace(encoder=EncoderConfig(row_hidden=32, row_dim=8, cond_dim=32, step_embed_dim=8),
                       unet=UNetConfig(down_dims=(16, 32), n_groups=4, step_embed_dim=16),
                       transformer=TransformerConfig(n_layer=1, n_head=2, n_emb=32),
                       train=cfg.train.replace(**tr), size="custom")


def _phases():
    from hybrid_planner.policies.data import synthetic_phases

    return synthetic_phases(8, seed=0), synthetic_phases(2, seed=1)


def _weights_sha(path: Path) -> str:
    import hashlib

    from hybrid_planner.policies.checkpoint import load_model

    model, _ = load_model(path)
    h = hashlib.sha256()
    for k, v in model.net.state_dict().items():
        h.update(k.encode()), h.update(v.detach().cpu().numpy().tobytes())
    return h.hexdigest()


def _ddp_gradient_check(rank: int, dev) -> None:
    """One DDP step on 2 x 8 samples gives the gradient of the mean loss of all 16 in one process."""
    import copy

    import torch

    from hybrid_planner.policies import distributed as dd
    from hybrid_planner.policies.data import PhaseBatcher
    from hybrid_planner.policies.diffusion import DiffusionModel
    from hybrid_planner.policies.train import _tensors, fit_normalizers

    cfg = _tiny_config()
    tr, _ = _phases()
    torch.manual_seed(0)
    model = DiffusionModel(cfg, *fit_normalizers(tr, cfg.space, cfg.rotation)).to(dev)
    ref = copy.deepcopy(model)
    rows, act = _tensors(tr, model, dev)
    batcher = PhaseBatcher(rows, act, 8)
    idx = torch.randperm(batcher.n_samples, generator=torch.Generator().manual_seed(5))[:16]
    halves = [batcher.batch(i // 34, i % 34) for i in idx.split(8)]
    ddp = dd.wrap(model, dev)  # kept alive through backward(): its reducer all-reduces the gradients
    ddp(*halves[rank], torch.Generator().manual_seed(100 + rank)).backward()
    (sum(ref.loss(*halves[r], torch.Generator().manual_seed(100 + r)) for r in range(2)) / 2).backward()
    for (name, p), q in zip(model.named_parameters(), ref.parameters()):
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-4, atol=1e-6, msg=f"rank {rank}: {name}")


def _torchrun_main(out: Path) -> None:
    """What each torchrun process runs: two epochs at once; one, then resumed to two; then the command line."""
    import torch

    from hybrid_planner.cli import main
    from hybrid_planner.policies.distributed import destroy_process_group, init_process_group
    from hybrid_planner.policies.train import train

    torch.set_num_threads(1)
    ctx, dev = init_process_group("cpu")
    quiet = dict(progress=False, log=lambda *a, **k: None, device=dev, distributed=True)
    try:
        _ddp_gradient_check(ctx.rank, dev)
        tr, ev = _phases()
        train(_tiny_config(epochs=2), tr, ev, out / "two", **quiet)
        train(_tiny_config(epochs=2), tr, ev, out / "split", stop_after_epochs=1, **quiet)
        res = train(_tiny_config(epochs=2), tr, ev, out / "split", **quiet)
        (out / f"rank{ctx.rank}.json").write_text(json.dumps({"resumed_from": res.resumed_from_epoch,
                                                              "steps": res.steps}))
        # the command line in the same group (a process group is joined once per process), cpu-small preset
        rc = main(["train", "--distributed", "--model", "joint-unet", "--synthetic", "4", "--epochs", "1",
                   "--batch-size", "32", "--threads", "1", "--eval-phases", "2", "--no-progress",
                   "--out", str(out / "cli")])
    finally:
        destroy_process_group()
    sys.exit(rc)


def _torchrun(args: list[str], tmp: Path) -> subprocess.CompletedProcess:
    """``torchrun --standalone --nproc_per_node 2 ARGS`` in its own session; on a timeout the whole
    session (torchrun and its processes) is killed and the test fails."""
    import signal

    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK")}
    env.update(OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"] + args
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"torchrun ran past {TIMEOUT_S} s: {out[-2000:]} {err[-2000:]}")
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def test_torchrun_two_processes_match_one(tmp_path):
    """torchrun --nproc_per_node 2 (gloo): the loss of one process at the same global batch, exact resume,
    the same checkpoint format, and the command line (``-m hybrid_planner.cli train --distributed``)."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("diffusers")
    from hybrid_planner.policies.checkpoint import load_model, load_train_state
    from hybrid_planner.policies.train import train

    torch.set_num_threads(1)
    tr, ev = _phases()
    single = train(_tiny_config(epochs=2), tr, ev, tmp_path / "single", progress=False, log=lambda *a, **k: None)
    proc = _torchrun([str(Path(__file__).resolve()), str(tmp_path)], tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]

    h1 = json.loads((tmp_path / "single" / "history.json").read_text())
    h2 = json.loads((tmp_path / "two" / "history.json").read_text())
    assert h2["distributed"] == {"world_size": 2, "backend": "gloo", "global_batch": 16, "per_rank_batch": 8}
    assert h2["steps_per_epoch"] == h1["steps_per_epoch"] and 2 * h2["steps_per_epoch"] == single.steps
    l1 = [e["train_loss"] for e in h1["epochs"]]
    l2 = [e["train_loss"] for e in h2["epochs"]]
    assert l1[1] < 0.95 * l1[0] and l2[1] < 0.95 * l2[0], (l1, l2)  # both learn (so the comparison means something)
    # other noise draws and sample order, the same optimisation (the exact gradient is checked in the
    # processes: _ddp_gradient_check); seeds 0-3 spread the 2nd epoch's loss by +-3 % either way
    for a, b in zip(l1, l2):
        assert abs(a - b) <= 0.08 * a, (l1, l2)
    assert [e["epoch"] for e in h2["epochs"]] == [1, 2] and len(h2["evals"]) == 2  # rank 0 evaluated
    # the same checkpoint format: the model folder loads, the resume file is a train state
    _, meta = load_model(tmp_path / "two")
    assert meta["training"]["distributed"]["world_size"] == 2
    _, state = load_train_state(tmp_path / "two" / "last.safetensors")
    assert state["distributed"]["world_size"] == 2 and state["epoch"] == 2
    # resumed after epoch 1 under torchrun: the same weights as two epochs at once, on both ranks' count
    assert _weights_sha(tmp_path / "split") == _weights_sha(tmp_path / "two")
    ranks = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert ranks[0] == ranks[1] == {"resumed_from": 1, "steps": single.steps}, ranks
    # a world-size change is refused, not silently mixed
    with pytest.raises(InputError, match="was written by a run of 2 process"):
        train(_tiny_config(epochs=2), tr, ev, tmp_path / "split", progress=False, log=lambda *a, **k: None)
    # the command line: rank 0 reports once and writes the model folder
    assert proc.stdout.count("distributed: 2 processes (gloo), global batch 32 = 16 per process") == 1, proc.stdout
    assert proc.stdout.count("completed: 1 epochs") == 1, proc.stdout
    assert (tmp_path / "cli" / "model.safetensors").is_file() and (tmp_path / "cli" / "last.safetensors").is_file()


if __name__ == "__main__":  # a torchrun process of test_torchrun_two_processes_match_one
    _torchrun_main(Path(sys.argv[1]))

"""Pool workers that die without an exception (SIGKILL as from the out-of-memory killer, ``os._exit``):
the parent raises :class:`WorkerDiedError` within seconds, naming the worker and its chunk, and rerunning
the same command resumes to the dataset an uninterrupted run makes. Ctrl-C stops the pool without a hang.

The deaths are injected with the worker-only test hook ``TEST_KILL_AT_CHUNK_ENV``; every generation runs
in a subprocess with a timeout, so a regression (the parent waiting forever) fails instead of hanging.
"""

import json
import os
import pickle
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from hybrid_planner.datasets import load_dataset
from hybrid_planner.datasets.generate import (TEST_KILL_AT_CHUNK_ENV, _exit_text, default_config, generate,
                                              read_attempt_log)
from hybrid_planner.datasets.verify import verify_dataset
from hybrid_planner.errors import HybridPlannerError, WorkerDiedError

TIMEOUT_S = 120  # a parent that waits on a dead worker fails the test here instead of hanging it

# ghost dataset, 2 episodes in chunks of 1 attempt, 2 workers: chunks 0..3 are queued at once, so the
# worker that starts chunk 2 has finished (written) chunk 0 or 1 before
SCRIPT = textwrap.dedent("""
    import json, sys
    from hybrid_planner.datasets.generate import default_config, generate
    from hybrid_planner.errors import WorkerDiedError
    root = sys.argv[1]
    try:
        generate(default_config("ghost", 2, chunk_size=1), root + "/work", workers=2, out_dir=root, progress=False)
    except WorkerDiedError as exc:
        print(json.dumps({"message": str(exc), "field": exc.field, "pid": exc.pid, "exitcode": exc.exitcode,
                          "task": exc.task, "lost": list(exc.lost), "path": exc.path}))
        sys.exit(3)
""")


def _run(root: Path, kill_at: str | None = None) -> tuple[subprocess.CompletedProcess, float]:
    """The same generation command, with the worker death hook set to ``kill_at`` (None: unset)."""
    env = {k: v for k, v in os.environ.items() if k != TEST_KILL_AT_CHUNK_ENV}
    if kill_at is not None:
        env[TEST_KILL_AT_CHUNK_ENV] = kill_at
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(root)], capture_output=True, text=True, env=env,
                          timeout=TIMEOUT_S)
    return proc, time.monotonic() - t0


def _without_timings(obj):
    if isinstance(obj, dict):
        return {k: _without_timings(v) for k, v in obj.items() if k not in ("time_ik_s", "time_opt_s")}
    if isinstance(obj, list):
        return [_without_timings(v) for v in obj]
    return obj


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The same dataset from a run that was never interrupted (one process: the dataset does not depend
    on the number of workers)."""
    root = tmp_path_factory.mktemp("reference")
    generate(default_config("ghost", 2, chunk_size=1), root / "work", workers=1, out_dir=root, progress=False)
    return root


def test_sigkilled_worker_raises_and_the_rerun_resumes(tmp_path, reference):
    proc, wall = _run(tmp_path, kill_at="2")
    assert proc.returncode == 3, proc.stdout + proc.stderr
    err = json.loads(proc.stdout.strip().splitlines()[-1])
    assert err["field"] == "workers" and err["task"] == "chunk 2" and err["exitcode"] == -signal.SIGKILL
    assert err["pid"] > 0 and 2 in err["lost"], err
    work = tmp_path / "work" / "ghost"
    assert err["path"] == str(work)
    for text in ("SIGKILL", "chunk 2", "run the same command again to resume", str(work)):
        assert text in err["message"], err["message"]
    assert wall < 60, f"the parent took {wall:.0f} s to notice the dead worker"

    kept = {p.name: p.read_bytes() for p in work.glob("chunk_*.npz")}
    assert kept and "chunk_00002.npz" not in kept  # the dead worker's chunk 0 or 1 was finished, chunk 2 not
    assert not (tmp_path / "ghost.npz").exists()

    proc, _ = _run(tmp_path)  # the same command, without the hook
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert {n: (work / n).read_bytes() for n in kept} == kept  # finished chunks kept, not redone
    assert not list(work.glob(".*.tmp"))  # what a killed writer left is gone
    report = verify_dataset(load_dataset("ghost", tmp_path), mesh_check=False)  # loads and checks the file
    assert report["episodes"] == 2 and report["goal_error"]["within_1mm_0.1deg"], report
    assert report["start_at_home"] and report["phases_continuous"] and report["limits"]["curobo"]["within"], report
    assert report["clearance_m"]["phases_below_0"] == 0, report
    got, ref = load_dataset("ghost", tmp_path), load_dataset("ghost", reference)
    assert sorted(got.arrays) == sorted(ref.arrays)
    for name in ref.arrays:
        np.testing.assert_array_equal(got.arrays[name], ref.arrays[name], err_msg=name)
    # nothing lost or duplicated: the same attempts, once each, with the same outcomes
    log = _without_timings(read_attempt_log("ghost", tmp_path))
    assert log == _without_timings(read_attempt_log("ghost", reference))
    assert [e["attempt"] for e in log] == list(range(len(log)))


def test_worker_exiting_without_an_exception_raises(tmp_path):
    proc, _ = _run(tmp_path, kill_at="0:exit")
    assert proc.returncode == 3, proc.stdout + proc.stderr
    err = json.loads(proc.stdout.strip().splitlines()[-1])
    assert err["task"] == "chunk 0" and err["exitcode"] == 3 and 0 in err["lost"], err
    assert "exited with status 3" in err["message"] and "run the same command again" in err["message"]


def _children(pid: int) -> set[int]:
    out = set()
    for f in Path(f"/proc/{pid}/task").glob("*/children"):
        out |= {int(x) for x in f.read_text().split()}
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def _start_generating(out: Path) -> tuple[subprocess.Popen, set[int]]:
    """A longer 2-worker generation in its own session, once its first chunk is written: (process, the
    pids of its children: the two workers and the resource tracker)."""
    cmd = [sys.executable, "-m", "hybrid_planner.cli", "data", "generate", "--dataset", "ghost", "--episodes", "50",
           "--chunk-size", "1", "--workers", "2", "--out-dir", str(out), "--no-progress"]
    env = {k: v for k, v in os.environ.items() if k != TEST_KILL_AT_CHUNK_ENV}
    # SIGINT back to its default in the child: a test run started in the background (nohup, `cmd &`)
    # inherits it ignored, and Python then installs no KeyboardInterrupt handler — as a terminal would not
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    work = out / "_work" / "ghost"
    deadline = time.monotonic() + TIMEOUT_S
    while not list(work.glob("chunk_*.npz")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    if proc.poll() is not None or time.monotonic() >= deadline:
        _end(proc)
        pytest.fail(f"generation ended or stalled before its first chunk: {proc.communicate()}")
    children = _children(proc.pid)
    assert len(children) >= 2, children
    return proc, children


def _end(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def _assert_gone(pids: set[int], within_s: float = 10.0) -> None:
    deadline = time.monotonic() + within_s
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in pids if _alive(p)], f"worker processes outlived their parent: {pids}"


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads worker pids from /proc (Linux)")
def test_ctrl_c_stops_the_pool_without_a_hang(tmp_path):
    proc, children = _start_generating(tmp_path)
    try:
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole process group
        _, stderr = proc.communicate(timeout=30)
    finally:
        _end(proc)
    assert proc.returncode == 130 and "interrupted" in stderr, stderr
    _assert_gone(children)


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads worker pids from /proc (Linux)")
def test_workers_end_when_the_parent_is_killed(tmp_path):
    proc, children = _start_generating(tmp_path)
    try:
        os.kill(proc.pid, signal.SIGKILL)  # the parent only, as the out-of-memory killer would
        proc.wait(timeout=30)
        _assert_gone(children)
    finally:
        for p in children:  # a regression leaves orphans: end them here, not at random later
            if _alive(p):
                os.kill(p, signal.SIGKILL)


def test_worker_died_error_is_typed_and_picklable():
    exc = WorkerDiedError("worker pid 7 was killed by SIGKILL", pid=7, exitcode=-9, task="chunk 4", lost=(4, 5),
                          path="/w/ghost")
    assert isinstance(exc, HybridPlannerError) and isinstance(exc, RuntimeError)
    back = pickle.loads(pickle.dumps(exc))
    assert type(back) is WorkerDiedError and str(back) == "workers: worker pid 7 was killed by SIGKILL"
    assert (back.pid, back.exitcode, back.task, back.lost, back.path) == (7, -9, "chunk 4", (4, 5), "/w/ghost")


def test_exit_text():
    assert "SIGKILL" in _exit_text(-signal.SIGKILL) and "out-of-memory" in _exit_text(-signal.SIGKILL)
    assert _exit_text(3) == "exited with status 3 without an exception (os._exit?)"
    assert "unknown" in _exit_text(None)

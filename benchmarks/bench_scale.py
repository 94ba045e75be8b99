"""Speed-up of data generation on Ray: the same dataset with 1 and with 2 Ray workers (issue #19).

For each worker count W a local Ray with ``num_cpus=W`` is started (its start-up is timed apart),
then ``generate(..., cluster=RayConfig())`` makes the same ghost dataset into a fresh work folder;
the time is the generation's wall time (tasks, driver-side chunk writes, the workers' first-task
set-up; not Ray's start-up). Each run's datasets are checked bit-identical to the first's. Beside
every time: the calibration workload (benchmarks/calibration.py) and what else used the CPUs
meanwhile (machine busy CPU-seconds from /proc/stat minus this benchmark's process tree), since
the machine is shared. Finally a projection to 64 cores from the measured per-chunk cost.

    python benchmarks/bench_scale.py [--episodes 48] [--chunk-size 2] [--workers 1,2] [--backends ray]
                                     [--json benchmarks/results/scale.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from calibration import calibration_ms  # noqa: E402

from hybrid_planner.cluster import RayConfig, ray_session  # noqa: E402
from hybrid_planner.datasets import load_dataset  # noqa: E402
from hybrid_planner.datasets.generate import _chunk_metas, default_config, generate  # noqa: E402

_HZ = os.sysconf("SC_CLK_TCK")


def _machine_busy_s() -> float:
    """CPU-seconds the whole machine has been busy (all cores; /proc/stat, without idle and iowait)."""
    f = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    return (sum(f) - f[3] - f[4]) / _HZ


def _proc_table() -> dict[int, tuple[int, float]]:
    """pid -> (ppid, CPU-seconds used by it and by its children that ended) of every live process."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            rest = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        out[int(d.name)] = (int(rest[1]), sum(int(v) for v in rest[11:15]) / _HZ)  # utime stime cutime cstime
    return out


def _tree_cpu_s(root: int) -> float:
    """CPU-seconds of ``root`` and its descendants, live or ended (this driver, Ray's daemons and workers,
    the local pool's processes)."""
    table = _proc_table()
    kids: dict[int, list[int]] = {}
    for pid, (ppid, _) in table.items():
        kids.setdefault(ppid, []).append(pid)
    total, stack = 0.0, [root]
    while stack:
        pid = stack.pop()
        total += table.get(pid, (0, 0.0))[1]
        stack.extend(kids.get(pid, []))
    return total


def _others(limit: int = 6) -> list[str]:
    """The busiest processes outside this benchmark (``ps``), for the record."""
    me = os.getpid()
    try:
        ps = subprocess.run(["ps", "-eo", "pid,ppid,pcpu,etime,args", "--sort=-pcpu"], capture_output=True, text=True,
                            timeout=10).stdout.splitlines()[1:]
    except (OSError, subprocess.SubprocessError):
        return []
    rows = []
    for line in ps:
        parts = line.split(None, 4)
        if len(parts) == 5 and int(parts[0]) != me and int(parts[1]) != me and float(parts[2]) >= 5.0:
            rows.append(f"{parts[2]}% cpu, up {parts[3]}: {parts[4][:150]}")
    return rows[:limit]


def run_once(backend: str, workers: int, episodes: int, chunk_size: int, root: Path) -> dict:
    """One generation with ``workers`` (a fresh local Ray with that many CPUs for ``ray``)."""
    cfg = default_config("ghost", episodes, chunk_size=chunk_size)
    out = root / f"{backend}{workers}"
    load0 = os.getloadavg()
    t_start = time.perf_counter()
    if backend == "ray":
        with ray_session(RayConfig(num_cpus=workers)) as session:
            ray_start = time.perf_counter() - t_start
            busy0, mine0, t0 = _machine_busy_s(), _tree_cpu_s(os.getpid()), time.perf_counter()
            s = generate(cfg, out / "work", out_dir=out, progress=False, cluster=RayConfig())
            wall = time.perf_counter() - t0
            busy, mine = _machine_busy_s() - busy0, _tree_cpu_s(os.getpid()) - mine0
            assert session.cpus == workers, session.cpus
    else:
        ray_start = None
        busy0, mine0, t0 = _machine_busy_s(), _tree_cpu_s(os.getpid()), time.perf_counter()
        s = generate(cfg, out / "work", workers=workers, out_dir=out, progress=False)
        wall = time.perf_counter() - t0
        busy, mine = _machine_busy_s() - busy0, _tree_cpu_s(os.getpid()) - mine0
    chunk_walls = [m["wall_s"] for m in _chunk_metas(cfg, out / "work")]
    return {"backend": backend, "workers": workers, "episodes": episodes, "chunk_size": chunk_size,
            "chunks": s["new_chunks"], "phase_attempts": s["new_phase_attempts"], "wall_s": round(wall, 2),
            "phase_attempts_per_s": round(s["new_phase_attempts"] / wall, 3), "ray_start_s":
                None if ray_start is None else round(ray_start, 2),
            "chunk_compute_s": {"mean": round(float(np.mean(chunk_walls)), 3),
                                "sum": round(float(np.sum(chunk_walls)), 2)},
            "cpu_s": {"machine_busy": round(busy, 1), "this_benchmark": round(mine, 1),
                      "other_processes": round(busy - mine, 1),
                      "other_cores_busy_avg": round(max(0.0, busy - mine) / wall, 2)},
            "loadavg_before": [round(x, 2) for x in load0], "loadavg_after": [round(x, 2) for x in os.getloadavg()],
            "path": str(out)}


def projection(runs: list[dict], cores: int = 64, full_episodes: int = 2000) -> dict:
    """The thesis-size ghost dataset on ``cores`` Ray workers, from the 1-worker run's per-chunk cost."""
    one = min((r for r in runs if r["backend"] == "ray"), key=lambda r: r["workers"])
    per_attempt = one["chunk_compute_s"]["sum"] / (one["chunks"] * one["chunk_size"])  # s of compute per attempt
    overhead = max(0.0, one["wall_s"] - one["chunk_compute_s"]["sum"] / one["workers"])  # warm-up + driver, per run
    chunk_size = 20  # the shipped ghost configuration
    chunks = math.ceil(full_episodes * 1.001 / chunk_size)  # 0.03 % of the phases are rejected
    waves = math.ceil(chunks / cores)
    ideal = waves * chunk_size * per_attempt
    return {"cores": cores, "episodes": full_episodes, "chunk_size": chunk_size, "chunks": chunks,
            "compute_s_per_attempt": round(per_attempt, 3), "fixed_overhead_s": round(overhead, 1),
            "projected_wall_s": round(ideal + overhead, 1),
            "projected_speedup_vs_1_worker": round(chunks * chunk_size * per_attempt / (ideal + overhead), 1),
            "assumptions": ["one core per Ray task and no other load (per-attempt cost as measured with 1 worker)",
                            f"{chunks} chunks of {chunk_size} attempts in {waves} waves of {cores} tasks: the last "
                            "wave is partly idle (smaller chunks, e.g. --chunk-size 4, even it out)",
                            "the driver writes about 1 chunk/s per worker easily (a chunk is ~60 kB); on one "
                            "node memory bandwidth is not the limit (the expert is small dense QPs)",
                            "Ray's start-up (a few s) and each worker's first-task set-up (~2 s, paid once per "
                            "worker, in parallel) as measured here",
                            "the collision-avoidance dataset scales the same way, but every worker loads the "
                            "ghost dataset (5.5 MB) once"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=48)
    ap.add_argument("--chunk-size", type=int, default=2)
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts (default 1,2)")
    ap.add_argument("--backends", default="ray", help="comma-separated: ray, local (default ray)")
    ap.add_argument("--json", default="benchmarks/results/scale.json")
    args = ap.parse_args(argv)
    counts = [int(x) for x in args.workers.split(",")]
    backends = [b.strip() for b in args.backends.split(",")]
    cal_before = calibration_ms()
    others_before = _others()
    print(f"calibration {cal_before:.1f} ms (benchmarks/calibration.py); load {os.getloadavg()[0]:.2f} on "
          f"{os.cpu_count()} cores; busiest other processes:")
    for line in others_before:
        print("   ", line)
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench_scale_") as tmp:
        for backend in backends:
            for w in counts:
                r = run_once(backend, w, args.episodes, args.chunk_size, Path(tmp))
                r["calibration_ms"] = round(calibration_ms(), 1)
                runs.append(r)
                print(f"{backend:5s} {w} worker(s): {r['wall_s']:7.1f} s, {r['phase_attempts_per_s']:.2f} phase "
                      f"attempts/s (ray start {r['ray_start_s']} s); other processes kept "
                      f"{r['cpu_s']['other_cores_busy_avg']:.2f} "
                      f"cores busy; load {r['loadavg_before'][0]:.2f} -> {r['loadavg_after'][0]:.2f}; calibration "
                      f"{r['calibration_ms']} ms")
        ref = load_dataset("ghost", runs[0]["path"])
        for r in runs[1:]:
            got = load_dataset("ghost", r["path"])
            r["bit_identical_to_first"] = all(np.array_equal(got.arrays[k], ref.arrays[k]) for k in ref.arrays)
        runs[0]["bit_identical_to_first"] = True
        for r in runs:
            r.pop("path")
    speedups = {}
    for backend in backends:
        rs = {r["workers"]: r for r in runs if r["backend"] == backend}
        base = rs[min(rs)]
        speedups[backend] = {str(w): round(base["wall_s"] / r["wall_s"], 2) for w, r in sorted(rs.items())}
    for backend, sp in speedups.items():
        print(f"speed-up {backend}: " + ", ".join(f"{w} workers {v}x" for w, v in sp.items()))
    report = {"benchmark": "bench_scale", "what": "ghost dataset generation, 1 vs 2 workers",
              "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                          "python": platform.python_version(), "processor": platform.processor()},
              "calibration_ms": round(cal_before, 1), "other_processes_before": others_before,
              "runs": runs, "speedup": speedups}
    if "ray" in backends:
        report["projection"] = projection(runs)
        p = report["projection"]
        print(f"projection: {p['episodes']} ghost episodes on {p['cores']} cores ~{p['projected_wall_s']:.0f} s "
              f"({p['projected_speedup_vs_1_worker']}x one worker)")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

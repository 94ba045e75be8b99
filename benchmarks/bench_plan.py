"""Benchmark ``plan(obs)``: latency (median, p95, p99, max, stage split), statuses and memory of the
default :class:`~hybrid_planner.planner.Planner` against the configuration it replaces, in one process.

Observations: every phase start (t = 0) of an episode set (default ``test``, see
``docs/evaluation.md`` → Protocol): the arm where the expert's phase begins, the other arm's first
row and, for the place and retract phases, its last 3 rows of the phase before (as the executor
gives them). The configurations are timed alternately on each observation, so that the machine's
drift hits both alike. Torch runs on 1 thread (batch-1 sampling). Closed-loop calls are timed by
the results runs (``scripts/make_results.sh``); this covers the t = 0 calls.

* ``default`` — ``Planner()``: the linear proposal (IK goal + minimum-jerk), ``"auto"`` forecast,
  90 ms deadline, 8-step receding horizon, reachable-set flag.
* ``default-transformer`` — the same with the shipped joint transformer proposing.
* ``library-before`` — the safe configuration before (session 4): ``Planner(policy="joint-transformer",
  forecast="library", deadline_s=None, horizon_steps=None, reachable_steps=0)``.

Beside every absolute time the JSON has the time of a fixed calibration workload (twenty 256 x 256
float64 matrix products on one thread): machines of this kind differ up to 4x in dense-math speed.
Peak memory is measured in a fresh subprocess that builds ``Planner()`` and plans 21 calls.

    python benchmarks/bench_plan.py                       # test split, JSON to benchmarks/results/plan.json
    python benchmarks/bench_plan.py --set fresh --n 20
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from calibration import calibration_ms  # noqa: E402  (the shared workload)

RESULTS = Path(__file__).resolve().parent / "results"

CONFIGS = {
    "default": {},
    "default-transformer": {"policy": "joint-transformer"},
    "library-before": {"policy": "joint-transformer", "forecast": "library", "deadline_s": None, "horizon_steps": None,
                       "reachable_steps": 0},
}


def observations(set_name: str, n: int | None):
    """Observations at t = 0 of every phase of the set's episodes."""
    from hybrid_planner import Observation
    from hybrid_planner.evaluation.config import EvalConfig
    from hybrid_planner.evaluation.episodes import FRESH_SETS, load_episode_set

    cfg = EvalConfig(ghost_placement=FRESH_SETS[set_name].placement) if set_name in FRESH_SETS else EvalConfig()
    eps, desc = load_episode_set(set_name, n, cfg)
    out = []
    for ep in eps:
        for ph in range(3):
            q0 = ep.reference_q[ph, 0] if ep.reference_q is not None else ep.q_start
            before = ep.ghost_spheres[ph - 1][-3:] if ph else None
            base = Observation.from_parts(joints=q0[None], target=ep.targets[ph], ghost_spheres=ep.ghost_spheres[ph][:1])
            out.append(Observation(0, base.joints, base.ee_pose, base.target, base.ghost_spheres, base.panda_spheres,
                                   ghost_before=before))
    return out, desc


def stats(x) -> dict:
    x = np.asarray(x, dtype=float) * 1e3
    return {"median_ms": float(np.median(x)), "p95_ms": float(np.percentile(x, 95)),
            "p99_ms": float(np.percentile(x, 99)), "max_ms": float(x.max()), "mean_ms": float(x.mean())}


def peak_rss_mb(n_calls: int = 21) -> float:
    """Peak RSS (MB) of a fresh process that imports only what a user of ``plan`` needs, builds
    ``Planner()`` and plans ``n_calls`` t = 0 calls (observations from the dataset's histories; the
    evaluation package, PyBullet and this benchmark's own imports stay out of the figure). The peak is
    the kernel's ``VmHWM`` of the new process (``ru_maxrss`` would carry the forking parent's over)."""
    code = (
        "import resource\n"
        "from hybrid_planner import Observation, Planner\n"
        "from hybrid_planner.datasets import load_dataset\n"
        "ds = load_dataset('collision_avoidance')\n"
        "eps = [int(e) for e in ds.split('eval')[:%d]]\n"
        "p = Planner()\n"
        "[p.plan(Observation.from_history(ds.history(e, ph, t=0))) for e in eps for ph in range(3)]\n"
        "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')]\n"
        "print(float(hwm[0].split()[1]) / 1024.0 if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)\n"
    ) % max(1, n_calls // 3)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--set", default="test", help="episode set (docs/evaluation.md → Protocol)")
    ap.add_argument("--n", type=int, default=None, help="first n episodes of the set (default all)")
    ap.add_argument("--configs", default=",".join(CONFIGS), help=f"comma-separated, of {sorted(CONFIGS)}")
    ap.add_argument("--json", default=str(RESULTS / "plan.json"))
    ap.add_argument("--no-rss", action="store_true", help="skip the peak-memory subprocess")
    args = ap.parse_args(argv)
    names = [c for c in args.configs.split(",") if c]
    bad = [c for c in names if c not in CONFIGS]
    if bad:
        ap.error(f"unknown configs {bad}; choose from {sorted(CONFIGS)}")

    import torch

    from hybrid_planner import Planner

    torch.set_num_threads(1)
    obs, desc = observations(args.set, args.n)
    planners = {}
    build_s = {}
    for c in names:
        t0 = time.perf_counter()
        planners[c] = Planner(**CONFIGS[c])
        build_s[c] = time.perf_counter() - t0
    for p in planners.values():  # warm-up: compile, caches, OSQP workspaces
        p.plan(obs[0])
    rows = {c: [] for c in names}
    cal = [calibration_ms()]
    t_all = time.perf_counter()
    for i, o in enumerate(obs):
        order = names if i % 2 == 0 else names[::-1]
        for c in order:
            t0 = time.perf_counter()
            r = planners[c].plan(o)
            wall = time.perf_counter() - t0
            rows[c].append({"wall_s": wall, "status": r.status, "certified": r.certified, "safe": r.safe,
                            "forecast": r.forecast, "reachable_safe": r.reachable_safe, "out_of_time": r.out_of_time,
                            **{k: v for k, v in r.timings.items()}})
        if i % 25 == 24:
            cal.append(calibration_ms())
            print(f"  {i + 1}/{len(obs)} observations, {time.perf_counter() - t_all:.0f} s", file=sys.stderr)
    cal.append(calibration_ms())
    out = {"set": args.set, "episodes_description": desc, "observations": len(obs), "torch_threads": 1,
           "calibration_ms": {"median": float(np.median(cal)), "min": float(np.min(cal)), "max": float(np.max(cal))},
           "load_average": os.getloadavg(), "python": platform.python_version(), "machine": platform.machine(),
           "configs": {}}
    for c in names:
        rs = rows[c]
        stages = {k: stats([r[k] for r in rs]) for k in rs[0] if k.endswith("_s") and k != "wall_s"}
        statuses = {}
        for r in rs:
            statuses[r["status"]] = statuses.get(r["status"], 0) + 1
        out["configs"][c] = {
            "settings": {k: v for k, v in CONFIGS[c].items()}, "build_s": build_s[c], "wall": stats([r["wall_s"] for r in rs]),
            "stages": stages, "statuses": statuses,
            "certified_fraction": float(np.mean([r["certified"] for r in rs])),
            "safe_fraction": float(np.mean([r["safe"] for r in rs])),
            "out_of_time_fraction": float(np.mean([r["out_of_time"] for r in rs])),
            "reachable_safe_fraction": float(np.mean([r["reachable_safe"] is True for r in rs])),
            "forecasts": sorted({r["forecast"] for r in rs}),
        }
    if "default" in names:
        d = out["configs"]["default"]["wall"]
        for other in names:
            if other != "default":
                base = out["configs"][other]["wall"]
                out[f"ratio_default_over_{other}"] = {k: d[k] / base[k] for k in ("median_ms", "p99_ms", "max_ms")}
    for c in names:  # the strict flag, computed on access after the timed calls
        out["configs"][c]["reachable_safe_fraction"] = float(np.mean([r["reachable_safe"] is True for r in rows[c]]))
    if not args.no_rss:
        out["peak_rss_mb_default"] = peak_rss_mb()
    for c in names:
        w = out["configs"][c]["wall"]
        print(f"{c:14s} median {w['median_ms']:6.1f}  p95 {w['p95_ms']:6.1f}  p99 {w['p99_ms']:6.1f}  max {w['max_ms']:6.1f} ms"
              f"  certified {out['configs'][c]['certified_fraction']:.1%}  safe {out['configs'][c]['safe_fraction']:.1%}"
              f"  (calibration {out['calibration_ms']['median']:.1f} ms)")
    if "peak_rss_mb_default" in out:
        print(f"peak RSS of Planner() + 21 calls: {out['peak_rss_mb_default']:.0f} MB")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The hard benchmark (issue 14, item 4): blocked straight paths, detours in >= 2 classes.

Plans the shipped problems of :mod:`hybrid_planner.evaluation.hard` (place phases from rest whose
straight joint path penetrates a parked ghost, the bar, or both with a gap between them; each with
verified witness detours in two classes) once each, at t = 0, with:

* ``minjerk+refine`` — ``Planner(policy="linear")``: IK + minimum-jerk proposal, QP refinement;
* ``diffusion+refine`` — ``Planner(policy=MODEL)``: one diffusion sample, refined;
* ``best-of-N+refine`` — ``Planner(policy=MODEL, n_samples=N, select="score")``: N samples in one
  batched call, scored against the forecast (:mod:`hybrid_planner.proposal_scoring`), refined best first.

Every planner uses the default deadline (90 ms, ``--deadline none`` for none), the ``committed``
forecast (the ghost is parked and says so: its plan is to stay), the bar as ``static_obstacles`` where
the problem has it, and — by default — the **whole phase** as its collision horizon
(``--horizon 8`` for the planner's receding default: a t = 0 plan is then only checked for 8 steps,
in which a minimum-jerk start barely moves, so it would certify without resolving the block).
Reported per method: certified rate (all, per family), the crossing class of each certified plan
(:func:`~hybrid_planner.evaluation.hard.crossing_class`), plan time median and p99 (ms), and the
calibration workload's ms beside them (``benchmarks/calibration.py``). Torch and BLAS on 1 thread.

    python benchmarks/bench_hard.py                          # test split (24 problems), N = 8
    python benchmarks/bench_hard.py --split validation --n-best 4 8 16
    python benchmarks/bench_hard.py --deadline none          # what each start reaches without a deadline
    python benchmarks/bench_hard.py --split validation --runtime onnx --steps 5 --n-best 4 8 16
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from calibration import calibration_ms  # noqa: E402  (the shared workload)

RESULTS = Path(__file__).resolve().parent / "results"


def _planners(method: str, model: str, n: int, deadline, horizon, runtime: str = "torch", steps=None) -> dict:
    """{has_bar: Planner} for one method (the diffusion policy sampled by ``runtime`` in ``steps`` DDIM steps)."""
    from hybrid_planner.evaluation.hard import bar_spheres
    from hybrid_planner.planner import Planner
    from hybrid_planner.policies import load_policy

    kw = dict(forecast="committed", deadline_s=deadline, horizon_steps=horizon, reachable_steps=0)
    if method == "minjerk+refine":
        kw.update(policy="linear")
    elif method == "diffusion+refine":
        kw.update(policy=load_policy(model, runtime=runtime, num_inference_steps=steps))
    else:
        kw.update(policy=load_policy(model, runtime=runtime, num_inference_steps=steps), n_samples=n, select="score")
    return {False: Planner(**kw), True: Planner(static_obstacles=np.asarray(bar_spheres()), **kw)}


def stats_ms(x) -> dict:
    x = 1e3 * np.asarray(x, dtype=float)
    return {"median": float(np.median(x)), "p99": float(np.percentile(x, 99)), "max": float(x.max())}


def run_method(name: str, planners: dict, problems: list, warm) -> dict:
    from hybrid_planner.evaluation.hard import crossing_class

    for has_bar, pl in planners.items():  # the cold start (numba, torch's first call) on a validation problem
        w = next((p for p in warm if p.has_bar == has_bar), warm[0])
        pl.warmup(w.observation())
        for _ in range(2):  # let the stage-cost estimates see real calls
            pl.plan(w.observation())
    rows = []
    for p in problems:
        pl = planners[p.has_bar]
        res = pl.plan(p.observation())
        cls = crossing_class(res.q, p.obstacles()) if res.certified else None
        rows.append({"problem": p.problem_id, "family": p.family, "certified": bool(res.certified),
                     "safe": bool(res.safe), "status": res.status, "class": cls, "total_s": res.timings["total_s"],
                     "timings_ms": {k: 1e3 * v for k, v in res.timings.items()}, "candidate": int(res.candidate),
                     "out_of_time": bool(res.out_of_time)})
    fams = sorted({r["family"] for r in rows})
    return {"method": name, "problems": len(rows),
            "certified_rate": float(np.mean([r["certified"] for r in rows])),
            "certified_by_family": {f: float(np.mean([r["certified"] for r in rows if r["family"] == f])) for f in fams},
            "classes": {c: sum(str(r["class"]) == c for r in rows) for c in sorted({str(r["class"]) for r in rows})},
            "time_ms": stats_ms([r["total_s"] for r in rows]),
            "statuses": {s: sum(r["status"] == s for r in rows) for s in sorted({r["status"] for r in rows})},
            "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--split", default="test", choices=("validation", "test"))
    ap.add_argument("--model", default="joint-transformer", help="the diffusion policy (a shipped checkpoint name)")
    ap.add_argument("--n-best", type=int, nargs="+", default=[8], help="N of best-of-N (several: one row each)")
    ap.add_argument("--deadline", default="default", help="seconds, 'default' (Planner's) or 'none'")
    ap.add_argument("--horizon", default="none", help="collision horizon in steps, or 'none' (the whole phase)")
    ap.add_argument("--limit", type=int, default=None, help="only the first LIMIT problems")
    ap.add_argument("--runtime", default="torch", choices=("torch", "onnx"), help="what samples the diffusion policy")
    ap.add_argument("--steps", type=int, default=None, help="DDIM steps of the diffusion policy (default its 10)")
    ap.add_argument("--methods", nargs="+", default=["minjerk+refine", "diffusion+refine", "best-of-N+refine"])
    ap.add_argument("--out", default=str(RESULTS / "hard.json"))
    args = ap.parse_args(argv)

    from hybrid_planner.evaluation.hard import load_hard_problems
    from hybrid_planner.evaluation.planners import set_torch_threads
    from hybrid_planner.planner import DEFAULT_DEADLINE_S

    set_torch_threads(1)
    deadline = DEFAULT_DEADLINE_S if args.deadline == "default" else (None if args.deadline == "none"
                                                                      else float(args.deadline))
    horizon = None if args.horizon == "none" else int(args.horizon)
    problems = load_hard_problems(args.split)[:args.limit]
    warm = load_hard_problems("validation")[:3]
    cal = [calibration_ms()]
    results = []
    t_all = time.perf_counter()
    for method in args.methods:
        for n in (args.n_best if method == "best-of-N+refine" else [1]):
            name = method.replace("N", str(n)) if method == "best-of-N+refine" else method
            r = run_method(name, _planners(method, args.model, n, deadline, horizon, args.runtime, args.steps),
                           problems, warm)
            r["n_samples"] = n
            results.append(r)
            cal.append(calibration_ms())
            fam = ", ".join(f"{f} {100 * v:.0f} %" for f, v in r["certified_by_family"].items())
            print(f"{name:22s} certified {100 * r['certified_rate']:5.1f} % ({fam}); plan ms median "
                  f"{r['time_ms']['median']:.0f} / p99 {r['time_ms']['p99']:.0f}; classes {r['classes']}; "
                  f"calibration {cal[-1]:.1f} ms", flush=True)
    base = next((r for r in results if r["method"] == "minjerk+refine"), None)
    if base is not None:
        for r in results:
            r["certified_points_vs_minjerk"] = 100 * (r["certified_rate"] - base["certified_rate"])
            r["median_ratio_vs_minjerk"] = r["time_ms"]["median"] / base["time_ms"]["median"]
    out = {"benchmark": "bench_hard", "split": args.split, "problems": len(problems), "model": args.model,
           "runtime": args.runtime, "inference_steps": args.steps,
           "deadline_s": deadline, "horizon_steps": horizon, "forecast": "committed",
           "calibration_ms": cal, "calibration_median_ms": float(np.median(cal)),
           "load_avg": list(os.getloadavg()), "wall_s": time.perf_counter() - t_all, "results": results}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"calibration {np.median(cal):.1f} ms (median of {len(cal)}); load {os.getloadavg()[0]:.1f}; "
          f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

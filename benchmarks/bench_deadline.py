"""Benchmark the time bound: how far ``refine(..., deadline=...)``, ``RefineConfig(max_time_s=...)`` and
``Planner(deadline_s=...)`` run past their budget (issue 15, target: overrun <= 10 % of the budget
+ 5 ms at p99).

Problems (seeded, :mod:`hybrid_planner.refinement.crafted`): ``easy`` — the minimum-jerk proposal with
the other Panda 1.5 m further away (certified as proposed); ``hard`` — the other Panda reaching into
the proposal's path, planned from the phase start and from steps 4 and 11 (``q_executed``); ``many``
— the hard problem plus static random spheres near the arm (0.5–4 cm, in front of it) up to
``MAX_OBSTACLE_SPHERES`` obstacle spheres per step in all. Budgets 5–250 ms. ``refine`` runs each
problem with an absolute ``deadline`` and, on its own cached refiner per budget, with
``RefineConfig(max_time_s=...)``; ``Planner.plan`` (linear proposal, the default ``"auto"`` forecast,
receding horizon) plans observations of the same problems at t = 0, 5 and 12, with and without
1,000 static obstacle spheres. Every call is timed around the call (``time.perf_counter``);
overrun = wall - budget (CPU time beside it: wall - CPU is time the shared machine kept the call waiting). The numba kernels are compiled before the timed calls (one untimed call
with few and one with many obstacle spheres); everything else a first call pays (a new QP shape,
OSQP's set-up) is timed.

Beside the absolute numbers the JSON has the time of the shared calibration workload
(``calibration.py``: machines of this kind differ up to 4x) and the load average: the 2 cores of the
development machine are shared, and a bound that holds there under load holds on a quiet machine.

    python benchmarks/bench_deadline.py                    # JSON to benchmarks/results/deadline.json
    python benchmarks/bench_deadline.py --rounds 1 --quick # a smaller set (budgets 5, 20, 80 ms)
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # fair timings on a shared machine

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from calibration import calibration_ms  # noqa: E402  (the shared workload)

RESULTS = Path(__file__).resolve().parent / "results"
BUDGETS_MS = (5, 10, 20, 50, 100, 250)
QUICK_BUDGETS_MS = (5, 20, 80)


def static_cloud(n: int, seed: int) -> np.ndarray:
    """(n, 4) static spheres in front of the arm (x 0.3..0.9 m, |y| <= 0.6 m, z 0..1 m, r 0.5..4 cm)."""
    rng = np.random.default_rng(seed)
    return rng.uniform([0.3, -0.6, 0.0, 0.005], [0.9, 0.6, 1.0, 0.04], (n, 4))


def refine_problems(n_seeds: int, many: tuple[int, ...]) -> list[dict]:
    """The refine problems: dicts with id, kind, proposal, obstacles, q_executed, target_pose."""
    from hybrid_planner.refinement.crafted import crafted_problem
    from hybrid_planner.refinement.scp import MAX_OBSTACLE_SPHERES

    out = []
    for i in range(n_seeds):
        p = crafted_problem(2000 + i)
        far = p.obstacles.copy()
        far[..., 0] += 1.5
        out.append(dict(id=f"easy-{i}", kind="easy", proposal=p.proposal, obstacles=far, q_executed=None,
                        target_pose=p.target_pose))
        for nf in (1, 5, 12):
            out.append(dict(id=f"hard-{i}-n{nf}", kind="hard", proposal=p.proposal, obstacles=p.obstacles,
                            q_executed=None if nf == 1 else p.proposal[:nf], target_pose=p.target_pose))
        for total in many:
            n = min(total, MAX_OBSTACLE_SPHERES) - p.obstacles.shape[1]
            cloud = np.broadcast_to(static_cloud(n, 7 * i + n), (p.obstacles.shape[0], n, 4))
            out.append(dict(id=f"many{total}-{i}", kind="many", n_obstacles=n + p.obstacles.shape[1],
                            proposal=p.proposal, obstacles=np.concatenate([p.obstacles, cloud], axis=1),
                            q_executed=None, target_pose=p.target_pose))
    return out


def plan_observations(n_seeds: int) -> list[tuple[str, object]]:
    from hybrid_planner import Observation
    from hybrid_planner.refinement.crafted import crafted_problem

    out = []
    for i in range(n_seeds):
        p = crafted_problem(3000 + i)
        for t in (0, 5, 12):
            out.append((f"crafted-{i}-t{t}", Observation.from_parts(joints=p.proposal[:t + 1], target=p.target_pose,
                                                                    ghost_spheres=p.obstacles[:t + 1])))
    return out


def stats(over_s: np.ndarray, budgets_s: np.ndarray) -> dict:
    """Overrun statistics (ms) and the target check: p99 of the overrun <= 10 % of the budget + 5 ms
    (per budget), and over all calls p99 of (overrun - 10 % of the budget) <= 5 ms."""
    if over_s.size == 0:
        return {}
    excess = over_s - 0.1 * budgets_s
    out = {"calls": int(over_s.size), "overrun_ms": {"median": 1e3 * float(np.median(over_s)),
                                                     "p99": 1e3 * float(np.quantile(over_s, 0.99)),
                                                     "max": 1e3 * float(np.max(over_s))},
           "excess_over_10pct_ms": {"median": 1e3 * float(np.median(excess)),
                                    "p99": 1e3 * float(np.quantile(excess, 0.99)), "max": 1e3 * float(np.max(excess))}}
    per = {}
    for b in np.unique(budgets_s):
        sel = budgets_s == b
        o = over_s[sel]
        p99 = float(np.quantile(o, 0.99))
        per[f"{b * 1e3:g}"] = {"calls": int(sel.sum()), "median_ms": 1e3 * float(np.median(o)), "p99_ms": 1e3 * p99,
                              "max_ms": 1e3 * float(np.max(o)), "limit_ms": 1e3 * (0.1 * b + 0.005),
                              "met": bool(p99 <= 0.1 * b + 0.005)}
    out["per_budget"] = per
    out["target_met"] = bool(all(v["met"] for v in per.values()) and np.quantile(excess, 0.99) <= 0.005)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3, help="crafted problems per kind")
    ap.add_argument("--rounds", type=int, default=2, help="times every (problem, budget) is run")
    ap.add_argument("--quick", action="store_true", help=f"budgets {QUICK_BUDGETS_MS} ms, fewer problems")
    ap.add_argument("--no-plan", action="store_true", help="refine only")
    ap.add_argument("--no-reference", action="store_true", help="skip the unbudgeted reference call per problem")
    ap.add_argument("--json", default=str(RESULTS / "deadline.json"))
    args = ap.parse_args(argv)

    from hybrid_planner import Planner
    from hybrid_planner.planner import LinearInterpolationPolicy
    from hybrid_planner.refine import RefineConfig, refine

    budgets = QUICK_BUDGETS_MS if args.quick else BUDGETS_MS
    many = (1000, 2048) if args.quick else (500, 1000, 2048)
    probs = refine_problems(max(1, args.seeds - (1 if args.quick else 0)), many)
    cal = [calibration_ms()]
    print(f"calibration {cal[0]:.1f} ms, load average {os.getloadavg()}", flush=True)

    # compile the numba kernels (few and many obstacle spheres) before timing anything
    for p in (probs[1], next(q for q in probs if q["kind"] == "many")):
        refine(p["proposal"], p["obstacles"], target_pose=p["target_pose"], q_executed=p["q_executed"])

    reference = {}
    if not args.no_reference:  # what each problem gives without a budget (certified? how long?)
        for p in probs:
            t0 = time.perf_counter()
            r = refine(p["proposal"], p["obstacles"], q_executed=p["q_executed"], target_pose=p["target_pose"])
            reference[p["id"]] = {"wall_ms": 1e3 * (time.perf_counter() - t0), "certified": bool(r.certified),
                                  "iterations": int(r.iterations), "status": r.status}
        print("no budget: " + ", ".join(f"{k} {v['wall_ms']:.0f} ms {'certified' if v['certified'] else v['status']}"
                                        for k, v in reference.items()), flush=True)
    rows = []
    t_bench = time.perf_counter()
    for rnd in range(args.rounds):
        for p in probs:
            for b_ms in budgets:
                b = b_ms / 1e3
                for mode in ("deadline", "max_time_s"):
                    c0 = time.process_time()
                    if mode == "deadline":
                        t0 = time.perf_counter()
                        r = refine(p["proposal"], p["obstacles"], q_executed=p["q_executed"],
                                   target_pose=p["target_pose"], deadline=t0 + b)
                    else:
                        cfg = RefineConfig(max_time_s=b)
                        t0 = time.perf_counter()
                        r = refine(p["proposal"], p["obstacles"], q_executed=p["q_executed"],
                                   target_pose=p["target_pose"], config=cfg)
                    wall = time.perf_counter() - t0
                    cpu = time.process_time() - c0
                    rows.append({"what": f"refine:{mode}", "problem": p["id"], "kind": p["kind"], "round": rnd,
                                 "n_obstacles": int(p["obstacles"].shape[1]), "budget_ms": b_ms, "wall_ms": 1e3 * wall,
                                 "cpu_ms": 1e3 * cpu,
                                 "overrun_ms": 1e3 * (wall - b), "certified": bool(r.certified),
                                 "safe": bool(r.collision_free and r.within_limits), "out_of_time": bool(r.out_of_time),
                                 "iterations": int(r.iterations), "status": r.status})
        print(f"refine round {rnd}: {len(rows)} calls, {time.perf_counter() - t_bench:.0f} s", flush=True)
    cal.append(calibration_ms())

    if not args.no_plan:
        obs = plan_observations(max(1, args.seeds - 1))
        cloud = static_cloud(1000, 99)
        planners = {}
        for b_ms in budgets:
            for static in (False, True):
                planners[(b_ms, static)] = Planner(policy=LinearInterpolationPolicy(), deadline_s=b_ms / 1e3,
                                                   static_obstacles=cloud if static else None)
        next(iter(planners.values())).plan(obs[0][1])  # numba kernels of the reachable check etc.
        t_plan = time.perf_counter()
        for rnd in range(args.rounds):
            for name, o in obs:
                for (b_ms, static), pl in planners.items():
                    b = b_ms / 1e3
                    c0 = time.process_time()
                    t0 = time.perf_counter()
                    res = pl.plan(o)
                    wall = time.perf_counter() - t0
                    cpu = time.process_time() - c0
                    rows.append({"what": "plan", "problem": name + ("+1000static" if static else ""),
                                 "kind": "plan-static" if static else "plan", "round": rnd,
                                 "n_obstacles": int(res.obstacles.shape[1]) + (1000 if static else 0),
                                 "budget_ms": b_ms, "wall_ms": 1e3 * wall, "cpu_ms": 1e3 * cpu,
                                 "overrun_ms": 1e3 * (wall - b),
                                 "certified": bool(res.certified), "safe": bool(res.safe),
                                 "out_of_time": bool(res.out_of_time), "status": res.status,
                                 "timings_ms": {k: 1e3 * v for k, v in res.timings.items()}})
            print(f"plan round {rnd}: {time.perf_counter() - t_plan:.0f} s", flush=True)
        cal.append(calibration_ms())

    summary = {}
    for what in sorted({r["what"] for r in rows}):
        sel = [r for r in rows if r["what"] == what]
        over = np.array([r["overrun_ms"] for r in sel]) / 1e3
        bud = np.array([r["budget_ms"] for r in sel]) / 1e3
        s = stats(over, bud)
        s["certified_fraction"] = {f"{b:g}": float(np.mean([r["certified"] for r in sel if r["budget_ms"] == b]))
                                   for b in budgets}
        s["by_kind"] = {k: stats(np.array([r["overrun_ms"] for r in sel if r["kind"] == k]) / 1e3,
                                 np.array([r["budget_ms"] for r in sel if r["kind"] == k]) / 1e3)
                        for k in sorted({r["kind"] for r in sel})}
        for v in s["by_kind"].values():
            v.pop("per_budget", None)
        over_limit = [r for r in sel if r["overrun_ms"] > 0.1 * r["budget_ms"] + 5.0]
        s["over_limit_calls"] = len(over_limit)
        s["over_limit_calls_waiting_ms"] = [round(r["wall_ms"] - r["cpu_ms"], 1) for r in over_limit]
        summary[what] = s
    refine_rows = [r for r in rows if r["what"].startswith("refine")]
    summary["refine:all"] = stats(np.array([r["overrun_ms"] for r in refine_rows]) / 1e3,
                                  np.array([r["budget_ms"] for r in refine_rows]) / 1e3)
    # the same on CPU time: what the code did, without the time the shared machine kept it waiting
    summary["refine:all_cpu"] = stats(np.array([r["cpu_ms"] - r["budget_ms"] for r in refine_rows]) / 1e3,
                                      np.array([r["budget_ms"] for r in refine_rows]) / 1e3)
    out = {"benchmark": "deadline", "command": "python benchmarks/bench_deadline.py " + " ".join(argv or sys.argv[1:]),
           "target": "overrun = wall - budget; p99 <= 10 % of the budget + 5 ms (issue 15)",
           "budgets_ms": list(budgets), "rounds": args.rounds,
           "calibration_ms": {"median": float(np.median(cal)), "min": float(np.min(cal)), "max": float(np.max(cal)),
                              "all": cal},
           "load_average_end": os.getloadavg(), "python": platform.python_version(), "machine": platform.machine(),
           "wall_s": time.perf_counter() - t_bench, "summary": summary, "no_budget_reference": reference,
           "calls": rows}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1))
    print(f"\ncalibration {np.median(cal):.1f} ms (min {np.min(cal):.1f}, max {np.max(cal):.1f}); "
          f"load average {os.getloadavg()}")
    for what, s in summary.items():
        if not s:
            continue
        o, e = s["overrun_ms"], s["excess_over_10pct_ms"]
        print(f"{what:18s} {s['calls']:4d} calls  overrun median {o['median']:7.1f}  p99 {o['p99']:6.1f}  max "
              f"{o['max']:6.1f} ms   p99 of (overrun - 10 % budget) {e['p99']:5.1f} ms   target met: {s['target_met']}"
              + (f"   over the limit: {s['over_limit_calls']} (wall - cpu ms: {s['over_limit_calls_waiting_ms'][:8]})"
                 if s.get("over_limit_calls") else ""))
        for b, v in s.get("per_budget", {}).items():
            cf = s.get("certified_fraction", {}).get(b)
            print(f"    budget {b:>4s} ms: p99 {v['p99_ms']:6.1f} / limit {v['limit_ms']:5.1f} ms, max {v['max_ms']:6.1f}"
                  f"  {'met' if v['met'] else 'NOT met'}" + ("" if cf is None else f"   certified {100 * cf:.0f} %"))
    print(f"JSON: {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

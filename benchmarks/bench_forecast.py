"""Benchmark: how well each forecast predicts the ghost, and how long it takes.

On the evaluation episodes of the shipped collision-avoidance dataset, at steps t = 0, 8, 16, 24 of
every phase (where the executor replans), each forecast sees the ghost's spheres up to t (and the
8 steps before the phase, as the executor gives them) and predicts the next ``--lookahead`` steps.
The error of one prediction is the worst sphere's distance to the nearest predicted sphere centre
over those steps (m): a union forecast (``library``) is scored by its best member per sphere.
``static`` is the baseline; the table prints each forecast's median error relative to it.

The ``library`` forecast's default library holds out the ghost recordings that the evaluation split
replays, so no episode here is in it.

Usage: ``python benchmarks/bench_forecast.py [--episodes 40] [--lookahead 8] [--json benchmarks/results/forecast.json]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

from hybrid_planner.evaluation.episodes import episodes_from_dataset
from hybrid_planner.forecast import make_forecast
from hybrid_planner.robot.limits import STEPS_PER_PHASE


def worst_sphere_error(pred: np.ndarray, truth: np.ndarray) -> float:
    """max over steps and true spheres of the distance to the nearest predicted centre (m).

    pred: (H, P * N, 4) predicted spheres (P members of a union), truth: (H, N, 4)."""
    N = truth.shape[1]
    P = pred.shape[1] // N
    members = pred.reshape(pred.shape[0], P, N, 4)[..., :3]  # (H, P, N, 3)
    d = np.linalg.norm(members - truth[:, None, :, :3], axis=-1).min(axis=1)  # (H, N)
    return float(d.max())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=40, help="evaluation episodes (101 = all)")
    ap.add_argument("--lookahead", type=int, default=8, help="steps predicted and scored (the replan interval)")
    ap.add_argument("--before", type=int, default=8, help="steps of the previous phase the forecast sees")
    ap.add_argument("--forecasts", default="static,constant_velocity,library")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    if args.lookahead < 1 or args.episodes < 1:
        ap.error("--episodes and --lookahead must be >= 1")
    names = [s for s in args.forecasts.split(",") if s]
    eps = episodes_from_dataset(limit=args.episodes)
    t0 = time.perf_counter()
    forecasts = {n: make_forecast(n) for n in names}
    build_s = time.perf_counter() - t0
    errors = {n: [] for n in names}
    times = {n: [] for n in names}
    T = STEPS_PER_PHASE
    for ep in eps:
        full = ep.ghost_spheres.reshape(-1, *ep.ghost_spheres.shape[2:])
        for ph in range(3):
            for t in (0, 8, 16, 24):
                g = ph * T + t
                lo = max(0, ph * T - args.before) if ph > 0 else ph * T
                seen = full[lo:g + 1]
                truth = full[g + 1:g + 1 + args.lookahead]
                H = truth.shape[0]
                for n, f in forecasts.items():
                    s0 = time.perf_counter()
                    pred = f(seen, seen.shape[0] + H)
                    times[n].append(time.perf_counter() - s0)
                    errors[n].append(worst_sphere_error(pred[seen.shape[0]:], truth))
    base = float(np.median(errors[names[0]]))
    rows = []
    print(f"{len(eps)} episodes, {len(errors[names[0]])} predictions of {args.lookahead} steps "
          f"(baseline: {names[0]})\n")
    print("| forecast | median m | p90 m | p99 m | max m | median / baseline | ms per call |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for n in names:
        e = np.asarray(errors[n])
        row = {"forecast": n, "median_m": float(np.median(e)), "p90_m": float(np.percentile(e, 90)),
               "p99_m": float(np.percentile(e, 99)), "max_m": float(e.max()),
               "ratio_to_baseline": float(np.median(e)) / base if base > 0 else None,
               "median_ms": 1e3 * float(np.median(times[n]))}
        rows.append(row)
        print(f"| {n} | {row['median_m']:.3f} | {row['p90_m']:.3f} | {row['p99_m']:.3f} | {row['max_m']:.3f} | "
              f"{row['ratio_to_baseline']:.2f} | {row['median_ms']:.2f} |")
    print(f"\n(building the forecasts took {build_s:.1f} s: the library is made once per process)")
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as fh:
            json.dump({"benchmark": "forecast", "episodes": len(eps), "lookahead_steps": args.lookahead,
                       "before_steps": args.before, "baseline": names[0], "rows": rows,
                       "build_s": build_s, "machine": {"python": platform.python_version(),
                                                       "cpus": os.cpu_count()}}, fh, indent=1)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""How the default's proposal, horizon and deadline were chosen: a closed-loop grid on the
**validation** half of the eval split (``docs/evaluation.md`` → Protocol; never the test half or the
fresh sets), the table of docs/refinement.md → The real-time default.

Each row runs the 50 validation episodes in PyBullet (as ``bench_closed_loop.py`` does) with one
setting changed; the rows run one after another (a deadline's outcome depends on the machine, so
nothing else should run meanwhile: the calibration time is printed beside every row).

    python benchmarks/tune_default.py                    # the whole grid (about 20 min on 2 cores)
    python benchmarks/tune_default.py --rows linear-8-80,transformer-8-80 --n 10
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_closed_loop import evaluate, pct  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def grid() -> dict:
    """Row name -> {model, forecast, kwargs}: proposal x horizon (None: whole phase) x deadline (s)."""
    rows = {}
    for model, tag in (("joint-transformer", "transformer"), ("linear", "linear")):
        for horizon in (None, 8, 10, 12, 16):
            for deadline in (None, 0.08):
                if model == "joint-transformer" and horizon in (10, 12):
                    continue
                name = f"{tag}-{'phase' if horizon is None else horizon}-{'none' if deadline is None else round(deadline * 1e3)}"
                rows[name] = {"model": model, "forecast": "auto",
                              "kwargs": {"horizon_steps": horizon, "deadline_s": deadline}}
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    g = grid()
    ap.add_argument("--rows", default=",".join(g), help=f"comma-separated, of {list(g)}")
    ap.add_argument("--n", type=int, default=None, help="first n validation episodes (default all 50)")
    ap.add_argument("--out", default="runs/tune_default")
    ap.add_argument("--json", default=str(RESULTS / "tune_default.json"))
    args = ap.parse_args(argv)
    names = [r for r in args.rows.split(",") if r]
    bad = [r for r in names if r not in g]
    if bad:
        ap.error(f"unknown rows {bad}; choose from {list(g)}")
    out = []
    for name in names:
        print(f"== {name}", file=sys.stderr, flush=True)
        r = evaluate(name, "validation", args.n, Path(args.out), True, g[name])
        out.append(r)
        lat, cf, fe = r["latency_ms"]["all"], r["collision_free"], r["final_error_mm"]
        print(f"{name:22s} spheres {pct(cf['substep']['spheres'])} meshes {pct(cf['substep']['meshes'])} (substeps) | "
              f"final error {fe['mean_free_targets']:.1f} mm | ms {lat['median']:.0f} / {lat['p99']:.0f} / {lat['max']:.0f} | "
              f"statuses {r['plan_statuses']} | calibration {min(r['calibration_ms']):.1f} ms", flush=True)
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"set": "validation", "rows": out}, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

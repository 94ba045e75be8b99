"""How the default's proposal, horizon and deadline were chosen: a closed-loop grid on the
**validation** half of the eval split (``docs/evaluation.md`` → Protocol; never the test half or the
fresh sets), the table of docs/refinement.md → The real-time default.

Each row runs the 50 validation episodes in PyBullet (as ``bench_closed_loop.py`` does) with one
setting changed; the rows run one after another (a deadline's outcome depends on the machine, so
nothing else should run meanwhile: the calibration time is printed beside every row).

    python benchmarks/tune_default.py                    # the whole grid (about 20 min on 2 cores)
    python benchmarks/tune_default.py --rows linear-8-80,transformer-8-80 --n 10

Since session 6 the default is tuned on a larger validation pool: the validation half and the first
200 episodes of each fresh *validation* set (unseen seeds, fresh ghost motions; they share nothing
with the test half or the fresh test sets), 450 episodes in all::

    python benchmarks/tune_default.py --grid session7 --sets validation,fresh_validation,fresh_validation_rotate180 --n-fresh 200

Session 8 (the stop planned one call ahead; docs/refinement.md → Session 8)::

    python benchmarks/tune_default.py --grid session8 --sets validation,fresh_validation,fresh_validation_rotate180 --n-fresh 200

Session 9 (the mend's extension past the deadline; docs/refinement.md → Session 9; about 30 min)::

    python benchmarks/tune_default.py --grid session9 --sets validation,fresh_validation,fresh_validation_rotate180 --n-fresh 200

Session 10 (the stop verified before the search where none is planned; docs/refinement.md → Session 10)::

    python benchmarks/tune_default.py --grid session10 --sets validation,fresh_validation,fresh_validation_rotate180 --n-fresh 200

Session 11 (the running plan checked between replans; docs/refinement.md → Session 11)::

    python benchmarks/tune_default.py --grid session11 --sets validation,fresh_validation,fresh_validation_rotate180 --n-fresh 200

Session 12 (stopped phases resumed between replans; docs/refinement.md → Session 12)::

    python benchmarks/tune_default.py --grid session12 --rows resume-60ms,resume-75ms,resume-90ms --sets validation,fresh_validation,fresh_validation_rotate180 --n-fresh 100

Session 13 (a provably occupied target stops the refinement at its first safe plan; docs/refinement.md →
Session 13)::

    python benchmarks/tune_default.py --grid session13 --sets validation,fresh_validation,fresh_validation_rotate180 --n-fresh 100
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


def session7_grid() -> dict:
    """The default (linear, auto, horizon 8, 90 ms) and one change each, for the session-7 retuning."""
    base = {"model": "linear", "forecast": "auto", "kwargs": {}}
    rows = {"default": base}
    for extra_mm in (10, 20):
        rows[f"plan-margin-extra-{extra_mm}mm"] = {**base, "refine": {"plan_margin_extra_m": extra_mm / 1e3}}
    rows["stop-extension-40ms"] = {**base, "kwargs": {"stop_extension_s": 0.04}}
    return rows


def session8_grid() -> dict:
    """The default with the stop planned one call ahead (session 8) against it switched off and a
    smaller reserve for it."""
    base = {"model": "linear", "forecast": "auto", "kwargs": {}}
    return {"default": base,
            "no-contingency": {**base, "kwargs": {"contingency": False}},
            "planned-stop-reserve-12ms": {**base, "kwargs": {"planned_stop_reserve_s": 0.012}}}


def session9_grid() -> dict:
    """The mend's extension past the deadline (session 9) against session 8's default and the larger
    reserves that were measured beside it."""
    base = {"model": "linear", "forecast": "auto", "kwargs": {}}
    return {"default": base,
            "session8-default": {**base, "kwargs": {"mend_extension_s": 0.0}},
            "planned-stop-reserve-40ms": {**base, "kwargs": {"mend_extension_s": 0.0, "planned_stop_reserve_s": 0.04}},
            "both-reserves-40ms": {**base, "kwargs": {"mend_extension_s": 0.0, "planned_stop_reserve_s": 0.04,
                                                      "stop_reserve_s": 0.04}}}


def session10_grid() -> dict:
    """The stop verified before the search on calls with no stop planned for them (session 10) against
    it switched off (session 9's default) and a shorter budget for it."""
    base = {"model": "linear", "forecast": "auto", "kwargs": {}}
    return {"default": base,
            "session9-default": {**base, "kwargs": {"stop_first_s": None}},
            "stop-first-25ms": {**base, "kwargs": {"stop_first_s": 0.025}},
            "stop-first-extends": {**base, "kwargs": {"stop_first_extends": True}},
            "planned-stop-first": {**base, "kwargs": {"planned_stop_first": True}},
            "planned-stop-after": {**base, "kwargs": {"planned_stop_first": False}}}


def session11_grid() -> dict:
    """The default planner with the running plan checked at every step between replans
    (``Planner.monitor``; an early replan when it is no longer clear: ``EvalConfig(monitor=True)``, the
    evaluation's default since) against the thesis's loop (plans only every 8 steps; row ``default``, the
    default loop of the session-10 code)."""
    base = {"model": "linear", "forecast": "auto", "kwargs": {}}
    return {"default": {**base, "eval": {"monitor": False}},
            "default-monitor": {**base, "eval": {"monitor": True, "resume": False}}}


def session12_grid() -> dict:
    """Phases that a stop (or a path short of an occupied target) left short, resumed between replans
    (``Planner.resume`` at every step while the running plan is safe but not certified:
    ``EvalConfig(resume=True)``, the evaluation's default since) with two budgets, against the session-11
    loop (monitored, not resumed)."""
    base = {"model": "linear", "forecast": "auto", "kwargs": {}}
    return {"monitor": {**base, "eval": {"monitor": True, "resume": False}},
            "resume-60ms": {**base, "kwargs": {"resume_s": 0.06}, "eval": {"monitor": True, "resume": True}},
            "resume-75ms": {**base, "kwargs": {"resume_s": 0.075}, "eval": {"monitor": True, "resume": True}},
            "resume-90ms": {**base, "kwargs": {"resume_s": 0.09}, "eval": {"monitor": True, "resume": True}},
            # the same as resume-75ms, run at the code that checks a plan to the phase's end once its horizon
            # would leave only the last step unchecked (planner.END_TAIL_STEPS; the rows above ran before it)
            "end-checked": {**base, "eval": {"monitor": True, "resume": True}}}


def session13_grid() -> dict:
    """Calls whose target the forecast provably occupies (``target_blocked``: no plan that reaches it can be
    certified) stopped at their first safe plan (``RefineConfig(stop_when_blocked_safe=True)``), against
    refining their approach on to the deadline (the session-12 default)."""
    base = {"model": "linear", "forecast": "auto", "kwargs": {}, "eval": {"monitor": True, "resume": True}}
    return {"refine-to-deadline": {**base, "refine": {"stop_when_blocked_safe": False}},
            "blocked-safe": {**base, "refine": {"stop_when_blocked_safe": True}},
            # the plan calls stop at the first safe plan, the resume tries refine their approach to their
            # budget (Planner.resume never settles: getting closer is what a try is for)
            "blocked-safe-plan": {**base, "refine": {"stop_when_blocked_safe": True}},
            # a call that found nothing safe (not even its stop) may take 20 ms more for a verified stop
            "stop-extension-20ms": {**base, "kwargs": {"stop_extension_s": 0.02}}}


GRIDS = {"session5": grid, "session7": session7_grid, "session8": session8_grid, "session9": session9_grid,
         "session10": session10_grid, "session11": session11_grid, "session12": session12_grid,
         "session13": session13_grid}
VALIDATION_SETS = ("validation", "fresh_validation", "fresh_validation_rotate180")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--grid", default="session5", choices=tuple(GRIDS), help="which grid of rows")
    ap.add_argument("--rows", default=None, help="comma-separated rows of the grid (default: all)")
    ap.add_argument("--sets", default="validation", help=f"comma-separated, of {VALIDATION_SETS} (validation only)")
    ap.add_argument("--n", type=int, default=None, help="first n validation episodes (default all 50)")
    ap.add_argument("--n-fresh", type=int, default=200, help="first n episodes of each fresh validation set")
    ap.add_argument("--out", default="runs/tune_default")
    ap.add_argument("--json", default=None, help="default benchmarks/results/tune_default[_<grid>].json")
    args = ap.parse_args(argv)
    g = GRIDS[args.grid]()
    names = [r for r in (args.rows or ",".join(g)).split(",") if r]
    bad = [r for r in names if r not in g]
    if bad:
        ap.error(f"unknown rows {bad}; choose from {list(g)}")
    sets = [x for x in args.sets.split(",") if x]
    if not sets or any(x not in VALIDATION_SETS for x in sets):
        ap.error(f"--sets: choose from {VALIDATION_SETS} (settings are never tuned on test sets)")
    json_path = Path(args.json or RESULTS / ("tune_default.json" if args.grid == "session5"
                                             else f"tune_default_{args.grid}.json"))
    out = []
    for name in names:
        for set_name in sets:
            print(f"== {name} on {set_name}", file=sys.stderr, flush=True)
            n = args.n if set_name == "validation" else args.n_fresh
            # the grids before session 11 ran in the thesis's loop (no monitor: EvalConfig's default then)
            row_cfg = g[name] if "eval" in g[name] else {**g[name], "eval": {"monitor": False}}
            r = evaluate(name, set_name, n, Path(args.out), True, row_cfg)
            r["row"] = name
            out.append(r)
            lat, cf, fe = r["latency_ms"]["all"], r["collision_free"], r["final_error_mm"]
            print(f"{name:22s} {set_name:28s} spheres {pct(cf['substep']['spheres'])} meshes "
                  f"{pct(cf['substep']['meshes'])} (substeps) | final error {fe['mean_free_targets']:.1f} mm | ms "
                  f"{lat['median']:.0f} / {lat['p99']:.0f} / {lat['max']:.0f} | statuses {r['plan_statuses']} | "
                  f"early replans {r.get('early_replans', 0)} | least sphere distance "
                  f"{100 * r['min_sphere_distance_m']:.2f} cm | calibration {min(r['calibration_ms']):.1f} ms", flush=True)
            json_path.parent.mkdir(parents=True, exist_ok=True)
            json_path.write_text(json.dumps({"grid": args.grid, "sets": sets, "rows": out}, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

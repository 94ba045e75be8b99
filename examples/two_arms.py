"""Two real Pandas, both planned (issue 18): coordinated against the sequential and independent baselines.

    python examples/two_arms.py                                   # 3 episodes, every mode (~1-2 min)
    python examples/two_arms.py --episodes 500 --workers 2 --json out.json   # the issue's measurement

Each episode: both Pandas (``rotate_180``, 1 m apart) do pick, place, retract drawn from the scene
areas (seed ``--seed + i``), driven in PyBullet. ``coordinated``: each arm planned against the
other's committed plan, priority and the conflict / deadlock rule; ``sequential``: one arm moves while
the other holds; ``independent``: each arm planned with the best forecast of the other (no committed
plan). Prints one table and the targets; ``--json`` writes everything (per-episode metrics included).
``--html`` writes a Meshcat page of the first coordinated episode (needs the ``viz`` extra).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

COLUMNS = [("mode", "mode", "{}"), ("episodes", "eps", "{}"), ("arm_collision_episodes", "arm coll", "{}"),
           ("sphere_substep_collision_episodes", "sph sub", "{}"), ("mesh_substep_collision_episodes", "mesh sub", "{}"),
           ("scene_collision_episodes", "scene", "{}"), ("finished_episodes", "finished", "{}"),
           ("tasks_failed", "failed", "{}"), ("throughput_per_min", "tasks/min", "{:.1f}"),
           ("waiting_s_per_episode", "wait s/ep", "{:.1f}"), ("retreats", "retreats", "{}"),
           ("mean_pos_err_mm", "err mm", "{:.1f}"), ("jerk_violations_curobo", "jerk>500", "{}"),
           ("round_ms_median", "round med", "{:.0f}"), ("round_ms_p99", "round p99", "{:.0f}"),
           ("plans_safe", "safe", "{}"), ("plans", "plans", "{}")]


def table(summary: dict) -> str:
    heads = [h for _, h, _ in COLUMNS]
    rows = []
    for row in summary.values():
        cells = []
        for key, _, fmt in COLUMNS:
            v = row.get(key)
            cells.append("-" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v))
        rows.append(cells)
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(heads)]
    line = lambda cells: " ".join(c.rjust(w) for c, w in zip(cells, widths))  # noqa: E731
    return "\n".join([line(heads), line(["-" * w for w in widths])] + [line(r) for r in rows])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--modes", default="coordinated,sequential,independent")
    ap.add_argument("--no-mesh", action="store_true", help="skip the exact-mesh checks (faster)")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--html", help="write a Meshcat page of the first coordinated episode here")
    args = ap.parse_args(argv)

    from hybrid_planner.two_arm.experiment import run_experiment

    modes = tuple(m.strip() for m in args.modes.split(",") if m.strip())
    t0 = time.perf_counter()

    def progress(k, n):
        print(f"\r  episode {k}/{n} ({time.perf_counter() - t0:.0f} s)", end="", file=sys.stderr, flush=True)

    res = run_experiment(args.episodes, modes=modes, seed=args.seed, workers=args.workers, mesh=not args.no_mesh,
                         progress=progress)
    print(file=sys.stderr)
    print(f"two Pandas, rotate_180 1 m apart, {args.episodes} episodes (seeds {args.seed}..{args.seed + args.episodes - 1}),"
          f" {args.workers} worker(s), {res['settings']['wall_s']:.0f} s wall")
    print(table(res["summary"]))
    print("\ncolumns: arm coll = episodes with any arm-arm contact (spheres or meshes, steps or 5 ms substeps); "
          "sph sub / mesh sub = the substep checks alone;\nscene = table plane / static obstacles; failed = tasks not "
          "completed after 3 attempts; tasks/min = task phases completed (both arms) per simulated minute;\n"
          "wait = s an arm waited or executed a verified stop; round = ms of one replan round (all plans of both "
          "arms); safe = plans collision-free\nand within limits against the other arm's actual committed plan "
          "(independent: against its forecast).")
    print("\ntargets (coordinated):")
    for name, (value, met) in res["targets"].items():
        v = f"{value:.2f}" if isinstance(value, float) else str(value)
        print(f"  {'met    ' if met else 'NOT met'}  {name}: {v}")
    if args.json:
        from pathlib import Path

        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json + ".tmp"
        with open(tmp, "w") as f:
            json.dump(res, f, indent=1, default=float)
        os.replace(tmp, args.json)
        print(f"\nwrote {args.json}")
    if args.html:
        from hybrid_planner.two_arm import run_episode, sample_two_arm_tasks, TwoArmConfig
        from hybrid_planner.viz.two_arm import write_two_arm_html

        rec = run_episode(sample_two_arm_tasks(args.seed), TwoArmConfig(mode="coordinated"))
        write_two_arm_html(rec, args.html)
        print(f"wrote {args.html}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

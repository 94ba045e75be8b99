"""Best-of-N (issue 14, item 3): success and time against N, raw and refined.

For N in ``--n`` (default 1, 4, 8, 16) the diffusion policy draws N proposals in one batched call and
:mod:`hybrid_planner.proposal_scoring` ranks them against the planner's forecast:

* ``raw``: ``Planner(policy=MODEL, refine=False, n_samples=N, select="score", top_k=1)`` — the
  best-scored sample is executed as it is (only certified, never changed);
* ``refined``: ``Planner(policy=MODEL, n_samples=N, select="score")`` — refined best first within the
  default 90 ms deadline (N = 1 is the plain diffusion + refine planner).

Two parts:

* ``open`` (default, a few minutes): every phase of the episode set at t = 0 (the pick phase from the
  episode's start, later phases from the expert's end of the previous one), one plan call each, the
  ``auto`` forecast. Per call: the chosen plan checked against the ghost's **true** motion (sphere model,
  every step of the phase: collision-free or not), certified, final target error, and the times (total,
  sampling, scoring) — median and p99.
* ``closed`` (``--closed-loop``): the closed-loop evaluation in PyBullet (``run_config``: replan every 8
  steps) on ``--episodes`` episodes: collision-free episodes under spheres and meshes at the substeps,
  plan-call latency median / p99.

Settings are not tuned here; run on ``--set validation`` to choose anything, report ``--set test``.
The calibration workload's ms (``benchmarks/calibration.py``) is printed and stored beside every time.
Torch and BLAS on 1 thread.

    python benchmarks/bench_best_of_n.py --set validation --phases 30          # open loop, quick
    python benchmarks/bench_best_of_n.py --set test                           # open loop, all test phases
    python benchmarks/bench_best_of_n.py --set test --closed-loop --episodes 20

Session 11: the raw closed loop against N, the policy sampled by ONNX Runtime with fewer DDIM steps
(``--runtime onnx --steps 3``; accuracy cost of fewer steps: docs/policies.md), validation first::

    python benchmarks/bench_best_of_n.py --set validation --closed-loop --no-open --modes raw --runtime onnx --steps 3 --n 1 16 64 128 --episodes 50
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


def planner_kwargs(mode: str, n: int) -> dict:
    kw = dict(n_samples=n, select="score" if n > 1 else "order", reachable_steps=0)
    if mode == "raw":
        kw.update(refine=False, top_k=1, deadline_s=None)
    return kw


def phase_starts(episodes) -> list:
    """(episode, phase, q_start (7,)) for every phase: the episode's start, then the expert's phase ends."""
    out = []
    for ep in episodes:
        for ph in range(3):
            if ph == 0:
                q0 = ep.q_start
            elif ep.reference_q is not None:
                q0 = ep.reference_q[ph - 1, -1]
            else:
                continue
            out.append((ep, ph, np.asarray(q0, dtype=float)))
    return out


def true_clearance(q: np.ndarray, ghost: np.ndarray, checker) -> float:
    """Least sphere clearance (m) of plan ``q (34, 7)`` against the true ghost ``(34, 61, 4)`` at every step."""
    return float(np.min(checker.min_clearance(q, ghost, check_limits=False)))


def stats_ms(x) -> dict:
    x = 1e3 * np.asarray(x, dtype=float)
    return {"median": float(np.median(x)), "p99": float(np.percentile(x, 99)), "mean": float(x.mean())}


def make_policy(model: str, runtime: str, steps: int | None):
    """The shipped policy ``model`` sampled by ``runtime`` with ``steps`` DDIM steps (None: its own)."""
    from hybrid_planner.policies import load_policy

    return load_policy(model, runtime=runtime, num_inference_steps=steps)


def open_loop(model: str, ns: list, modes: list, set_name: str, n_phases: int | None, policy=None) -> list:
    from hybrid_planner.config_check import ConfigurationChecker
    from hybrid_planner.evaluation.episodes import load_episode_set
    from hybrid_planner.observation import Observation
    from hybrid_planner.planner import Planner

    eps, _ = load_episode_set(set_name)
    starts = phase_starts(eps)[:n_phases]
    checker = ConfigurationChecker()
    rows = []
    for mode in modes:
        for n in ns:
            pl = Planner(policy=model if policy is None else policy, **planner_kwargs(mode, n))
            ep0, ph0, q00 = starts[0]
            warm_obs = Observation.from_parts(q00, ep0.targets[ph0], ep0.ghost_spheres[ph0, 0])
            pl.warmup(warm_obs)
            pl.plan(warm_obs)
            cal0 = calibration_ms()
            rec = []
            for ep, ph, q0 in starts:
                obs = Observation.from_parts(q0, ep.targets[ph], ep.ghost_spheres[ph, 0])
                res = pl.plan(obs)
                d = true_clearance(res.q, ep.ghost_spheres[ph], checker)
                rec.append((d >= 0.0, bool(res.certified), res.timings["total_s"], res.timings.get("diffusion_s", 0.0),
                            res.timings.get("score_s", 0.0), res.certificate.target_pos_err_m if res.certificate else np.nan))
            a = np.array(rec, dtype=float)
            row = {"mode": mode, "n": n, "calls": len(rec), "collision_free_vs_truth": float(a[:, 0].mean()),
                   "certified": float(a[:, 1].mean()), "target_err_mm_median": float(1e3 * np.nanmedian(a[:, 5])),
                   "total_ms": stats_ms(a[:, 2]), "sample_ms": stats_ms(a[:, 3]), "score_ms": stats_ms(a[:, 4]),
                   "calibration_ms": [cal0, calibration_ms()]}
            rows.append(row)
            print(f"open {mode:7s} N={n:2d}: collision-free vs truth {100 * row['collision_free_vs_truth']:5.1f} %, "
                  f"certified {100 * row['certified']:5.1f} %, plan ms median {row['total_ms']['median']:.0f} / p99 "
                  f"{row['total_ms']['p99']:.0f} (sample {row['sample_ms']['median']:.0f}, score "
                  f"{row['score_ms']['median']:.1f}), calibration {np.median(row['calibration_ms']):.1f} ms", flush=True)
    return rows


def closed_loop(model: str, ns: list, modes: list, set_name: str, n_eps: int | None, out_dir: Path,
                policy=None) -> list:
    from hybrid_planner.evaluation.config import EvalConfig
    from hybrid_planner.evaluation.episodes import FRESH_SETS, load_episode_set
    from hybrid_planner.evaluation.planners import PlannerAdapter
    from hybrid_planner.evaluation.run import run_config
    from hybrid_planner.planner import Planner

    placement = FRESH_SETS[set_name].placement if set_name in FRESH_SETS else "mirror_x"
    cfg = EvalConfig(ghost_placement=placement)
    eps, desc = load_episode_set(set_name, n_eps, cfg)
    rows = []
    for mode in modes:
        for n in ns:
            kw = planner_kwargs(mode, n)
            refine = kw.pop("refine", True)
            pl = Planner(policy=model if policy is None else policy, refine=refine, forecast="auto",
                         spheres=eps[0].sphere_model, **kw)
            pl.warmup()
            planner = PlannerAdapter(pl, name=model, refine=refine, forecast="auto" if refine else None)
            cal0 = calibration_ms()
            run = run_config(f"best-of-{n}-{mode}", planner, eps, cfg, out_dir=out_dir / set_name, resume=False,
                             progress=False, source=desc)
            s = run.summary
            ms = np.asarray(run.arrays["plan_ms"], dtype=float)
            ms = ms[np.isfinite(ms)]
            cf = s["collision_free"]["substep"]
            pos = np.asarray(run.arrays["pos_err_m"])
            row = {"mode": mode, "n": n, "set": set_name, "episodes": len(eps), "collision_free_substep": cf,
                   "collision_free_per_step": s["collision_free"]["per_step"],
                   "final_error_mm": {"mean": float(1e3 * pos.mean()), "median": float(1e3 * np.median(pos))},
                   "plan_ms": {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99))},
                   "certified_fraction": s.get("certified_fraction"), "calibration_ms": [cal0, calibration_ms()],
                   "wall_s": run.wall_s}
            rows.append(row)
            print(f"closed {mode:7s} N={n:3d} {set_name}: collision-free (substeps) spheres {100 * cf['spheres']:.1f} % / "
                  f"meshes {100 * cf['meshes']:.1f} %, final error mean {row['final_error_mm']['mean']:.0f} mm, plan ms "
                  f"median {row['plan_ms']['median']:.0f} / p99 {row['plan_ms']['p99']:.0f}, calibration "
                  f"{np.median(row['calibration_ms']):.1f} ms", flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="joint-transformer")
    ap.add_argument("--n", type=int, nargs="+", default=[1, 4, 8, 16])
    ap.add_argument("--modes", nargs="+", default=["raw", "refined"], choices=("raw", "refined"))
    ap.add_argument("--set", default="validation", help="episode set (validation, test, fresh, ...)")
    ap.add_argument("--phases", type=int, default=None, help="open loop: only the first PHASES phases")
    ap.add_argument("--closed-loop", action="store_true", help="also the closed loop in PyBullet")
    ap.add_argument("--episodes", type=int, default=10, help="closed loop: the first EPISODES of each set (0: all)")
    ap.add_argument("--no-open", action="store_true", help="skip the open-loop part")
    ap.add_argument("--runtime", default="torch", choices=("torch", "onnx"), help="the policy's sampling runtime")
    ap.add_argument("--steps", type=int, default=None, help="DDIM steps (default: the checkpoint's, 10)")
    ap.add_argument("--sets", default=None, help="closed loop: comma-separated sets (default --set)")
    ap.add_argument("--out", default=str(RESULTS / "best_of_n.json"))
    args = ap.parse_args(argv)

    from hybrid_planner.evaluation.planners import set_torch_threads

    set_torch_threads(1)
    t0 = time.perf_counter()
    policy = make_policy(args.model, args.runtime, args.steps)
    out = {"benchmark": "bench_best_of_n", "model": args.model, "set": args.set, "n": args.n,
           "runtime": args.runtime, "steps": args.steps,
           "calibration_ms_start": calibration_ms(), "load_avg_start": list(os.getloadavg())}
    if not args.no_open:
        out["open_loop"] = open_loop(args.model, args.n, args.modes, args.set, args.phases, policy)
    if args.closed_loop:
        out["closed_loop"] = []
        for set_name in (args.sets or args.set).split(","):
            out["closed_loop"] += closed_loop(args.model, args.n, args.modes, set_name, args.episodes or None,
                                              Path("runs") / "bench_best_of_n", policy)
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    out["load_avg_end"] = list(os.getloadavg())
    out["wall_s"] = time.perf_counter() - t0
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"load {os.getloadavg()[0]:.1f}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

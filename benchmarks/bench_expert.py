"""Expert optimiser speed: time per phase by QP solver and obstacle setting, as ratios to PIQP.

Phases: pick / place / retract of seeded ghost-recording episodes (bar + random sphere) and,
with ``--ghost``, collision-avoidance phases against a moving ghost from the shipped ghost
dataset in both obstacle modes. Every solver plans the same phases in this process.

    python benchmarks/bench_expert.py --episodes 3 --solvers piqp clarabel osqp --json bench_expert.json
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _phases(n_episodes: int, seed: int):
    from hybrid_planner.datasets.generate import _Context, default_config
    from hybrid_planner.scenes import home_ee_pose, sample_static_sphere, sample_target

    cfg = default_config("ghost", 1)
    ctx = _Context(cfg)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_episodes):
        sphere = sample_static_sphere(cfg.scene, rng)
        static = np.concatenate([ctx.static, sphere[None]])
        out.append(("pick", sample_target(cfg.scene.pick_area, rng), static))
        out.append(("place", sample_target(cfg.scene.place_area, rng), static))
        out.append(("retract", home_ee_pose(ctx.robot), static))
    return out


def run(n_episodes: int, solvers, seed: int = 0, with_ghost: bool = False) -> dict:
    from hybrid_planner.expert import ExpertConfig, plan_phase
    from hybrid_planner.robot import HOME_Q

    phases = _phases(n_episodes, seed)
    results = {}
    for solver in solvers:
        cfg = ExpertConfig(qp_solver=solver)
        times, iters, ok = [], [], 0
        q_start = np.array(HOME_Q)
        for name, target, static in phases:
            t0 = time.perf_counter()
            r = plan_phase(q_start, target, static_obstacles=static, config=cfg, seed=1,
                           ik_seed_q=HOME_Q if name == "retract" else q_start)
            times.append(time.perf_counter() - t0)
            iters.append(r.iterations)
            ok += int(r.success)
            q_start = r.q[-1] if r.success else np.array(HOME_Q)
        results[solver] = {"phases": len(phases), "success": ok, "mean_s": float(np.mean(times)),
                           "median_s": float(np.median(times)), "max_s": float(np.max(times)),
                           "mean_iterations": float(np.mean(iters))}
    if with_ghost:
        results.update(_ghost_modes(n_episodes, seed))
    base = results[solvers[0]]["mean_s"]
    for k, v in results.items():
        v["ratio_to_" + solvers[0]] = v["mean_s"] / base
    return results


def _ghost_modes(n_episodes: int, seed: int) -> dict:
    from hybrid_planner.datasets.generate import _Context, default_config
    from hybrid_planner.expert import ExpertConfig, plan_phase
    from hybrid_planner.robot import HOME_Q
    from hybrid_planner.scenes import sample_ghost_offset, sample_target

    cfg = default_config("collision_avoidance", 2, n_eval=1)
    ctx = _Context(cfg)
    rng = np.random.default_rng(seed)
    out = {}
    jobs = []
    for _ in range(n_episodes):
        g = ctx.ghost_spheres(int(rng.integers(ctx.ghost.episodes)), sample_ghost_offset(cfg.scene, rng))
        jobs.append((sample_target(cfg.scene.pick_area, rng), g[:34]))
    for mode in ("static_initial", "time_indexed"):
        times = []
        for target, moving in jobs:
            t0 = time.perf_counter()
            plan_phase(HOME_Q, target, moving_obstacles=moving, obstacle_mode=mode, config=ExpertConfig(), seed=1)
            times.append(time.perf_counter() - t0)
        out[f"ghost_{mode}"] = {"phases": len(jobs), "mean_s": float(np.mean(times)), "median_s": float(np.median(times)),
                                "max_s": float(np.max(times))}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--solvers", nargs="+", default=["piqp", "clarabel", "osqp"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ghost", action="store_true", help="also time collision-avoidance phases (needs the ghost dataset)")
    ap.add_argument("--json", default="bench_expert.json")
    args = ap.parse_args(argv)
    res = run(args.episodes, args.solvers, args.seed, args.ghost)
    for k, v in res.items():
        print(f"{k:22s} mean {v['mean_s']:.3f} s  median {v['median_s']:.3f} s  max {v['max_s']:.3f} s  "
              f"ratio {v['ratio_to_' + args.solvers[0]]:.2f}")
    with open(args.json, "w") as fh:
        json.dump({"episodes": args.episodes, "results": res}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

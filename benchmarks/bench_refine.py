"""Benchmark the QP refinement: certified rate, time, warm vs cold start, OSQP rho reset, backends.

Data sources (``--source``):

* ``expert-eval`` — the phases of the evaluation episodes of the collision-avoidance dataset
  (or, while no dataset is installed, ``--synthetic`` episodes built like the evaluation's
  synthetic ones), each planned by the expert *ghost-unaware* (obstacle mode ``static_initial``:
  the ghost frozen where it stands at the phase start); the plans that then collide with the
  moving ghost are refined against its true motion (the oracle). Expert plans are cached in
  ``--cache-dir`` (default ``~/.cache/hybrid_planner/bench_refine``).
* ``diffusion`` — raw proposals of a shipped policy (``--model``) at t = 0 of the same phases.
* ``crafted`` — :mod:`hybrid_planner.refinement.crafted` problems (a ghost reaching into the
  minimum-jerk path), for when the datasets are not generated yet.
* ``auto`` (default) — ``expert-eval``.

For every problem the proposal is refined (warm start) and, with the same solver, a cold start
from the minimum-jerk joint interpolation between the phase start and the proposal's last step;
the ratio of their times is reported. Times are wall clock (``time.perf_counter``) of the whole
``refine`` call, the fastest of ``--repeat`` rounds per problem; CPU time (``time.process_time``)
is reported beside them because this machine's 2 cores are shared with other work (the load
average is recorded).

    python benchmarks/bench_refine.py                      # auto source, JSON to benchmarks/results/refine.json
    python benchmarks/bench_refine.py --source crafted --problems 60 --backend-problems 20
    python benchmarks/bench_refine.py --source expert-eval --episodes 101
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # fair timings on a shared machine

import argparse
import hashlib
import json
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybrid_planner.robot.collision import signed_distances
from hybrid_planner.robot.limits import STEPS_PER_PHASE
from hybrid_planner.refine import SOLVER_CHOICES, RefineConfig, Refiner
from hybrid_planner.refinement.crafted import crafted_problem, min_jerk
from hybrid_planner.robot import load_panda
from hybrid_planner.robot.spheres import load_sphere_model
from hybrid_planner.robot.sphere_kinematics import sphere_positions

RESULTS = Path(__file__).resolve().parent / "results"


@dataclass
class Problem:
    """One phase to refine: proposal (34, 7), obstacles (34, N, 4), target (7,), an id."""

    proposal: np.ndarray
    obstacles: np.ndarray
    target: np.ndarray
    ident: str


# ---------------------------------------------------------------------------- sources
def crafted_source(n: int, seed: int = 1000) -> tuple[list[Problem], dict]:
    probs = []
    for i in range(n):
        p = crafted_problem(seed + i)
        probs.append(Problem(p.proposal, p.obstacles, p.target_pose, f"crafted-{seed + i}"))
    return probs, {"source": "crafted", "seed": seed, "note": "the ghost reaches into the minimum-jerk path; "
                   "the proposal is that path, so the warm/cold ratio is 1 by construction"}


def _dataset(path):
    from hybrid_planner.datasets import load_dataset

    return load_dataset("collision_avoidance", path=path) if path else load_dataset("collision_avoidance")


def _phase_obstacles(pd) -> np.ndarray:
    ghost = np.asarray(pd.ghost_spheres, dtype=float)
    st = np.asarray(pd.static_obstacles, dtype=float).reshape(-1, 4)
    if st.shape[0]:
        ghost = np.concatenate([ghost, np.broadcast_to(st, (ghost.shape[0],) + st.shape)], axis=1)
    return ghost


def eval_episodes(path, episodes: int | None, synthetic: int, seed: int):
    """(EvalEpisodes, description): the dataset's eval split (``path`` or the installed file), else synthetic."""
    from hybrid_planner.evaluation.episodes import episodes_from_dataset, synthetic_episodes

    try:
        ds = _dataset(path)
    except (ImportError, FileNotFoundError, ValueError):
        ds = None
    if ds is not None:
        eps = episodes_from_dataset(ds, limit=episodes)
        return eps, {"episodes_from": f"dataset {ds.path}", "eval_split": int(len(ds.split("eval")))}
    if path:
        raise FileNotFoundError(f"no collision-avoidance dataset at {path}")
    n = episodes or synthetic
    print(f"  no collision-avoidance dataset installed: building {n} synthetic episodes (scenes + IK + expert)",
          flush=True)
    return synthetic_episodes(n, seed), {"episodes_from": f"synthetic (seed {seed})"}


def expert_eval_source(path, episodes: int | None, cache_dir: Path, synthetic: int = 20,
                       seed: int = 0) -> tuple[list[Problem], dict]:
    """Ghost-unaware expert plans of the eval phases that collide with the moving ghost."""
    from hybrid_planner.expert import plan_phase

    eps, where = eval_episodes(path, episodes, synthetic, seed)
    robot, spheres = load_panda(), load_sphere_model("panda")
    key = hashlib.sha1(json.dumps([where, [int(e.episode_id) for e in eps],
                                   [float(e.ghost_spheres.sum()) for e in eps]]).encode()).hexdigest()[:12]
    cache = cache_dir / f"expert_static_initial_{key}.npz"
    if cache.is_file():
        z = np.load(cache)
        plans, ok = z["q"], z["ok"]
    else:
        plans = np.full((len(eps), 3, STEPS_PER_PHASE, 7), np.nan)
        ok = np.zeros((len(eps), 3), dtype=bool)
        t0 = time.perf_counter()
        for a, ep in enumerate(eps):
            for ph in range(3):
                start = ep.reference_q[ph][0] if ep.reference_q is not None else ep.q_start
                res = plan_phase(start, ep.targets[ph], moving_obstacles=ep.ghost_spheres[ph],
                                 obstacle_mode="static_initial", seed=int(ep.episode_id) * 3 + ph, robot=robot,
                                 sphere_model=spheres)
                if res.q is not None and res.success:
                    plans[a, ph], ok[a, ph] = res.q, True
            print(f"  expert (ghost-unaware) episode {a + 1}/{len(eps)}  {time.perf_counter() - t0:.0f} s", flush=True)
        cache_dir.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(cache, q=plans, ok=ok)
    probs, n_collide, n_margin = [], 0, 0
    for a, ep in enumerate(eps):
        for ph in range(3):
            if not ok[a, ph]:
                continue
            obs = np.asarray(ep.ghost_spheres[ph], dtype=float)
            d = signed_distances(sphere_positions(robot, spheres, plans[a, ph], check_limits=False), obs).min()
            n_margin += int(d < RefineConfig().margin_m)
            if d < 0.0:
                n_collide += 1
                probs.append(Problem(np.clip(plans[a, ph], robot.limits.q_min, robot.limits.q_max), obs,
                                     np.asarray(ep.targets[ph], dtype=float), f"ep{int(ep.episode_id)}-ph{ph}"))
    meta = {"source": "expert-eval", **where, "episodes": len(eps), "phases": 3 * len(eps),
            "expert_succeeded": int(ok.sum()), "colliding_with_moving_ghost": n_collide,
            "closer_than_margin": n_margin, "obstacles": "the ghost's true motion (oracle)", "expert_cache": str(cache)}
    return probs, meta


def diffusion_source(path, episodes: int | None, model: str, policy_path=None) -> tuple[list[Problem], dict]:
    """Raw proposals of a policy (shipped, or a checkpoint folder) at t = 0 of the eval phases,
    refined against the true ghost."""
    import torch

    from hybrid_planner.policies import load_policy

    ds = _dataset(path)
    eps = ds.split("eval")[:episodes] if episodes is not None else ds.split("eval")
    policy = load_policy(model, path=policy_path) if policy_path else load_policy(model)
    robot = load_panda()
    probs = []
    for ep in eps:
        for ph in range(3):
            pd = ds.phase(int(ep), ph)
            prop = policy.sample(ds.history(int(ep), ph, 0), 1, torch.Generator().manual_seed(int(ep) * 3 + ph))
            q = np.asarray(getattr(prop, "joints", prop))[0]
            q[0] = pd.q[0]
            probs.append(Problem(np.clip(q, robot.limits.q_min, robot.limits.q_max), _phase_obstacles(pd), pd.target,
                                 f"ep{int(ep)}-ph{ph}"))
    return probs, {"source": "diffusion", "model": model, "policy_path": str(policy_path) if policy_path else "shipped",
                   "dataset": str(ds.path), "eval_episodes": int(len(eps))}


# ---------------------------------------------------------------------------- measurement
def run(refiner: Refiner, probs: list[Problem], cold: bool = False, repeat: int = 1) -> dict:
    """Refine every problem ``repeat`` times (all problems per round); per problem the fastest round's
    wall and CPU time count (the usual defence against a shared machine's load). Results are
    deterministic, so every round returns the same plan."""
    rows = [None] * len(probs)
    for _ in range(max(1, repeat)):
        for i, p in enumerate(probs):
            prop = min_jerk(p.proposal[0], p.proposal[-1], p.proposal.shape[0]) if cold else p.proposal
            c0 = time.process_time()
            t0 = time.perf_counter()
            r = refiner.refine(prop, p.obstacles, target_pose=p.target)
            wall = time.perf_counter() - t0
            cpu = time.process_time() - c0
            row = {"id": p.ident, "status": r.status, "certified": r.certified, "wall_s": wall, "cpu_s": cpu,
                   "iterations": r.iterations, "qp_s": float(sum(r.solve_times_s)),
                   "min_clearance_m": r.min_clearance_m, "proposal_certified": r.proposal_certified,
                   "target_blocked": r.target_blocked, "target_ik_clear": r.target_ik_clear}
            if rows[i] is None:
                rows[i] = row
            else:
                for k in ("wall_s", "cpu_s", "qp_s"):
                    rows[i][k] = min(rows[i][k], row[k])
    return summarise(rows)


def summarise(rows: list[dict]) -> dict:
    if not rows:
        return {"n": 0}
    wall = np.array([r["wall_s"] for r in rows]) * 1e3
    cpu = np.array([r["cpu_s"] for r in rows]) * 1e3
    qp = np.array([r["qp_s"] for r in rows]) * 1e3
    it = np.array([r["iterations"] for r in rows])
    cert = np.array([r["certified"] for r in rows])
    statuses = {}
    for r in rows:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    blocked = np.array([bool(r.get("target_blocked")) for r in rows])
    no_ik = np.array([r.get("target_ik_clear") is False for r in rows])
    return {"n": len(rows), "certified_rate": float(cert.mean()),
            "target_blocked": int(blocked.sum()),
            "no_clear_ik_at_target": int(no_ik.sum()),
            "certified_rate_clear_ik": float(cert[~no_ik].mean()) if (~no_ik).any() else None,
            "certified_rate_unblocked": float(cert[~blocked].mean()) if (~blocked).any() else None,
            "median_ms": float(np.median(wall)),
            "p95_ms": float(np.percentile(wall, 95)), "mean_ms": float(wall.mean()),
            "median_cpu_ms": float(np.median(cpu)), "p95_cpu_ms": float(np.percentile(cpu, 95)),
            "median_qp_ms": float(np.median(qp)), "mean_iterations": float(it.mean()),
            "median_iterations": float(np.median(it)), "statuses": statuses, "rows": rows}


def table(results: list[tuple[str, dict]]) -> str:
    out = ["| configuration | n | certified | target blocked (proof) | no clear IK at target (search) | "
           "certified, target has a clear IK | median ms | p95 ms | median CPU ms | median QP ms | iterations |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, s in results:
        if s.get("n", 0) == 0:
            out.append(f"| {name} | 0 | — | — | — | — | — | — | — | — | — |")
            continue
        ci = s.get("certified_rate_clear_ik")
        out.append(f"| {name} | {s['n']} | {100 * s['certified_rate']:.1f}% | {s.get('target_blocked', 0)} | "
                   f"{s.get('no_clear_ik_at_target', 0)} | {'—' if ci is None else f'{100 * ci:.1f}%'} | "
                   f"{s['median_ms']:.1f} | {s['p95_ms']:.1f} | "
                   f"{s['median_cpu_ms']:.1f} | {s['median_qp_ms']:.1f} | {s['mean_iterations']:.2f} |")
    return "\n".join(out)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--source", default="auto", choices=("auto", "expert-eval", "diffusion", "crafted"))
    ap.add_argument("--dataset", default=None, help="collision-avoidance dataset file (default: the package's)")
    ap.add_argument("--episodes", type=int, default=None, help="first N eval episodes (default: all 101)")
    ap.add_argument("--model", default="joint-transformer", help="policy for --source diffusion")
    ap.add_argument("--policy-path", default=None, help="checkpoint folder for --source diffusion (default: shipped)")
    ap.add_argument("--problems", type=int, default=40, help="crafted problems")
    ap.add_argument("--synthetic", type=int, default=20, help="synthetic episodes when no dataset is installed")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backend-problems", type=int, default=20, help="problems per backend in the backends table")
    ap.add_argument("--solver", default="osqp", choices=SOLVER_CHOICES, help="solver of the main measurement")
    ap.add_argument("--repeat", type=int, default=3, help="rounds per measurement; the fastest round per problem counts")
    ap.add_argument("--json", default=str(RESULTS / "refine.json"))
    ap.add_argument("--cache-dir", default=str(Path.home() / ".cache" / "hybrid_planner" / "bench_refine"),
                    help="where the ghost-unaware expert plans are cached (not in the repository)")
    args = ap.parse_args(argv)

    load0 = os.getloadavg()
    source = "expert-eval" if args.source == "auto" else args.source
    print(f"source: {source}", flush=True)
    if source == "expert-eval":
        probs, meta = expert_eval_source(args.dataset, args.episodes, Path(args.cache_dir), args.synthetic, args.seed)
    elif source == "diffusion":
        probs, meta = diffusion_source(args.dataset, args.episodes, args.model, args.policy_path)
    else:
        probs, meta = crafted_source(args.problems)
    print(f"{len(probs)} problems: {json.dumps({k: v for k, v in meta.items() if k != 'note'})}", flush=True)

    cfg = RefineConfig(solver=args.solver)
    refiner = Refiner(cfg)
    run(refiner, probs[: min(3, len(probs))])  # warm-up: imports, workspace setup
    main_res = run(refiner, probs, repeat=args.repeat)
    cold = run(refiner, probs, cold=True, repeat=args.repeat)
    ratios = [w["wall_s"] / c["wall_s"] for w, c in zip(main_res.get("rows", []), cold.get("rows", []))]
    ratio = {"median_time_ratio_warm_over_cold": float(np.median(ratios)) if ratios else None,
             "ratio_of_medians": (main_res["median_ms"] / cold["median_ms"]) if probs else None}

    # OSQP rho reset on / off (design note: the adapted rho carried over and slowed warm re-solves)
    sub = probs[: args.backend_problems]
    rho = []
    if args.solver == "osqp":
        for reset in (True, False):
            r = Refiner(cfg.replace(reset_rho=reset))
            run(r, sub[:2])
            rho.append((f"osqp reset_rho={reset}", run(r, sub, repeat=args.repeat)))

    backends = []
    for name in SOLVER_CHOICES:
        try:
            r = Refiner(cfg.replace(solver=name))
            run(r, sub[:1])
        except Exception as exc:  # not installed: listed, not fatal
            backends.append((name, {"n": 0, "error": repr(exc)}))
            continue
        backends.append((name, run(r, sub, repeat=args.repeat if not name.startswith("qpsolvers:") else 1)))
        print(f"  backend {name}: done", flush=True)

    load1 = os.getloadavg()
    out = {
        "benchmark": "bench_refine", "command": " ".join([sys.executable.split("/")[-1]] + sys.argv),
        "repeat": args.repeat,
        "machine": {"cpus": os.cpu_count(), "loadavg_start": load0, "loadavg_end": load1,
                    "python": platform.python_version(), "platform": platform.platform()},
        "data": meta, "config": {k: (v if isinstance(v, (int, float, str, bool, type(None))) else str(v))
                                 for k, v in cfg.__dict__.items() if k not in ("limits", "outer_limits")},
        "geometry_backend_in_use": refiner.geometry.backend,
        "refine": main_res, "cold_start_linear_interpolation": cold, "warm_vs_cold": ratio,
        "osqp_rho_reset": {n: s for n, s in rho}, "backends": {n: s for n, s in backends},
    }
    print()
    print(f"{source}: {main_res.get('n', 0)} problems, solver {args.solver}, load average {load0[0]:.1f} -> {load1[0]:.1f} "
          f"on {os.cpu_count()} CPUs")
    print(table([(f"refine ({args.solver}, warm: proposal)", main_res),
                 (f"cold start: linear interpolation ({args.solver})", cold)] + rho))
    if ratio["median_time_ratio_warm_over_cold"] is not None:
        print(f"warm / cold time: median per problem {ratio['median_time_ratio_warm_over_cold']:.2f}, "
              f"ratio of medians {ratio['ratio_of_medians']:.2f}")
    print()
    print(f"backends ({len(sub)} problems each):")
    print(table(backends))
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(out, indent=1, default=float))
    os.replace(tmp, path)
    print(f"\nwrote {path}")
    return out


if __name__ == "__main__":
    main()

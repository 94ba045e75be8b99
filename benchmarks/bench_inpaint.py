"""Inpainting the executed steps (``DiffusionPolicy(inpaint=True)``), off against on, on validation episodes.

Two measurements per model, both on the **validation half** of the eval split (``evaluation.episodes``:
50 of the 101 eval episodes; nothing here is tuned, but the choice of the default was made from it):

* open loop: at t = 0, 8, 16, 24 of every validation phase, ``--n`` samples per observation in one
  batched call (the same noise with and without inpainting); each sample, with rows ``0..t`` set to
  the executed joints, is checked against the ghost's true recorded motion with the 61-sphere model
  (``diagnose_policy.Checker``); reported: share of colliding samples, the joint jump from q_t to the
  first predicted step (median / p90), final position error;
* raw closed loop: the policy alone (no refinement, no deadline: deterministic) in the PyBullet
  executor, collision-free share under both checks at the 5 ms substeps and the mean final error.

    python benchmarks/bench_inpaint.py                       # both joint models, ~10 min on 2 cores
    python benchmarks/bench_inpaint.py --models joint-unet --parts open-loop

Writes ``benchmarks/results/inpaint.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from diagnose_policy import Checker, _summary  # noqa: E402  (the open-loop sphere check)

from hybrid_planner._cli_args import positive_int  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def validation_phases():
    """The eval split's phases of the validation-half episodes (a ``PhaseSet``)."""
    from hybrid_planner.datasets import load_dataset
    from hybrid_planner.evaluation.episodes import validation_test_split
    from hybrid_planner.policies.data import PhaseSet

    ev = PhaseSet.from_dataset(load_dataset("collision_avoidance"), "eval")
    ids = np.unique(ev.episode)
    val, _ = validation_test_split(ids)
    return ev.subset(np.flatnonzero(np.isin(ev.episode, ids[val])))


def open_loop(pol, ev, checker: Checker, ts=(0, 8, 16, 24), n: int = 2) -> dict:
    import torch

    P = len(ev)
    res, ph, tt, jumps = [], [], [], []
    t0 = time.perf_counter()
    for t in ts:
        h = np.stack([ev.history(i, t) for i in range(P)])
        a = pol.sample_actions(h, n=n, generator=torch.Generator().manual_seed(t))
        a[:, :, : t + 1] = ev.q[:, None, : t + 1]
        jumps.append(np.abs(a[:, :, t + 1] - a[:, :, t]).max(-1).ravel())
        K = P * n

        def rep(x):
            return np.repeat(x, n, axis=0)

        res.append(checker.check(a.reshape(K, 34, 7), rep(ev.ghost_spheres), rep(ev.target), t))
        ph.append(rep(ev.phase))
        tt.append(np.full(K, t))
    s, _ = _summary(res, np.concatenate(ph), np.concatenate(tt))
    j = np.concatenate(jumps)
    return {"phases": P, "samples": int(j.size), "collision_rate": s["collision_rate"], "per_t": s["per_t"],
            "per_phase": s["per_phase"], "final_pos_cm_median": s["final_pos_cm_median"],
            "jump_rad_median": float(np.median(j)), "jump_rad_p90": float(np.percentile(j, 90)),
            "wall_s": round(time.perf_counter() - t0, 1)}


def closed_loop(model: str, inpaint: bool, out_dir: Path) -> dict:
    from hybrid_planner.evaluation.config import EvalConfig
    from hybrid_planner.evaluation.episodes import load_episode_set
    from hybrid_planner.evaluation.planners import make_planner
    from hybrid_planner.evaluation.run import run_config

    cfg = EvalConfig()
    eps, desc = load_episode_set("validation", 50, cfg, progress=False)
    ad = make_planner(model, refine=False, sphere_model=eps[0].sphere_model)
    ad.planner.policy.inpaint = inpaint
    run = run_config(f"{model}_inpaint{int(inpaint)}", ad, eps, cfg, out_dir=out_dir, resume=False, progress=False,
                     source=desc)
    return {"episodes": len(eps), "collision_free": run.summary["collision_free"],
            "pos_err_mm_mean": float(1e3 * np.mean(run.arrays["pos_err_m"]))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="+", default=["joint-unet", "joint-transformer"],
                    choices=["joint-unet", "joint-transformer"], help="joint models (the open-loop check reads joints)")
    ap.add_argument("--parts", nargs="*", default=["open-loop", "closed-loop"], choices=["open-loop", "closed-loop"])
    ap.add_argument("--n", type=positive_int, default=2, help="open-loop samples per observation")
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "inpaint.json"))
    ap.add_argument("--runs", default="runs/bench_inpaint", help="closed-loop run files")
    args = ap.parse_args(argv)

    from hybrid_planner.evaluation.planners import set_torch_threads
    from hybrid_planner.policies import load_policy

    set_torch_threads(1)
    out: dict = {"split": "validation half of the eval split", "models": {}}
    ev = validation_phases() if "open-loop" in args.parts else None
    checker = Checker() if ev is not None else None
    for name in args.models:
        entry: dict = {}
        for inpaint in (False, True):
            key = f"inpaint={inpaint}"
            entry[key] = {}
            if ev is not None and checker is not None:
                entry[key]["open_loop"] = open_loop(load_policy(name, inpaint=inpaint), ev, checker, n=args.n)
            if "closed-loop" in args.parts:
                entry[key]["closed_loop"] = closed_loop(name, inpaint, Path(args.runs))
            print(name, key, json.dumps(entry[key]), flush=True)
        out["models"][name] = entry
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1))
    print("wrote", args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

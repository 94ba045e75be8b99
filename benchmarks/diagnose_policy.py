"""Diagnosis of the shipped diffusion policies (issue 14, item 1): where raw proposals hit the ghost.

Open loop on the validation ("eval") split of the collision-avoidance dataset: for every phase
and observation step t (default the executor's replanning steps 0, 8, 16, 24, 32) the policy
draws ``n`` proposals from the recorded history in one batched call (all phases at one t
together); rows 0..t are replaced by the executed joints, as the planner does. Each proposal's
61 Panda spheres (FK) are checked against the ghost's **true** recorded future, step by step,
with the sphere geometry (the 34 steps, no substeps; signed distance < 0 is a hit, its depth
the deepest penetration). Written: ``benchmarks/results/policy_diagnosis.json`` and the figure
``docs/img/policy_diagnosis.png``.

Parts (``--parts``, all by default except ``data-scale``):

``loss``
    Train vs validation noise-MSE curves of every shipped checkpoint (their ``history.json``).
``collisions``
    The open-loop collision rate of the samples against the ghost's true motion, per phase
    (pick / place / retract), per observation step t, the first colliding step, the depth, and
    the final end-effector error; beside two references that need no model: the expert's own
    trajectory and a minimum-jerk joint line from q_t to the expert's final joints.
``ablation``
    The same samples (same noise) with the ghost part of the observation hidden: ``zero`` (the
    ghost columns of the seen rows set to the normaliser's mid-point, i.e. 0 after
    normalisation — what the model sees for unseen rows) and ``shuffle`` (the ghost columns of
    another validation phase at the same t). If the model used the ghost, hiding it would
    raise the collision rate against the true ghost; the sensitivity (mean |dq| between the
    true-ghost and the ablated samples under identical noise, against the spread between two
    noise draws) says how much the output moves at all.
``data-scale``
    Not run by default (``--parts data-scale``): trains the joint transformer on the first
    100 / 200 / 400 training episodes for the same number of optimiser steps each, 1 thread,
    and reports train / validation loss and the open-loop collision rate and final error of
    the result. On the shared 2-core machine this was too expensive for the session that wrote
    it; the command is in docs/policies.md.

    python benchmarks/diagnose_policy.py --threads 1                         # ~10 min on a busy 2-core machine
    python benchmarks/diagnose_policy.py --models joint-transformer --max-phases 60 --n 2
    python benchmarks/diagnose_policy.py --parts data-scale --scale-episodes 100 200 400 --scale-steps 1600
    python benchmarks/diagnose_policy.py --parts data-scale --scale-model joint-unet --scale-dataset-dir \
        data/collision_avoidance_5000 --scale-episodes 100 200 400 1000 4899 --scale-steps 1600 --json benchmarks/results/data_scale.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
PHASES = ("pick", "place", "retract")


def _geometry():
    """(sphere_positions, load_sphere_model, signed_distances, pose_error, min_jerk), wherever they live now."""
    try:
        from hybrid_planner.robot.collision import signed_distances
        from hybrid_planner.robot.pose import pose_error
        from hybrid_planner.robot.sphere_kinematics import sphere_positions
        from hybrid_planner.robot.spheres import load_sphere_model
    except ImportError:  # before the robot-layer move
        from hybrid_planner.collision import signed_distances
        from hybrid_planner.pose import pose_error
        from hybrid_planner.spheres import load_sphere_model, sphere_positions
    from hybrid_planner.smoothness import min_jerk
    return sphere_positions, load_sphere_model, signed_distances, pose_error, min_jerk


def _ghost_cols():
    from hybrid_planner.observation import OBS_LAYOUT

    return OBS_LAYOUT["ghost_spheres"]


# ---------------------------------------------------------------------------- geometry of a batch
class Checker:
    def __init__(self):
        from hybrid_planner.robot import load_panda

        (self.sphere_positions, load_sphere_model, self.signed, self.pose_error, self.min_jerk) = _geometry()
        self.robot = load_panda()
        self.spheres = load_sphere_model("panda")

    def check(self, q: np.ndarray, ghost: np.ndarray, target: np.ndarray, t: int) -> dict:
        """q (K, 34, 7) proposals, ghost (K, 34, 61, 4) true ghost motion, target (K, 7); steps after t count."""
        K = q.shape[0]
        sp = self.sphere_positions(self.robot, self.spheres, q.reshape(-1, 7), check_limits=False).reshape(K, 34, -1, 4)
        d = np.empty((K, 34))
        for k0 in range(0, K, 64):  # (64, 34, 61, 61) at a time
            d[k0:k0 + 64] = self.signed(sp[k0:k0 + 64], ghost[k0:k0 + 64]).min(axis=(-2, -1))
        d[:, : t + 1] = np.inf  # the executed past is the expert's, not the proposal's
        hit = d < 0
        any_hit = hit.any(axis=1)
        first = np.where(any_hit, np.argmax(hit, axis=1), -1)
        depth = np.where(any_hit, -d.min(axis=1), 0.0)
        ee = self.robot.ee_pose(q[:, -1], check_limits=False)
        pos, ang = self.pose_error(ee, target)
        return {"hit": any_hit, "first_step": first, "depth_m": depth, "steps_hit": hit.sum(axis=1),
                "min_clearance_m": d.min(axis=1), "final_pos_cm": 100 * np.asarray(pos), "final_ang_deg": np.degrees(ang)}


def _summary(res: list[dict], phase: np.ndarray, tt: np.ndarray) -> dict:
    cat = {k: np.concatenate([r[k] for r in res]) for k in res[0]}
    hit = cat["hit"]
    out = {"proposals": int(hit.size), "collision_rate": float(hit.mean()),
           "final_pos_cm_median": float(np.median(cat["final_pos_cm"])),
           "final_ang_deg_median": float(np.median(cat["final_ang_deg"])),
           "per_phase": {name: float(hit[phase == i].mean()) for i, name in enumerate(PHASES)},
           "per_t": {str(int(t)): float(hit[tt == t].mean()) for t in np.unique(tt)},
           "per_phase_t": {name: {str(int(t)): float(hit[(phase == i) & (tt == t)].mean()) for t in np.unique(tt)}
                           for i, name in enumerate(PHASES)}}
    if hit.any():
        dep = cat["depth_m"][hit]
        first = cat["first_step"][hit]
        out.update({
            "depth_cm": {"median": float(100 * np.median(dep)), "p90": float(100 * np.percentile(dep, 90)),
                         "max": float(100 * dep.max())},
            "first_step_histogram": np.bincount(first, minlength=34).tolist(),
            "first_step_after_t_median": float(np.median(first - tt[hit])),
            "steps_in_collision_median": float(np.median(cat["steps_hit"][hit])),
            "depth_by_phase_cm_median": {name: (float(100 * np.median(cat["depth_m"][hit & (phase == i)]))
                                                if (hit & (phase == i)).any() else None)
                                         for i, name in enumerate(PHASES)},
        })
    return out, cat


# ---------------------------------------------------------------------------- parts
def part_loss(models) -> dict:
    out = {}
    for name in models:
        p = ROOT / "hybrid_planner" / "checkpoints" / name / "history.json"
        if not p.is_file():
            continue
        h = json.loads(p.read_text())
        ep = h["epochs"]
        tr = [e["train_loss"] for e in ep]
        ev = [e.get("eval_loss") for e in ep]
        best = int(np.nanargmin([np.inf if v is None else v for v in ev])) + 1
        out[name] = {"epochs": [e["epoch"] for e in ep], "train_loss": tr, "eval_loss": ev,
                     "final_train": tr[-1], "final_eval": ev[-1], "eval_over_train": ev[-1] / tr[-1],
                     "best_eval_epoch": best, "train_phases": h.get("train_phases"), "eval_phases": h.get("eval_phases"),
                     "eval_still_falling": bool(len(ev) >= 4 and ev[-1] < min(ev[-4:-1])),
                     "rollout_evals": [{k: e.get(k) for k in ("epoch", "final_pos_cm_median", "final_ang_deg_median")}
                                       for e in h.get("evals", [])]}
    return out


def _sample(pol, hists: np.ndarray, n: int, seed: int, steps: int | None) -> np.ndarray:
    import torch

    return pol.sample_actions(hists, n=n, generator=torch.Generator().manual_seed(seed), num_inference_steps=steps)


def part_collisions(models, phases, ts, n, checker, *, ablations=("zero", "shuffle"), seed=0, ddim_steps=(None,),
                    log=print) -> dict:
    """The open-loop collision study and the ghost ablation (see the module docstring)."""
    from hybrid_planner.policies import load_policy

    P = len(phases)
    gcols = _ghost_cols()
    rng = np.random.default_rng(seed)
    perm = (np.arange(P) + rng.integers(1, P)) % P  # a derangement: every phase gets another phase's ghost
    hists = {t: np.stack([phases.history(i, t) for i in range(P)]) for t in ts}
    out = {"phases": P, "episodes": int(len(np.unique(phases.episode))), "steps": list(map(int, ts)),
           "proposals_per_observation": n, "models": {}, "references": {}}

    # references without a model: the expert itself, a min-jerk joint line q_t -> expert's final joints
    for ref in ("expert", "min-jerk line to the expert's goal"):
        res, ph, tt = [], [], []
        for t in ts:
            if ref == "expert":
                q = phases.q.copy()
            else:
                q = np.stack([np.concatenate([phases.q[i, :t + 1], checker.min_jerk(phases.q[i, t], phases.q[i, -1],
                                                                                    34 - t)[1:]]) for i in range(P)])
            res.append(checker.check(q, phases.ghost_spheres, phases.target, t))
            ph.append(phases.phase), tt.append(np.full(P, t))
        out["references"][ref], _ = _summary(res, np.concatenate(ph), np.concatenate(tt))

    for name in models:
        pol = load_policy(name)
        if pol.space != "joint":
            log(f"{name}: skipped (Cartesian models need IK per proposal; joint models only here)")
            continue
        mid = pol.model.obs_normalizer.mid[gcols]
        variants = {"true ghost": None, **{a: a for a in ablations}}
        entry = {}
        samples = {}
        for steps in ddim_steps:
            for label, abl in variants.items():
                if steps not in (None, pol.config.diffusion.num_inference_steps) and abl is not None:
                    continue  # fewer DDIM steps: only with the true ghost
                key = label if steps is None else f"{label}, {steps} DDIM steps"
                t0 = time.perf_counter()
                res, ph, tt, qs = [], [], [], []
                for t in ts:
                    h = hists[t].copy()
                    if abl == "zero":
                        h[:, : t + 1, gcols] = mid
                    elif abl == "shuffle":
                        h[:, : t + 1, gcols] = hists[t][perm][:, : t + 1, gcols]
                    a = _sample(pol, h, n, seed + t, steps)                 # (P, n, 34, 7), the same noise per variant
                    a[:, :, : t + 1] = phases.q[:, None, : t + 1]
                    qs.append(a)
                    K = P * n
                    rep = lambda x: np.repeat(x, n, axis=0)
                    res.append(checker.check(a.reshape(K, 34, 7), rep(phases.ghost_spheres), rep(phases.target), t))
                    ph.append(rep(phases.phase)), tt.append(np.full(K, t))
                entry[key], _ = _summary(res, np.concatenate(ph), np.concatenate(tt))
                entry[key]["wall_s"] = round(time.perf_counter() - t0, 1)
                samples[key] = qs
                log(f"{name} [{key}]: collision rate {entry[key]['collision_rate']:.3f}, final "
                    f"{entry[key]['final_pos_cm_median']:.2f} cm ({entry[key]['wall_s']} s)")
        # sensitivity: how far the ablated samples move (same noise) vs the spread between noise draws
        base = np.concatenate([q.reshape(-1, 34, 7) for q in samples["true ghost"]])
        spread = None
        if n >= 2:
            b = np.concatenate([q[:, :2] for q in samples["true ghost"]])
            spread = float(np.mean(np.abs(b[:, 0] - b[:, 1])))
        sens = {}
        for a in ablations:
            other = np.concatenate([q.reshape(-1, 34, 7) for q in samples[a]])
            sens[a] = float(np.mean(np.abs(other - base)))
        entry["sensitivity_rad"] = {"mean_abs_dq_vs_true_ghost": sens, "mean_abs_dq_between_two_noise_draws": spread,
                                    "note": "joint space, all 34 steps incl. the executed past (0 there)"}
        out["models"][name] = entry
    return out


def part_data_scale(episodes, steps_budget, eval_phases, threads, out_root, log=print, model="joint-transformer",
                    dataset_dir=None) -> dict:
    """Train ``model`` on the first E training episodes (of the shipped dataset, or of the one in
    ``dataset_dir``) for the same optimiser steps each; validation on the shipped eval split."""
    from hybrid_planner.datasets import load_dataset
    from hybrid_planner.policies import load_policy, preset
    from hybrid_planner.policies.data import PhaseSet
    from hybrid_planner.policies.train import train

    ds = load_dataset("collision_avoidance")
    train_ds = ds if dataset_dir is None else load_dataset("collision_avoidance", dataset_dir)
    ev = PhaseSet.from_dataset(ds, "eval")
    ev_small = ev.subset(np.arange(min(len(ev), eval_phases)))
    rows = []
    for E in episodes:
        tr = PhaseSet.from_dataset(train_ds, "train", max_episodes=E)
        per_epoch = -(-len(tr) * 34 // 256)
        epochs = max(1, -(-steps_budget // per_epoch))
        cfg = preset(model, "cpu-small", epochs=epochs, num_threads=threads, max_minutes=0.0,
                     eval_every=0, eval_phases=16)
        tag = "".join(w[0] for w in model.split("-"))  # jt, ju, ...
        out = Path(out_root) / f"{tag}-{E}ep-{steps_budget}steps"
        t0 = time.perf_counter()
        r = train(cfg, tr, ev, out, progress=False, log=log)
        pol = load_policy(model, path=out)
        chk = Checker()
        res = part_collisions_for(pol, ev_small, (0, 16), 2, chk)
        rows.append({"episodes": E, "train_phases": len(tr), "epochs": epochs, "steps": r.steps,
                     "train_loss": r.train_loss, "eval_loss": r.eval_loss, "wall_s": round(time.perf_counter() - t0, 1),
                     "open_loop": res, "out_dir": str(out)})
        log(f"data scale {E} episodes: {r.steps} steps, train {r.train_loss:.4f}, eval {r.eval_loss:.4f}, "
            f"collision {res['collision_rate']:.3f}, final {res['final_pos_cm_median']:.2f} cm")
    return {"model": model, "steps_budget": steps_budget, "threads": threads, "rows": rows,
            "train_dataset": "shipped (501 episodes)" if dataset_dir is None else str(dataset_dir)}


def part_collisions_for(pol, phases, ts, n, checker) -> dict:
    P = len(phases)
    res, ph, tt = [], [], []
    for t in ts:
        h = np.stack([phases.history(i, t) for i in range(P)])
        a = _sample(pol, h, n, t, None)
        a[:, :, : t + 1] = phases.q[:, None, : t + 1]
        rep = lambda x: np.repeat(x, n, axis=0)
        res.append(checker.check(a.reshape(P * n, 34, 7), rep(phases.ghost_spheres), rep(phases.target), t))
        ph.append(rep(phases.phase)), tt.append(np.full(P * n, t))
    s, _ = _summary(res, np.concatenate(ph), np.concatenate(tt))
    return s


# ---------------------------------------------------------------------------- figure
def figure(result: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(2, 3, figsize=(16, 8))
    ax = {(0, 0): axs[0, 0], (0, 1): axs[0, 1], (1, 0): axs[1, 0], (1, 1): axs[1, 1], (0, 2): axs[0, 2]}
    a = ax[0, 0]
    for i, (name, h) in enumerate(result.get("loss", {}).items()):
        c = f"C{i}"
        a.semilogy(h["epochs"], h["train_loss"], color=c, label=f"{name} train")
        a.semilogy(h["epochs"], h["eval_loss"], color=c, ls="--", label=f"{name} validation")
    a.set_xlabel("epoch"), a.set_ylabel("noise MSE"), a.set_title("train (solid) vs validation (dashed) loss")
    a.legend(fontsize=7), a.grid(alpha=0.3)
    col = result.get("collisions")
    if col:
        ts = col["steps"]
        series = {name: e["true ghost"] for name, e in col["models"].items()}
        series.update({f"ref: {k}": v for k, v in col["references"].items()})
        a = ax[0, 1]
        for i, (label, s) in enumerate(series.items()):
            a.plot(ts, [s["per_t"][str(t)] for t in ts], color=f"C{i}", marker="o", label=label)
        a.set_xlabel("observation step t"), a.set_ylabel("fraction of proposals hitting the ghost")
        a.set_title("open-loop collisions vs the ghost's true motion"), a.legend(fontsize=7), a.grid(alpha=0.3)
        a = ax[0, 2]
        w = 0.8 / len(series)
        for i, (label, s) in enumerate(series.items()):
            a.bar(np.arange(3) + i * w, [s["per_phase"][ph] for ph in PHASES], w, color=f"C{i}", label=label)
        a.set_xticks(np.arange(3) + 0.4 - w / 2, PHASES), a.set_ylabel("collision rate (all t)")
        a.set_title("by phase"), a.legend(fontsize=7), a.grid(alpha=0.3, axis="y")
        a = ax[1, 0]
        for i, (label, s) in enumerate(series.items()):
            if "first_step_histogram" in s:
                hst = np.asarray(s["first_step_histogram"], float)
                a.plot(np.arange(34), hst / max(1, s["proposals"]), color=f"C{i}", label=label)
        a.set_xlabel("first colliding step (absolute, 0..33)"), a.set_ylabel("fraction of proposals")
        a.set_title("where in the phase the first contact happens"), a.legend(fontsize=7), a.grid(alpha=0.3)
        a = ax[1, 1]
        labels, vals, cols = [], [], []
        for i, (name, e) in enumerate(col["models"].items()):
            for v in [k for k in e if isinstance(e[k], dict) and "collision_rate" in e[k]]:
                labels.append(f"{name}\n{v}"), vals.append(e[v]["collision_rate"]), cols.append(f"C{i}")
        for k, v in col["references"].items():
            labels.append(f"ref\n{k}"), vals.append(v["collision_rate"]), cols.append("gray")
        a.barh(range(len(vals)), vals, color=cols)
        a.set_yticks(range(len(vals)), labels, fontsize=6), a.invert_yaxis()
        a.set_xlabel("collision rate (all t)"), a.set_title("ghost hidden from the model (zero / shuffle), fewer steps")
        a.grid(alpha=0.3, axis="x")
        a = axs[1, 2]
        dl = [(label, s["depth_cm"]) for label, s in series.items() if "depth_cm" in s]
        for i, (label, dep) in enumerate(dl):
            a.bar([i - 0.2, i + 0.2], [dep["median"], dep["p90"]], 0.4, color=["C0", "C1"])
        a.set_xticks(range(len(dl)), [lab for lab, _ in dl], fontsize=7)
        a.set_ylabel("penetration depth of colliding proposals (cm)")
        a.set_title("depth: median (blue), p90 (orange)"), a.grid(alpha=0.3, axis="y")
    fig.suptitle("policy diagnosis (benchmarks/diagnose_policy.py): validation split, open loop, sphere geometry")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="*", default=["joint-transformer", "joint-unet"])
    ap.add_argument("--parts", nargs="*", default=["loss", "collisions", "ablation"],
                    choices=["loss", "collisions", "ablation", "data-scale"])
    ap.add_argument("--t", type=int, nargs="*", default=[0, 8, 16, 24, 32], help="observation steps")
    ap.add_argument("--n", type=int, default=2, help="proposals per (phase, t)")
    ap.add_argument("--max-phases", type=int, default=None, help="validation phases (default: all 303)")
    ap.add_argument("--ddim-steps", type=int, nargs="*", default=[5, 3], help="also sample with fewer DDIM steps")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scale-episodes", type=int, nargs="*", default=[100, 200, 400])
    ap.add_argument("--scale-steps", type=int, default=1600, help="optimiser steps per data-scale run")
    ap.add_argument("--scale-out", default="runs/data_scale")
    ap.add_argument("--scale-model", default="joint-transformer", help="the model the data-scale runs train")
    ap.add_argument("--scale-dataset-dir", default=None,
                    help="train on the first E episodes of this collision-avoidance folder (e.g. data/collision_avoidance_5000)")
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "policy_diagnosis.json"))
    ap.add_argument("--figure", default=str(ROOT / "docs" / "img" / "policy_diagnosis.png"))
    ap.add_argument("--figure-only", action="store_true", help="redraw the figure from --json, run nothing")
    args = ap.parse_args(argv)
    if args.figure_only:
        figure(json.loads(Path(args.json).read_text()), Path(args.figure))
        print(f"wrote {args.figure}")
        return 0

    import torch

    torch.set_num_threads(args.threads)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from calibration import calibration_ms

    t_start = time.perf_counter()
    result = {"command": "python benchmarks/diagnose_policy.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "threads": args.threads, "load_average_1min_start": os.getloadavg()[0],
              "calibration_ms_start": calibration_ms()}
    if "loss" in args.parts:
        result["loss"] = part_loss(["joint-transformer", "joint-unet", "cartesian-transformer", "cartesian-unet"])
        for k, v in result["loss"].items():
            print(f"{k}: final train {v['final_train']:.4f}, validation {v['final_eval']:.4f} "
                  f"(x{v['eval_over_train']:.2f}), best validation epoch {v['best_eval_epoch']} of {len(v['epochs'])}")
    if "collisions" in args.parts or "ablation" in args.parts:
        from hybrid_planner.datasets import load_dataset
        from hybrid_planner.policies.data import PhaseSet

        ev = PhaseSet.from_dataset(load_dataset("collision_avoidance"), "eval")
        if args.max_phases:
            ev = ev.subset(np.arange(min(args.max_phases, len(ev))))
        abl = ("zero", "shuffle") if "ablation" in args.parts else ()
        steps = [None] + [s for s in args.ddim_steps if s != 10]
        result["collisions"] = part_collisions(args.models, ev, args.t, args.n, Checker(), ablations=abl,
                                               seed=args.seed, ddim_steps=steps)
        for k, v in result["collisions"]["references"].items():
            print(f"reference {k}: collision rate {v['collision_rate']:.3f}, final {v['final_pos_cm_median']:.2f} cm")
    if "data-scale" in args.parts:
        result["data_scale"] = part_data_scale(args.scale_episodes, args.scale_steps, 60, args.threads, args.scale_out,
                                               model=args.scale_model, dataset_dir=args.scale_dataset_dir)
    result["wall_s"] = round(time.perf_counter() - t_start, 1)
    result["calibration_ms_end"] = calibration_ms()
    result["load_average_1min_end"] = os.getloadavg()[0]
    p = Path(args.json)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {p}")
    if args.figure and ("loss" in result or "collisions" in result):
        figure(result, Path(args.figure))
        print(f"wrote {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

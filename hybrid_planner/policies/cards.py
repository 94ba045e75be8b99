"""Model cards: a Markdown page per trained checkpoint, written from its ``config.json``
(and, if given, the offline metrics of :func:`hybrid_planner.policies.metrics.offline_metrics`
and the speed benchmark's JSON).

    python -m hybrid_planner.policies.cards hybrid_planner/checkpoints/joint-transformer \\
        --metrics results/policy_metrics.json --speed benchmarks/results/policy_speed.json \\
        --out docs/model_cards/joint-transformer.md
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["model_card", "main"]

_ARCH = {"unet": "1-D FiLM U-Net (Chi et al.'s ConditionalUnet1D)",
         "transformer": "transformer decoder with cross-attention to observation tokens and a diffusion-time token"}
_SPACE = {"joint": "34 x 7 joint positions (rad)",
          "cartesian": "34 x 7 end-effector poses (x, y, z, w, i, j, k), w >= 0; joints by warm-started IK"}


def _fmt(v, nd=2):
    return "n/a" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))


def model_card(meta: dict, metrics: dict | None = None, speed: dict | None = None) -> str:
    """Markdown for one model folder's decoded ``config.json``."""
    cfg, tr = meta["config"], meta.get("training", {})
    net = cfg["unet"] if cfg["arch"] == "unet" else cfg["transformer"]
    lines = [f"# Model card: `{meta['name']}`", "",
             f"* **Network**: {_ARCH[cfg['arch']]}; preset `{cfg['size']}`; {meta['n_parameters']:,} parameters "
             f"({4 * meta['n_parameters'] / 1e6:.1f} MB float32).",
             f"* **Predicts**: {_SPACE[cfg['space']]}, the whole phase, from the 34 x 509 masked history.",
             f"* **Network config**: `{json.dumps(net)}`; encoder `{json.dumps(cfg['encoder'])}`.",
             f"* **Diffusion**: DDPM {cfg['diffusion']['num_train_timesteps']} steps, `{cfg['diffusion']['beta_schedule']}`, "
             f"epsilon prediction, clipped samples; DDIM {cfg['diffusion']['num_inference_steps']} steps at inference; EMA weights.",
             f"* **Training**: {tr.get('epochs')} epochs, {tr.get('steps')} steps, {_fmt(tr.get('train_time_s'), 0)} s on "
             f"{tr.get('device')} with {tr.get('threads')} threads; {tr.get('train_phases')} train / {tr.get('eval_phases')} eval phases; "
             f"seed {tr.get('seed')}; torch {tr.get('torch')}, diffusers {tr.get('diffusers')}.",
             f"* **Final losses**: train {_fmt(tr.get('final_train_loss'), 4)}, eval {_fmt(tr.get('final_eval_loss'), 4)} (noise MSE).",
             f"* **Weights**: `model.safetensors`, sha256 `{meta.get('weights_sha256')}`.", ""]
    ev = tr.get("last_eval")
    if ev:
        lines += ["## Reverse diffusion on the eval split during training (last evaluation)", "",
                  "| t | final pos. cm (median) | final angle deg (median) | trajectory RMSE | mean abs. jerk |",
                  "|---|---:|---:|---:|---:|"]
        for t, r in sorted(ev["steps"].items(), key=lambda kv: int(kv[0])):
            lines.append(f"| {t} | {r['final_pos_cm_median']:.2f} | {r['final_ang_deg_median']:.2f} | "
                         f"{r['traj_rmse_mean']:.3f} {r['traj_rmse_unit']} | {r['smoothness']['mean_abs_jerk']:.1f} {r['smoothness']['unit']} |")
        lines.append("")
    if metrics:
        lines += ["## Offline open-loop metrics (eval split)", "",
                  f"{metrics['phases']} phases, steps {metrics['steps']}, {metrics['proposals_per_observation']} proposals each.", "",
                  "| phase | pos. cm median | pos. cm p90 | angle deg median | ghost hit | within cuRobo limits |",
                  "|---|---:|---:|---:|---:|---:|"]
        for name, a in [("all", metrics["overall"]), *metrics["per_phase"].items()]:
            if a and a["final_pos_cm"]["n"]:
                lines.append(f"| {name} | {a['final_pos_cm']['median']:.2f} | {a['final_pos_cm']['p90']:.2f} | "
                             f"{a['final_ang_deg']['median']:.2f} | {a['ghost_hit_fraction']:.3f} | "
                             f"{a['smoothness']['within_curobo_fraction']:.3f} |")
        lines.append("")
    if speed:
        row = next((r for r in speed.get("results", []) if r["model"] == meta["name"]), None)
        if row:
            lines += ["## Inference speed", "",
                      f"One {row['inference_steps']}-step sample at batch 1, normalisation included: median "
                      f"{row['median_ms']:.1f} ms on {speed['threads']} CPU thread(s) (`benchmarks/bench_policy.py`; "
                      f"load average {speed['load_average_1min']:.1f} while measured).", ""]
    lines += ["## Limits", "",
              "Trained on the library's expert-generated collision-avoidance dataset (400 episodes); open-loop numbers "
              "are on ground-truth histories. Use the QP refinement for certified collision-free, limit-respecting plans.", ""]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="write a model card for a model folder")
    ap.add_argument("model_dir")
    ap.add_argument("--metrics", default=None, help="policy-eval JSON (a list or one entry)")
    ap.add_argument("--speed", default=None, help="bench_policy.py JSON")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    from .checkpoint import read_model_meta

    meta = read_model_meta(args.model_dir)
    metrics = None
    if args.metrics:
        m = json.loads(Path(args.metrics).read_text())
        metrics = next((x for x in (m if isinstance(m, list) else [m]) if x["model"] == meta["name"]), None)
    speed = json.loads(Path(args.speed).read_text()) if args.speed else None
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(model_card(meta, metrics, speed))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

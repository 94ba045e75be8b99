"""``hybrid-planner eval``: run one configuration in PyBullet and print its metrics.

Examples::

    hybrid-planner eval                                   # the expert reference on 5 eval episodes
    hybrid-planner eval --model joint-transformer         # a diffusion policy, raw
    hybrid-planner eval --model joint-transformer --refine --forecast constant_velocity --episodes 101
    hybrid-planner eval --model expert --gui --episodes 1 # watch it (PyBullet GUI, real time)

The run file (``<out>/<name>.json`` + ``.npz``, see docs/evaluation.md) is what
``hybrid-planner viz --run`` and the figures read.
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["add_arguments", "run", "format_row"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .planners import FORECASTS, MODEL_CHOICES

    parser.add_argument("--model", default="expert", choices=MODEL_CHOICES,
                        help="what plans: 'expert' (plays the dataset's expert trajectories), 'linear' (non-learned "
                             "baseline proposal), or a diffusion policy (default expert)")
    parser.add_argument("--refine", action="store_true", help="refine every proposal with the QP")
    parser.add_argument("--forecast", default="static", choices=FORECASTS,
                        help="the refinement's ghost forecast (default static)")
    parser.add_argument("--episodes", type=int, default=5, help="evaluation episodes (default 5; 101 = all)")
    parser.add_argument("--source", default="dataset", choices=("dataset", "synthetic"),
                        help="episodes from the shipped dataset's eval split (falls back to synthetic) or built on the fly")
    parser.add_argument("--no-blend", action="store_true", help="ablation: no blending after a replan")
    parser.add_argument("--blend-all", action="store_true",
                        help="blend after every replan, also plans certified within limits (the thesis)")
    parser.add_argument("--replan-every", type=int, default=8, help="steps between replans (default 8)")
    parser.add_argument("--ghost-placement", default="mirror_x", choices=("mirror_x", "rotate_180"),
                        help="how the ghost's recording is placed (rotate_180 shows it as a second Panda)")
    parser.add_argument("--no-mesh", action="store_true", help="skip the exact-mesh (coal) collision check")
    parser.add_argument("--gui", action="store_true", help="open the PyBullet GUI (real time)")
    parser.add_argument("--seed", type=int, default=0, help="seed (policy sampling, synthetic episodes)")
    parser.add_argument("--out", default="runs/eval", help="folder for the run file (default runs/eval)")
    parser.add_argument("--no-resume", action="store_true", help="re-run even if a matching run file exists")
    parser.add_argument("--json", metavar="PATH", help="also write the summary row as JSON")
    parser.add_argument("--threads", type=int, default=1, help="torch threads for the policies (default 1)")


def format_row(s: dict) -> str:
    """A one-configuration summary, human readable."""
    pe, ae = s["pos_err_cm"], s["ang_err_deg"]
    lv, lvd = s["limit_violations"], s["limit_violations_datasheet"]
    mesh = "-" if s.get("collisions_mesh") is None else f"{s['collisions_mesh']}"
    lines = [
        f"{s['name']}: {s['episodes']} episodes",
        "  final error     " + "  ".join(f"{k} {pe[k]:.2f} cm ({ae[k]:.2f}°)" for k in ("pick", "place", "retract", "avg")),
        f"  success rate    {100 * s['success_rate']:.1f} % (spheres)"
        + ("" if s.get("success_rate_mesh") is None else f", {100 * s['success_rate_mesh']:.1f} % (meshes)"),
        f"  collisions      spheres {s['collisions_sphere']}, meshes {mesh} (colliding phases)",
        f"  limit violations cuRobo vel/acc/jerk {lv['vel']}/{lv['acc']}/{lv['jerk']}, "
        f"datasheet {lvd['vel']}/{lvd['acc']}/{lvd['jerk']} ((step, joint) entries)",
        f"  planning        median {s['plan_ms']['median']:.1f} ms, p95 {s['plan_ms']['p95']:.1f} ms "
        f"({s['plan_ms']['calls']} calls)",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from .config import EvalConfig
    from .episodes import load_eval_episodes
    from .planners import Unavailable, config_name, make_planner, set_torch_threads
    from .run import run_config

    cfg = EvalConfig(blend=not args.no_blend, blend_smooth=args.blend_all, replan_every=args.replan_every, ghost_placement=args.ghost_placement,
                     mesh_check=not args.no_mesh, gui=args.gui, realtime=args.gui, seed=args.seed)
    if args.model not in ("expert", "linear"):
        set_torch_threads(args.threads)
    refine = bool(args.refine)
    forecast = args.forecast if refine else None
    episodes, source = load_eval_episodes(args.episodes, seed=args.seed, config=cfg, prefer=args.source)
    try:
        planner = make_planner(args.model, refine=refine, forecast=forecast, seed=args.seed,
                               sphere_model=episodes[0].sphere_model, ghost_placement=cfg.ghost_placement,
                               ghost_x_offset=cfg.ghost_x_offset)
    except Unavailable as exc:
        print(f"hybrid-planner eval: {args.model}: not available: {exc}", file=sys.stderr)
        return 3
    if args.model == "expert" and any(ep.reference_q is None for ep in episodes):
        print("hybrid-planner eval: the episodes carry no expert trajectories", file=sys.stderr)
        return 2
    name = config_name(args.model, refine, forecast, blend=cfg.blend, replan_every=cfg.replan_every,
                       blend_smooth=cfg.blend_smooth)
    print(f"episodes: {source}")
    res = run_config(name, planner, episodes, cfg, out_dir=args.out, resume=not args.no_resume, source=source)
    print(format_row(res.summary))
    if res.paths:
        print(f"run file: {res.paths[0]}")
    if args.json:
        from ..datasets.storage import write_json_atomic

        write_json_atomic(args.json, res.summary)
    return 0

"""``hybrid-planner eval``: run one configuration in PyBullet and print its metrics.

Examples::

    hybrid-planner eval                                   # the expert reference on 5 eval episodes
    hybrid-planner eval --model joint-transformer         # a diffusion policy, raw
    hybrid-planner eval --model joint-transformer --refine --forecast constant_velocity --episodes 101
    hybrid-planner eval --model expert --gui --episodes 1 # watch it (PyBullet GUI, real time)
    hybrid-planner eval --model linear --refine --forecast library --episodes validation   # tune here
    hybrid-planner eval --model linear --refine --forecast library --episodes test         # report
    hybrid-planner eval --model linear --episodes fresh_rotate180 --n 10   # 10 fresh episodes, rotate_180
    hybrid-planner eval --model linear --episodes 101 --backend ray --address HEAD:6379   # episodes as Ray tasks

``--episodes`` takes a number (the first N of the eval split, as before) or an episode set's name
(:data:`~hybrid_planner.evaluation.episodes.EPISODE_SETS`; docs/evaluation.md → Protocol).

The run file (``<out>/<name>.json`` + ``.npz``, see docs/evaluation.md) is what
``hybrid-planner viz --run`` and the figures read.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..robot.spheres import SphereModel
    from .planners import PlannerAdapter, ReferencePlanner

__all__ = ["add_arguments", "run", "format_row"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .._cli_args import output_dir, output_file, positive_int, seed_int
    from .episodes import EPISODE_SETS
    from .planners import FORECASTS, MODEL_CHOICES

    parser.add_argument("--model", default="expert", choices=MODEL_CHOICES,
                        help="what plans: 'expert' (plays the dataset's expert trajectories), 'linear' (non-learned "
                             "baseline proposal), or a diffusion policy (default expert)")
    parser.add_argument("--refine", action="store_true", help="refine every proposal with the QP")
    parser.add_argument("--forecast", default="static", choices=FORECASTS,
                        help="the refinement's ghost forecast (default static)")
    parser.add_argument("--episodes", type=_episodes_arg, default=5, metavar="N|NAME",
                        help="a number: the first N episodes of the eval split (default 5; 101 = all); or a set: "
                             f"{', '.join(EPISODE_SETS)} (docs/evaluation.md, Protocol)")
    parser.add_argument("--n", type=positive_int, default=None, metavar="N",
                        help="with a set name: its first N episodes (default all; fresh sets: 50)")
    parser.add_argument("--source", default="dataset", choices=("dataset", "synthetic"),
                        help="with a number: episodes from the shipped dataset's eval split (falls back to synthetic) "
                             "or built on the fly")
    parser.add_argument("--cache-dir", type=output_dir, default=None,
                        help="where generated fresh sets are cached (default $HYBRID_PLANNER_CACHE/episode_sets or "
                             "~/.cache/hybrid_planner/episode_sets)")
    parser.add_argument("--no-blend", action="store_true", help="ablation: no blending after a replan")
    parser.add_argument("--blend-all", action="store_true",
                        help="blend after every replan, also plans certified within limits (the thesis)")
    parser.add_argument("--replan-every", type=positive_int, default=8, help="steps between replans (default 8)")
    parser.add_argument("--no-monitor", action="store_true",
                        help="the thesis's loop: plan only every --replan-every steps (default: a refined plan is "
                             "also checked at every step between, Planner.monitor, and replanned at once when it "
                             "is no longer clear)")
    parser.add_argument("--no-phase-resume", action="store_true",
                        help="monitor only (the session-11 loop): do not try, between replans, to take a phase that a "
                             "stop left short on to its target (Planner.resume)")
    parser.add_argument("--ghost-placement", default=None, choices=("mirror_x", "rotate_180"),
                        help="how the ghost's recording is placed (rotate_180 shows it as a second Panda); default "
                             "mirror_x, or the set's placement for a fresh set")
    parser.add_argument("--no-mesh", action="store_true", help="skip the exact-mesh (coal) collision check")
    parser.add_argument("--no-substeps", action="store_true",
                        help="count collisions only at the 0.1 s steps (skip the check at every physics substep)")
    parser.add_argument("--gui", action="store_true", help="open the PyBullet GUI (real time)")
    parser.add_argument("--seed", type=seed_int, default=0, help="seed (policy sampling, synthetic episodes)")
    parser.add_argument("--out", type=output_dir, default=None,
                        help="folder for the run file (default runs/eval; with a set name runs/eval/<set>)")
    parser.add_argument("--no-resume", action="store_true", help="re-run even if a matching run file exists")
    parser.add_argument("--json", type=output_file, metavar="PATH", help="also write the summary row as JSON")
    parser.add_argument("--threads", type=positive_int, default=1, help="torch threads for the policies, >= 1 (default 1)")
    from ..cluster import add_backend_arguments

    add_backend_arguments(parser, "episode")


def build_planner(model: str, refine: bool, forecast: str | None, seed: int, sphere_model: SphereModel | None,
                  ghost_placement: str, ghost_x_offset: float, threads: int) -> ReferencePlanner | PlannerAdapter:
    """The planner of one configuration, as ``run`` builds it (each Ray worker calls this, through a
    ``functools.partial``, to build its own)."""
    from .planners import make_planner, set_torch_threads

    if model not in ("expert", "linear"):
        set_torch_threads(threads)
    return make_planner(model, refine=refine, forecast=forecast, seed=seed, sphere_model=sphere_model,
                        ghost_placement=ghost_placement, ghost_x_offset=ghost_x_offset)


def _episodes_arg(text: str):
    """``--episodes``: a positive integer, or an episode set's name."""
    from .episodes import EPISODE_SETS

    try:
        v = int(text)
    except ValueError:
        if text in EPISODE_SETS:
            return text
        raise argparse.ArgumentTypeError(f"expected a number of episodes or one of {', '.join(EPISODE_SETS)}, "
                                         f"got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a number >= 1, got {v}")
    return v


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


def format_row(s: dict) -> str:
    """A one-configuration summary, human readable (older summaries: missing columns shown as -)."""
    pe, ae = s["pos_err_cm"], s["ang_err_deg"]
    lv, lvd = s["limit_violations"], s["limit_violations_datasheet"]

    def num(k):
        return "-" if s.get(k) is None else f"{s[k]}"

    statuses = s.get("plan_statuses") or {}
    lines = [
        f"{s['name']}: {s['episodes']} episodes",
        "  final error     " + "  ".join(f"{k} {pe[k]:.2f} cm ({ae[k]:.2f}°)" for k in ("pick", "place", "retract", "avg")),
        f"  collision-free  per step: {_pct(s.get('success_rate'))} spheres, {_pct(s.get('success_rate_mesh'))} meshes,"
        f" {_pct(s.get('success_rate_both'))} both",
        f"                  substeps: {_pct(s.get('success_rate_substep'))} spheres, "
        f"{_pct(s.get('success_rate_mesh_substep'))} meshes, {_pct(s.get('success_rate_both_substep'))} both",
        f"  collisions      per step: spheres {num('collisions_sphere')}, meshes {num('collisions_mesh')}; "
        f"substeps: spheres {num('collisions_sphere_substep')}, meshes {num('collisions_mesh_substep')} (colliding phases)",
        f"  limit violations cuRobo vel/acc/jerk {lv['vel']}/{lv['acc']}/{lv['jerk']}, "
        f"datasheet {lvd['vel']}/{lvd['acc']}/{lvd['jerk']} ((step, joint) entries)",
        f"  planning        median {s['plan_ms']['median']:.1f} ms, p95 {s['plan_ms']['p95']:.1f} ms "
        f"({s['plan_ms']['calls']} calls)" if s["plan_ms"]["median"] is not None else "  planning        -",
        "  plan statuses   " + (", ".join(f"{k} {v}" for k, v in statuses.items()) or "-")
        + f"; fallback_stop calls {num('plan_calls_fallback_stop')}",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from .config import EvalConfig
    from .episodes import FRESH_SETS, load_episode_set, load_eval_episodes
    from .planners import Unavailable, config_name
    from .run import run_config

    by_name = isinstance(args.episodes, str)
    placement = args.ghost_placement
    if placement is None:
        placement = FRESH_SETS[args.episodes].placement if by_name and args.episodes in FRESH_SETS else "mirror_x"
    if args.n is not None and not by_name:
        print("hybrid-planner eval: --n goes with a set name (--episodes validation --n 10)", file=sys.stderr)
        return 2
    from .._cli_args import check_output
    from ..cluster import ray_config_from_args

    cluster = ray_config_from_args(args)
    if cluster is not None and args.gui:
        print("hybrid-planner eval: --gui shows the episodes here; it does not go with --backend ray", file=sys.stderr)
        return 2
    out = args.out if args.out is not None else ("runs/eval/" + args.episodes if by_name else "runs/eval")
    check_output(out, "dir", "--out")  # before any episode runs
    cfg = EvalConfig(blend=not args.no_blend, blend_smooth=args.blend_all, replan_every=args.replan_every, ghost_placement=placement,
                     mesh_check=not args.no_mesh, substep_check=not args.no_substeps, gui=args.gui, realtime=args.gui,
                     seed=args.seed, monitor=not args.no_monitor,
                     resume=not args.no_phase_resume)
    refine = bool(args.refine)
    forecast = args.forecast if refine else None
    if by_name:
        episodes, source = load_episode_set(args.episodes, args.n, cfg, cache_dir=args.cache_dir, progress=True)
    else:
        episodes, source = load_eval_episodes(args.episodes, seed=args.seed, config=cfg, prefer=args.source)
    import functools

    factory = functools.partial(build_planner, args.model, refine, forecast, args.seed, episodes[0].sphere_model,
                                cfg.ghost_placement, cfg.ghost_x_offset, args.threads)
    try:
        planner = factory()
    except Unavailable as exc:
        print(f"hybrid-planner eval: {args.model}: not available: {exc}", file=sys.stderr)
        return 3
    if args.model == "expert" and any(ep.reference_q is None for ep in episodes):
        print("hybrid-planner eval: the episodes carry no expert trajectories", file=sys.stderr)
        return 2
    name = config_name(args.model, refine, forecast, blend=cfg.blend, replan_every=cfg.replan_every,
                       blend_smooth=cfg.blend_smooth)
    print(f"episodes: {source}")
    res = run_config(name, planner, episodes, cfg, out_dir=out, resume=not args.no_resume, source=source,
                     cluster=cluster, planner_factory=factory if cluster is not None else None)
    print(format_row(res.summary))
    if res.paths:
        print(f"run file: {res.paths[0]}")
    if args.json:
        from ..datasets.storage import write_json_atomic

        write_json_atomic(args.json, res.summary)
    return 0

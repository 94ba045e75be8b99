"""``hybrid-planner data``: generate (resumable, parallel), verify and export the datasets.

Examples::

    hybrid-planner data generate --dataset all --workers 2          # thesis sizes, shipped folder
    hybrid-planner data generate --dataset ghost --episodes 10 --out-dir /tmp/ds --work-dir /tmp/ds/work
    hybrid-planner data verify --json verify.json
    hybrid-planner data export --dataset collision_avoidance --format parquet --out ca.parquet
"""

from __future__ import annotations

import argparse
import json
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="data_command", metavar="ACTION")
    g = sub.add_parser("generate", help="generate or resume a dataset (atomic chunks; safe to interrupt)")
    g.add_argument("--dataset", choices=("ghost", "collision_avoidance", "all"), default="all")
    g.add_argument("--episodes", type=int, default=None, help="kept episodes (default: thesis size 2000 / 501)")
    g.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--out-dir", default=None, help="dataset folder (default: hybrid_planner/data/datasets)")
    g.add_argument("--work-dir", default=None, help="chunk folder for resuming (default: <out-dir>/_work)")
    g.add_argument("--obstacle-mode", choices=("time_indexed", "static_initial"), default="time_indexed",
                   help="collision avoidance: the expert's obstacle mode for the kept plans")
    g.add_argument("--placement", choices=("mirror_x", "rotate_180"), default="mirror_x",
                   help="collision avoidance: where the ghost stands (default mirror_x, as the thesis)")
    g.add_argument("--n-eval", type=int, default=None, help="collision avoidance: evaluation episodes (default 101)")
    g.add_argument("--chunk-size", type=int, default=None)
    g.add_argument("--no-progress", action="store_true")
    v = sub.add_parser("verify", help="check the datasets and write a JSON report")
    v.add_argument("--out-dir", default=None, help="dataset folder (default: shipped)")
    v.add_argument("--json", default="dataset_verification.json", help="report path")
    v.add_argument("--no-mesh", action="store_true", help="skip the exact-mesh (coal) check")
    v.add_argument("--mesh-episodes", type=int, default=None, help="check only the first N episodes on meshes")
    e = sub.add_parser("export", help="write a wide table (thesis layout) to CSV or Parquet")
    e.add_argument("--dataset", choices=("ghost", "collision_avoidance"), required=True)
    e.add_argument("--format", choices=("csv", "parquet"), default="parquet")
    e.add_argument("--out", required=True)
    e.add_argument("--out-dir", default=None, help="dataset folder (default: shipped)")
    e.add_argument("--episodes", type=int, default=None, help="export only the first N episodes")


def run(args) -> int:
    from pathlib import Path

    from ..errors import OutOfRangeError
    from .storage import default_dataset_dir

    cmd = getattr(args, "data_command", None)
    if cmd is None:
        print("usage: hybrid-planner data {generate,verify,export} ...", file=sys.stderr)
        return 2
    out_dir = Path(args.out_dir) if args.out_dir else default_dataset_dir()
    if cmd == "generate":
        from .generate import default_config, generate

        work = Path(args.work_dir) if args.work_dir else out_dir / "_work"
        names = ["ghost", "collision_avoidance"] if args.dataset == "all" else [args.dataset]
        if args.episodes is not None and args.episodes < 1:
            raise OutOfRangeError("--episodes", f"must be >= 1, got {args.episodes}")
        for name in names:
            kw = {"seed": args.seed}
            if args.chunk_size is not None:
                kw["chunk_size"] = args.chunk_size
            if name == "collision_avoidance":
                kw.update(obstacle_mode=args.obstacle_mode, placement=args.placement, ghost_dir=str(out_dir))
                if args.n_eval is not None:
                    kw["n_eval"] = args.n_eval
                elif args.episodes is not None:
                    kw["n_eval"] = max(0, min(101, round(args.episodes * 101 / 501)))
            cfg = default_config(name, args.episodes, **kw)
            summary = generate(cfg, work, workers=args.workers, progress=not args.no_progress, out_dir=out_dir)
            print(json.dumps(summary))
        return 0
    if cmd == "verify":
        from .verify import format_summary, verify_all

        report = verify_all(out_dir, mesh_check=not args.no_mesh, max_mesh_episodes=args.mesh_episodes,
                            out_json=args.json)
        print(format_summary(report))
        print(f"report written to {args.json}")
        return 0
    if cmd == "export":
        from .storage import load_dataset

        ds = load_dataset(args.dataset, out_dir)
        eps = None
        if args.episodes is not None:
            if args.episodes < 1:
                raise OutOfRangeError("--episodes", f"must be >= 1, got {args.episodes}")
            eps = list(range(min(args.episodes, ds.episodes)))
        path = ds.to_csv(args.out, eps) if args.format == "csv" else ds.to_parquet(args.out, eps)
        print(f"wrote {path}")
        return 0
    return 2

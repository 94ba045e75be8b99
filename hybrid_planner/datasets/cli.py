"""``hybrid-planner data``: generate (resumable, parallel), verify and export the datasets.

Examples::

    hybrid-planner data generate --dataset all --workers 2          # thesis sizes, into ./datasets
    hybrid-planner data generate --dataset ghost --episodes 10 --out-dir /tmp/ds --work-dir /tmp/ds/work
    hybrid-planner data generate --dataset ghost --backend ray --address HEAD:6379   # on a Ray cluster
    hybrid-planner data verify --json verify.json                   # the shipped datasets
    hybrid-planner data export --dataset collision_avoidance --format parquet --out ca.parquet

``generate`` never writes into the installed package: its default ``--out-dir`` is ``datasets``
under the current directory. Bad arguments and output paths that cannot be written end in
argparse's usage error before any work starts.
"""

from __future__ import annotations

import argparse
import json
import sys

#: ``data generate``'s default output folder, relative to the current directory (never the package).
DEFAULT_GENERATE_DIR = "datasets"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .._cli_args import input_dir, nonneg_int, output_dir, output_file, positive_int, seed_int

    sub = parser.add_subparsers(dest="data_command", metavar="ACTION")
    g = sub.add_parser("generate", help="generate or resume a dataset (atomic chunks; safe to interrupt)")
    g.add_argument("--dataset", choices=("ghost", "collision_avoidance", "all"), default="all")
    g.add_argument("--episodes", type=positive_int, default=None, help="kept episodes (default: thesis size 2000 / 501)")
    g.add_argument("--workers", type=positive_int, default=None,
                   help="parallel processes (default 2); with --backend ray: at most this many chunks at once "
                        "(default: the cluster's CPUs)")
    g.add_argument("--seed", type=seed_int, default=0)
    g.add_argument("--out-dir", type=output_dir, default=DEFAULT_GENERATE_DIR,
                   help=f"dataset folder (default: ./{DEFAULT_GENERATE_DIR}, never the installed package)")
    g.add_argument("--work-dir", type=output_dir, default=None, help="chunk folder for resuming (default: <out-dir>/_work)")
    g.add_argument("--ghost-dir", type=input_dir, default=None,
                   help="collision avoidance: folder of the ghost.npz it moves against (default: --out-dir)")
    g.add_argument("--obstacle-mode", choices=("time_indexed", "static_initial"), default="time_indexed",
                   help="collision avoidance: the expert's obstacle mode for the kept plans")
    g.add_argument("--placement", choices=("mirror_x", "rotate_180"), default="mirror_x",
                   help="collision avoidance: where the ghost stands (default mirror_x, as the thesis)")
    g.add_argument("--n-eval", type=nonneg_int, default=None, help="collision avoidance: evaluation episodes (default 101)")
    g.add_argument("--split-from", type=positive_int, default=None, metavar="N",
                   help="collision avoidance: draw the evaluation split among the first N episodes as a dataset of N "
                        "does (the rest are training): --episodes 5000 --split-from 501 keeps the shipped split")
    g.add_argument("--chunk-size", type=positive_int, default=None)
    g.add_argument("--no-progress", action="store_true")
    from ..cluster import add_backend_arguments

    add_backend_arguments(g, "chunk of attempts")
    v = sub.add_parser("verify", help="check the datasets and write a JSON report (exit 1 when a dataset is "
                                      "damaged or none is found)")
    v.add_argument("--out-dir", type=input_dir, default=None, help="dataset folder (default: shipped)")
    v.add_argument("--json", type=output_file, default="dataset_verification.json", help="report path")
    v.add_argument("--no-mesh", action="store_true", help="skip the exact-mesh (coal) check")
    v.add_argument("--mesh-episodes", type=positive_int, default=None, help="check only the first N episodes on meshes")
    e = sub.add_parser("export", help="write a wide table (thesis layout) to CSV or Parquet")
    e.add_argument("--dataset", choices=("ghost", "collision_avoidance"), required=True)
    e.add_argument("--format", choices=("csv", "parquet"), default="parquet")
    e.add_argument("--out", type=output_file, required=True)
    e.add_argument("--out-dir", type=input_dir, default=None, help="dataset folder (default: shipped)")
    e.add_argument("--episodes", type=positive_int, default=None, help="export only the first N episodes")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .storage import default_dataset_dir

    cmd = getattr(args, "data_command", None)
    if cmd is None:
        print("usage: hybrid-planner data {generate,verify,export} ...", file=sys.stderr)
        return 2
    out_dir = Path(args.out_dir) if args.out_dir else default_dataset_dir()
    if cmd == "generate":
        from .._cli_args import check_output
        from ..cluster import ray_config_from_args, ray_session
        from .generate import _preflight, default_config, generate

        cluster = ray_config_from_args(args)
        work = check_output(args.work_dir if args.work_dir else out_dir / "_work", "dir", "--work-dir")
        names = ["ghost", "collision_avoidance"] if args.dataset == "all" else [args.dataset]
        ghost_dir = str(args.ghost_dir) if args.ghost_dir else str(out_dir)
        cfgs = []
        for name in names:
            kw = {"seed": args.seed}
            if args.chunk_size is not None:
                kw["chunk_size"] = args.chunk_size
            if name == "collision_avoidance":
                kw.update(obstacle_mode=args.obstacle_mode, placement=args.placement, ghost_dir=ghost_dir)
                if getattr(args, "split_from", None) is not None:
                    kw["split_from"] = args.split_from
                if args.n_eval is not None:
                    kw["n_eval"] = args.n_eval
                elif args.episodes is not None:
                    base = args.split_from if args.split_from is not None else args.episodes
                    kw["n_eval"] = max(0, min(101, round(base * 101 / 501)))
            cfgs.append(default_config(name, args.episodes, **kw))
        if args.dataset == "collision_avoidance":  # with "all" the ghost dataset is made first
            _preflight(cfgs[0])  # fails at once, before any worker starts
        workers = args.workers if args.workers is not None or cluster is not None else 2
        if cluster is None:
            for cfg in cfgs:
                print(json.dumps(generate(cfg, work, workers=workers, progress=not args.no_progress, out_dir=out_dir)))
            return 0
        with ray_session(cluster):  # one Ray for both datasets
            for cfg in cfgs:
                print(json.dumps(generate(cfg, work, workers=workers, progress=not args.no_progress, out_dir=out_dir,
                                          cluster=cluster)))
        return 0
    if cmd == "verify":
        from .verify import format_summary, verify_all

        report = verify_all(out_dir, mesh_check=not args.no_mesh, max_mesh_episodes=args.mesh_episodes,
                            out_json=args.json)
        print(format_summary(report))
        print(f"report written to {args.json}")
        errors = {n: r for n, r in report["datasets"].items() if "error" in r}
        damaged = [n for n, r in errors.items() if not r.get("missing")]
        if damaged or len(errors) == len(report["datasets"]):  # a damaged dataset, or none found
            for n, r in errors.items():
                print(f"hybrid-planner data verify: {n}: {r['error']}", file=sys.stderr)
            return 1
        return 0
    if cmd == "export":
        from .storage import load_dataset

        ds = load_dataset(args.dataset, out_dir)
        eps = None
        if args.episodes is not None:
            eps = list(range(min(args.episodes, ds.episodes)))
        path = ds.to_csv(args.out, eps) if args.format == "csv" else ds.to_parquet(args.out, eps)
        print(f"wrote {path}")
        return 0
    return 2

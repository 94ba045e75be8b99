"""``hybrid-planner policy-eval``: offline open-loop metrics of trained policies on the eval split.

::

    hybrid-planner policy-eval --models joint-transformer joint-unet --n 4 --json results/policies.json
    hybrid-planner policy-eval --path runs/joint-unet --max-phases 30
"""

from __future__ import annotations

import argparse

from .config import MODEL_NAMES

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    from .._cli_args import device_arg, input_dir, int_in, nonneg_int, output_file, positive_int, seed_int
    from .config import MAX_SAMPLES

    p.add_argument("--models", nargs="*", default=None, choices=MODEL_NAMES, help="shipped models (default: all shipped)")
    p.add_argument("--path", type=input_dir, default=None, help="a model folder instead of a shipped model")
    p.add_argument("--n", type=int_in(1, MAX_SAMPLES), default=4, help="proposals per observation")
    p.add_argument("--steps", type=int_in(0, 33), nargs="*", default=[0, 8, 16, 24, 32], help="observation steps t")
    p.add_argument("--max-phases", type=positive_int, default=None, help="use only the first eval phases")
    p.add_argument("--seed", type=seed_int, default=0)
    p.add_argument("--threads", type=positive_int, default=2, help="torch CPU threads, >= 1 (default 2)")
    p.add_argument("--device", type=device_arg, default="cpu", help="cpu, cuda, cuda:N or mps (one this machine has)")
    p.add_argument("--dataset-dir", type=input_dir, default=None)
    p.add_argument("--synthetic", type=nonneg_int, default=0, metavar="N", help="evaluate on N synthetic phases (smoke tests)")
    p.add_argument("--json", type=output_file, default=None, help="write the metrics (a list, one entry per model) here")


def run(args: argparse.Namespace) -> int:
    from ._deps import require_torch
    from .metrics import format_metrics, offline_metrics

    torch = require_torch()
    torch.set_num_threads(args.threads)
    from . import load_policy, shipped_models
    from .train_cli import load_phase_sets

    if args.path:
        policies = [load_policy("", path=args.path, device=args.device)]
    else:
        names = args.models or list(shipped_models())
        if not names:
            from ..errors import InputError
            raise InputError("models", "no policy checkpoint is shipped yet; pass --path <model folder>")
        policies = [load_policy(n, device=args.device) for n in names]
    _, eval_set = load_phase_sets(args.dataset_dir, None, args.synthetic, progress=True)
    results = []
    for pol in policies:
        m = offline_metrics(pol, eval_set, steps=tuple(args.steps), n=args.n, seed=args.seed,
                            max_phases=args.max_phases, progress=True)
        print(format_metrics(m))
        results.append(m)
    if args.json:
        from .checkpoint import atomic_write_json
        atomic_write_json(args.json, results)
        print(f"wrote {args.json}")
    return 0

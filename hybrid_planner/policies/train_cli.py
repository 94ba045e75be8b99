"""``hybrid-planner train``: train one diffusion policy on the collision-avoidance dataset.

::

    hybrid-planner train --model joint-transformer --out runs/joint-transformer        # cpu-small preset
    hybrid-planner train --model joint-unet --size thesis --device cuda --out runs/ju   # thesis size on a GPU
    hybrid-planner train --model joint-transformer --estimate                            # time per epoch, then exit
    hybrid-planner train --model joint-unet --synthetic 64 --epochs 2 --out /tmp/smoke   # no dataset needed
    torchrun --nproc_per_node 2 -m hybrid_planner.cli train --distributed --model joint-unet --threads 1 --out runs/ju

Run it again with the same arguments after a kill and it resumes from ``<out>/last.safetensors``.
``--distributed`` (under ``torchrun``): DistributedDataParallel over its processes, ``--batch-size``
the global batch; rank 0 writes the same files (docs/scale.md, :mod:`hybrid_planner.policies.distributed`).
The model folder to ship is ``<out>`` itself (``model.safetensors`` + ``config.json``).
"""

from __future__ import annotations

import argparse
import os
from typing import TYPE_CHECKING

from .config import MODEL_NAMES, SIZES

if TYPE_CHECKING:
    from .data import PhaseSet

__all__ = ["add_arguments", "run", "load_phase_sets"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    from .._cli_args import device_or_auto, nonneg_int, output_dir, positive_float, positive_int, seed_int

    p.add_argument("--model", required=True, choices=MODEL_NAMES, help="which of the four policies")
    p.add_argument("--size", default="cpu-small", choices=SIZES, help="size preset (default cpu-small)")
    p.add_argument("--out", type=output_dir, default=None, help="run folder (default runs/<model>)")
    p.add_argument("--epochs", type=positive_int, default=None, help="epochs (each visits every (phase, step) pair once)")
    p.add_argument("--batch-size", type=positive_int, default=None)
    p.add_argument("--lr", type=positive_float, default=None, help="peak learning rate")
    p.add_argument("--warmup-steps", type=nonneg_int, default=None)
    p.add_argument("--seed", type=seed_int, default=None)
    p.add_argument("--threads", type=positive_int, default=None, help="torch CPU threads, >= 1 (default: the preset's)")
    p.add_argument("--device", type=device_or_auto, default="auto",
                   help="cpu, cuda, cuda:N, mps, or auto (cuda if available); one this machine has")
    p.add_argument("--eval-every", type=positive_int, default=None,
                   help="epochs between reverse-diffusion evaluations, >= 1 (default: the preset's)")
    p.add_argument("--eval-phases", type=nonneg_int, default=None, help="eval phases per evaluation (0: all)")
    p.add_argument("--max-minutes", type=positive_float, default=None, help="stop (resumably) after this wall time")
    p.add_argument("--no-resume", action="store_true", help="start over even if <out>/last.safetensors exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--dataset-dir", default=None, help="folder of collision_avoidance.npz (default: the package's)")
    p.add_argument("--max-episodes", type=positive_int, default=None, help="use only the first episodes of each split")
    p.add_argument("--synthetic", type=nonneg_int, default=0, metavar="N",
                   help="train on N synthetic phases instead of the dataset (smoke tests)")
    p.add_argument("--estimate", action="store_true", help="time a few training steps, print the time per epoch, exit")
    p.add_argument("--distributed", action="store_true",
                   help="data-parallel over the processes torchrun starts (DDP; gloo on cpu, NCCL on cuda, one GPU per "
                        "process): torchrun --nproc_per_node N -m hybrid_planner.cli train --distributed ...; "
                        "--batch-size is then the global batch, split evenly over the N processes")


def load_phase_sets(dataset_dir: str | os.PathLike | None = None, max_episodes: int | None = None, synthetic: int = 0,
                    progress: bool = True) -> tuple[PhaseSet, PhaseSet]:
    """(train, eval) :class:`~hybrid_planner.policies.data.PhaseSet` of the collision-avoidance dataset."""
    from .data import PhaseSet, synthetic_phases

    if synthetic:
        return synthetic_phases(synthetic, seed=0), synthetic_phases(max(4, synthetic // 4), seed=1)
    from ..datasets import load_dataset

    ds = load_dataset("collision_avoidance", dataset_dir)
    return (PhaseSet.from_dataset(ds, "train", max_episodes=max_episodes, progress=progress),
            PhaseSet.from_dataset(ds, "eval", max_episodes=max_episodes, progress=progress))


def _config(args):
    from .config import preset

    over = {k: v for k, v in {
        "epochs": args.epochs, "batch_size": args.batch_size, "lr": args.lr, "warmup_steps": args.warmup_steps,
        "seed": args.seed, "num_threads": args.threads, "eval_every": args.eval_every,
        "eval_phases": args.eval_phases, "max_minutes": args.max_minutes}.items() if v is not None}
    return preset(args.model, args.size, **over)


def run(args: argparse.Namespace) -> int:
    import json
    import os

    from ._deps import require_torch

    torch = require_torch()
    from .distributed import check_launch

    check_launch(args.distributed)
    if args.distributed and args.estimate:
        from ..errors import InputError

        raise InputError("--estimate", "times one process; run it without torchrun and --distributed")
    cfg = _config(args)
    main = True
    if args.distributed:
        from .distributed import per_rank_batch

        per_rank_batch(cfg.train.batch_size, int(os.environ["WORLD_SIZE"]))  # before any data is loaded
        main = os.environ["RANK"] == "0"
    out = args.out or f"runs/{cfg.name}"
    if not args.estimate:
        from .._cli_args import check_output

        check_output(out, "dir", "--out")  # before the data is loaded
    device = args.device
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if cfg.train.num_threads:
        torch.set_num_threads(cfg.train.num_threads)
    train_set, eval_set = load_phase_sets(args.dataset_dir, args.max_episodes, args.synthetic,
                                          not args.no_progress and main)
    if main:
        print(f"{cfg.name} ({cfg.size}): {len(train_set)} train phases, {len(eval_set)} eval phases, device {device}, "
              f"{torch.get_num_threads()} threads")
    if args.estimate:
        from .train import estimate_epoch_time

        est = estimate_epoch_time(cfg, train_set, device=device)
        print(json.dumps(est, indent=1))
        return 0
    from .train import train

    if args.distributed:
        return _run_distributed(args, cfg, train_set, eval_set, out, device)
    res = train(cfg, train_set, eval_set, out, device=device, resume=not args.no_resume, progress=not args.no_progress)
    _report(res)
    return 0


def _run_distributed(args, cfg, train_set, eval_set, out, device: str) -> int:
    """One torchrun process: join the group, train its share, leave; rank 0 reports."""
    from .distributed import destroy_process_group, init_process_group
    from .train import train

    ctx, dev = init_process_group(device)
    try:
        if ctx.is_main:
            print(f"distributed: {ctx.world_size} processes ({ctx.backend}), global batch {cfg.train.batch_size} = "
                  f"{cfg.train.batch_size // ctx.world_size} per process")
        res = train(cfg, train_set, eval_set, out, device=dev, resume=not args.no_resume,
                    progress=not args.no_progress, distributed=True)
        if ctx.is_main:
            _report(res)
    finally:
        destroy_process_group()
    return 0


def _report(res) -> None:
    print(f"{res.status}: {res.epochs_done} epochs, {res.steps} steps, {res.n_parameters:,} parameters, "
          f"{res.seconds_per_epoch:.1f} s/epoch, train loss {res.train_loss:.4f}"
          + (f", eval loss {res.eval_loss:.4f}" if res.eval_loss is not None else "") + f"; model folder {res.out_dir}")
    if res.last_eval:
        print(f"last eval: final position {res.last_eval['final_pos_cm_median']:.2f} cm (median), "
              f"angle {res.last_eval['final_ang_deg_median']:.2f} deg (median)")

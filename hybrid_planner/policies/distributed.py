"""Data-parallel training with torch's own ``torchrun`` and ``DistributedDataParallel``.

``torchrun --nproc_per_node N -m hybrid_planner.cli train --distributed ...`` starts N processes;
each runs :func:`hybrid_planner.policies.train.train` with ``distributed=True`` on its share of
every batch (gloo on the CPU, NCCL on CUDA, one GPU per process: ``cuda:LOCAL_RANK``):

* **batch**: ``TrainConfig.batch_size`` is the **global** batch, one optimiser step's samples over
  all processes; each process takes ``batch_size / N`` (:func:`per_rank_batch`: N must divide it).
  DDP averages the gradients, so a step is the same mean-loss step as one process with that batch.
* **sample order**: an epoch is every (phase, step t) pair once, split over the processes by
  ``torch.utils.data.DistributedSampler(seed=TrainConfig.seed)`` with ``set_epoch(epoch)``
  (:func:`epoch_indices`; it pads with a few repeated samples so that every process has as many).
  The noise and diffusion steps come from a generator seeded by (seed, epoch, rank)
  (:func:`noise_generator`), so a run resumed from an epoch's checkpoint continues exactly.
* **writing**: rank 0 writes the same checkpoint files as a single process (``last.safetensors``,
  the model folder, ``history.json``); the others wait at a barrier. The resume state records the
  world size, and a run is resumed only with the same one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError
from ._deps import require_torch

if TYPE_CHECKING:
    import torch
    from torch.nn.parallel import DistributedDataParallel

    from .diffusion import DiffusionModel
else:
    torch = require_torch()

__all__ = ["DistContext", "under_torchrun", "check_launch", "init_process_group", "destroy_process_group",
           "current_context", "per_rank_batch", "epoch_indices", "noise_generator", "sum_across", "broadcast_flag",
           "barrier", "steps_per_epoch", "LossModule", "wrap", "TORCHRUN_HINT"]

#: How to start a distributed run (what the errors say).
TORCHRUN_HINT = "torchrun --nproc_per_node N -m hybrid_planner.cli train --distributed ..."


@dataclass(frozen=True)
class DistContext:
    """This process's place in the process group: ``rank`` of ``world_size``, ``local_rank`` on its
    node, the torch.distributed ``backend`` (``gloo`` / ``nccl``)."""

    rank: int
    world_size: int
    local_rank: int
    backend: str

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that logs and writes."""
        return self.rank == 0

    def to_dict(self) -> dict:
        return {"world_size": self.world_size, "backend": self.backend}


def under_torchrun() -> bool:
    """Whether torchrun's environment (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``) is set."""
    return all(k in os.environ for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"))


def check_launch(distributed: bool, option: str = "--distributed") -> None:
    """``--distributed`` needs torchrun's environment, and several processes under torchrun need
    ``--distributed`` (else each would train alone and all would write the same folder)."""
    if distributed and not under_torchrun():
        raise InputError(option, f"needs the processes torchrun starts (RANK, WORLD_SIZE, LOCAL_RANK are not set): "
                                 f"run `{TORCHRUN_HINT}`")
    if not distributed and under_torchrun() and int(os.environ["WORLD_SIZE"]) > 1:
        raise InputError(option, f"{os.environ['WORLD_SIZE']} processes were started by torchrun without "
                                 f"--distributed: each would train alone into the same folder; pass --distributed")


def init_process_group(device: str) -> tuple[DistContext, torch.device]:
    """Join torchrun's process group: gloo for ``cpu``, NCCL for ``cuda`` (this process's GPU:
    ``cuda:LOCAL_RANK``). Returns ``(DistContext, torch.device)``."""
    import torch.distributed as dist

    check_launch(True)
    local_rank = int(os.environ["LOCAL_RANK"])
    dev = torch.device(device)
    if dev.type == "cuda":
        dev = torch.device("cuda", local_rank)
        torch.cuda.set_device(dev)
        backend = "nccl"
    elif dev.type == "cpu":
        backend = "gloo"
    else:
        raise InputError("--device", f"distributed training runs on cpu (gloo) or cuda (NCCL), not {str(dev)!r}")
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)
    return current_context(), dev


def destroy_process_group() -> None:
    """Leave the process group (if this process joined one)."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def current_context(field: str = "distributed") -> DistContext:
    """The :class:`DistContext` of the initialised process group, or InputError naming ``field``."""
    import torch.distributed as dist

    if not (dist.is_available() and dist.is_initialized()):
        raise InputError(field, f"no torch.distributed process group is initialised: start the processes with "
                                f"`{TORCHRUN_HINT}` (or call init_process_group first)")
    return DistContext(rank=dist.get_rank(), world_size=dist.get_world_size(),
                       local_rank=int(os.environ.get("LOCAL_RANK", dist.get_rank())), backend=str(dist.get_backend()))


def per_rank_batch(global_batch: int, world_size: int) -> int:
    """Each process's share of the global batch; InputError naming ``batch_size`` when the world size
    does not divide it."""
    if global_batch % world_size:
        raise InputError("batch_size", f"is the global batch, split evenly over the {world_size} processes; "
                                       f"{global_batch} is not a multiple of {world_size} (use e.g. "
                                       f"{max(world_size, global_batch - global_batch % world_size)})")
    return global_batch // world_size


def epoch_indices(n_samples: int, ctx: DistContext, seed: int, epoch: int,
                  device: torch.device | str | None = None) -> torch.Tensor:
    """This rank's sample indices of epoch ``epoch`` (DistributedSampler, shuffled with ``seed``)."""
    from torch.utils.data import DistributedSampler

    # the sampler only takes len() of its dataset: the range of sample indices stands in for it
    sampler: DistributedSampler[int] = DistributedSampler(
        range(n_samples), num_replicas=ctx.world_size, rank=ctx.rank,  # type: ignore[arg-type]  # see above
        shuffle=True, seed=int(seed), drop_last=False)
    sampler.set_epoch(int(epoch))
    return torch.as_tensor(list(sampler), dtype=torch.long, device=device)


def steps_per_epoch(n_samples: int, ctx: DistContext, batch: int) -> int:
    """Optimiser steps of one epoch: this rank's (padded) share in batches of ``batch``."""
    per_rank = -(-n_samples // ctx.world_size)
    return -(-per_rank // batch)


def noise_generator(seed: int, epoch: int, rank: int) -> torch.Generator:
    """The CPU generator of the noise and diffusion steps of ``rank`` in epoch ``epoch``."""
    state = np.random.SeedSequence([int(seed), 1, int(epoch), int(rank)]).generate_state(1, np.uint64)[0]
    return torch.Generator().manual_seed(int(state) >> 1)


def sum_across(*values: float) -> list[float]:
    """The sums of ``values`` over every process (float64)."""
    import torch.distributed as dist

    t = torch.tensor(values, dtype=torch.float64)
    if dist.get_backend() == "nccl":
        t = t.cuda()
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return [float(v) for v in t.cpu()]


def broadcast_flag(flag: bool) -> bool:
    """Rank 0's ``flag`` on every process (e.g. its wall-clock limit: every process stops together)."""
    import torch.distributed as dist

    t = torch.tensor([int(bool(flag))], dtype=torch.int64)
    if dist.get_backend() == "nccl":
        t = t.cuda()
    dist.broadcast(t, src=0)
    return bool(int(t.item()))


def barrier() -> None:
    import torch.distributed as dist

    dist.barrier()


class LossModule(torch.nn.Module):
    """The diffusion loss as a module's ``forward(obs, t, act, generator)`` (what DDP wraps, so that
    its hooks see the whole network's parameters)."""

    def __init__(self, model: DiffusionModel):
        super().__init__()
        self.model = model

    def forward(self, obs: torch.Tensor, t: torch.Tensor, act: torch.Tensor,
                generator: torch.Generator | None) -> torch.Tensor:
        return self.model.loss(obs, t, act, generator)


def wrap(model: DiffusionModel, device: torch.device) -> DistributedDataParallel:
    """``model``'s loss wrapped in DistributedDataParallel (one device per process)."""
    from torch.nn.parallel import DistributedDataParallel

    ids = [device.index] if device.type == "cuda" else None
    return DistributedDataParallel(LossModule(model), device_ids=ids)

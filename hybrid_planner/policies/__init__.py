"""Diffusion policies (Chi et al., Diffusion Policy; thesis 3.2): four models that propose a
whole 34-step phase from the 34 x 509 masked history.

=========================  ==========================================================
``joint-unet``             1-D FiLM U-Net, predicts 34 x 7 joints (rad)
``joint-transformer``      transformer decoder, predicts 34 x 7 joints
``cartesian-unet``         1-D FiLM U-Net, predicts 34 x 7 poses (x, y, z, w, i, j, k), w >= 0
``cartesian-transformer``  transformer decoder, predicts 34 x 7 poses (IK gives joints)
=========================  ==========================================================

Quick use::

    import torch
    from hybrid_planner.policies import load_policy
    policy = load_policy("joint-transformer")                    # shipped checkpoint
    props = policy.sample(history, n=8, generator=torch.Generator().manual_seed(0))
    props.joints   # (8, 34, 7) rad;  props.poses  # (8, 34, 7)

Training: ``hybrid-planner train --model joint-transformer --out runs/jt`` (see docs/policies.md).
Heavy dependencies (torch, diffusers) are imported only when a model is built or loaded.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import InputError, UnknownNameError
from .config import MODEL_NAMES, SIZES, PolicyConfig, preset

if TYPE_CHECKING:
    import torch

    from .policy import DiffusionPolicy

__all__ = ["MODEL_NAMES", "SIZES", "PolicyConfig", "preset", "load_policy", "checkpoint_dir", "shipped_models",
           "CheckpointNotShippedError", "DiffusionPolicy", "Proposals"]


class CheckpointNotShippedError(InputError, FileNotFoundError):
    """A model name is valid but its checkpoint is not in the package (yet)."""

    def __init__(self, field: str, message: str):
        InputError.__init__(self, field, message)

    def __str__(self) -> str:
        return ValueError.__str__(self)


def checkpoint_dir(name: str) -> Path:
    """``hybrid_planner/checkpoints/<name>`` (whether or not it exists)."""
    if name not in MODEL_NAMES:
        raise UnknownNameError("name", f"unknown policy {name!r}; valid names: {', '.join(MODEL_NAMES)}")
    return Path(__file__).resolve().parent.parent / "checkpoints" / name


def shipped_models() -> tuple[str, ...]:
    """The model names whose checkpoint (model.safetensors + config.json) is in the package."""
    return tuple(n for n in MODEL_NAMES
                 if (checkpoint_dir(n) / "model.safetensors").is_file() and (checkpoint_dir(n) / "config.json").is_file())


def load_policy(name: str, device: str | torch.device = "cpu", *, path: str | os.PathLike | None = None,
                **kwargs: Any) -> DiffusionPolicy:
    """A trained policy by name (``"joint-transformer"``, ...) from the shipped checkpoints, or from ``path``.

    Raises:
        UnknownNameError: ``name`` is not one of :data:`MODEL_NAMES` (the message lists them).
        CheckpointNotShippedError: the name is valid but no checkpoint is shipped (also a FileNotFoundError).
    """
    from .policy import DiffusionPolicy

    directory = Path(path) if path is not None else checkpoint_dir(name)
    if not (directory / "model.safetensors").is_file() or not (directory / "config.json").is_file():
        raise CheckpointNotShippedError(
            "name", f"no checkpoint for {name!r} in {str(directory)!r} (model.safetensors + config.json); "
                    f"shipped: {', '.join(shipped_models()) or 'none yet'}; "
                    f"train one with `hybrid-planner train --model {name} --out runs/{name}` and copy its model folder there")
    policy = DiffusionPolicy.load(directory, device, **kwargs)
    if path is None and policy.name != name:
        raise InputError("checkpoint", f"{str(directory)!r} holds a {policy.name!r} model, not {name!r}")
    return policy


def __getattr__(attr: str) -> Any:  # lazy: importing the package does not import torch
    if attr in ("DiffusionPolicy", "Proposals"):
        from . import policy

        return getattr(policy, attr)
    raise AttributeError(f"module {__name__!r} has no attribute {attr!r}")

"""Noise-prediction networks: a 1-D FiLM U-Net and a transformer decoder (Chi et al., Diffusion Policy).

Both share one interface:

``net.encode(obs, t_idx) -> cond``
    ``obs (B, 34, 509)``: the *normalised*, masked history (unseen entries 0, target everywhere);
    ``t_idx (B,)`` long: the current step (rows ``0..t`` seen). Runs once per sample.
``net(sample, timestep, cond) -> eps``
    ``sample (B, 34, 7)`` noisy normalised action, ``timestep (B,)`` diffusion step,
    ``cond`` from :meth:`encode` (repeat it with :func:`repeat_cond` for n proposals).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .common import ObservationEncoder, SinusoidalPosEmb, repeat_cond
from .transformer import TransformerDenoiser
from .unet import ConditionalUnet1D

if TYPE_CHECKING:
    from ..config import PolicyConfig

__all__ = ["ObservationEncoder", "SinusoidalPosEmb", "repeat_cond", "TransformerDenoiser", "ConditionalUnet1D",
           "build_network"]


def build_network(config: PolicyConfig) -> ConditionalUnet1D | TransformerDenoiser:
    """The noise-prediction network of a :class:`~hybrid_planner.policies.config.PolicyConfig`."""
    if config.arch == "unet":
        return ConditionalUnet1D(config.unet, config.encoder)
    return TransformerDenoiser(config.transformer, config.encoder)

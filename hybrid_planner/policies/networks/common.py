"""Shared building blocks: the diffusion-time embedding and the mask-aware observation encoder."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, overload

import torch
from torch import nn

from ...observation import OBS_DIM
from ...robot.limits import STEPS_PER_PHASE

if TYPE_CHECKING:
    from ..config import EncoderConfig

__all__ = ["SinusoidalPosEmb", "ObservationEncoder", "repeat_cond", "seen_rows", "activation"]


def activation(name: str) -> nn.Module:
    """``mish``, ``silu`` or ``gelu`` as a module."""
    return {"mish": nn.Mish, "silu": nn.SiLU, "gelu": nn.GELU}[name]()


class SinusoidalPosEmb(nn.Module):
    """Sinusoidal embedding (B,) -> (B, dim) of a (diffusion) time step (Ho et al.; Chi et al.)."""

    freqs: torch.Tensor  # (dim // 2,) non-persistent buffer

    def __init__(self, dim: int):
        super().__init__()
        half = dim // 2
        freqs = torch.exp(torch.arange(half, dtype=torch.float32) * (-math.log(10000.0) / max(half - 1, 1)))
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        x = t.to(self.freqs.dtype)[:, None] * self.freqs[None, :]
        return torch.cat([x.sin(), x.cos()], dim=-1)


def seen_rows(t_idx: torch.Tensor, n_rows: int = STEPS_PER_PHASE) -> torch.Tensor:
    """(B, 34) bool: row r was seen at step t (r <= t)."""
    return torch.arange(n_rows, device=t_idx.device)[None, :] <= t_idx[:, None]


class ObservationEncoder(nn.Module):
    """Compact, mask-aware encoding of the 34 x 509 history (``EncoderConfig.kind == "rows"``).

    Each normalised row with its seen flag goes through a 2-layer MLP (shared over rows) to
    ``row_dim`` features; the current row (index t) is gathered explicitly and the step index t
    gets a learned embedding, so the network does not have to find "now" in the sequence.

    Returns:
        rows (B, 34, row_dim), current (B, row_dim), step (B, step_embed_dim).
    """

    def __init__(self, cfg: EncoderConfig):
        super().__init__()
        self.row_mlp = nn.Sequential(
            nn.Linear(OBS_DIM + 1, cfg.row_hidden), activation(cfg.activation), nn.Linear(cfg.row_hidden, cfg.row_dim),
        )
        self.step_emb = nn.Embedding(STEPS_PER_PHASE, cfg.step_embed_dim)
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, obs: torch.Tensor, t_idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        seen = seen_rows(t_idx, obs.shape[1]).to(obs.dtype)
        rows = self.drop(self.row_mlp(torch.cat([obs, seen[..., None]], dim=-1)))
        current = rows[torch.arange(rows.shape[0], device=rows.device), t_idx]
        return rows, current, self.step_emb(t_idx)


@overload
def repeat_cond(cond: torch.Tensor, n: int) -> torch.Tensor: ...
@overload
def repeat_cond(cond: tuple[torch.Tensor, ...], n: int) -> tuple[torch.Tensor, ...]: ...
def repeat_cond(cond: torch.Tensor | tuple[torch.Tensor, ...], n: int) -> torch.Tensor | tuple[torch.Tensor, ...]:
    """Repeat every sample of a ``cond`` (tensor or tuple of tensors) ``n`` times along dim 0."""
    if n == 1:
        return cond
    if isinstance(cond, torch.Tensor):
        return cond.repeat_interleave(n, dim=0)
    return type(cond)(repeat_cond(c, n) for c in cond)

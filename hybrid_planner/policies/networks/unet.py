"""1-D conditional U-Net with FiLM (Chi et al., Diffusion Policy, ``ConditionalUnet1D``; thesis 3.2.2).

The action sequence ``(B, 34, 7)`` is treated as 7 channels over 34 time steps. Every residual
block is modulated by FiLM, ``h <- gamma(z) * h + beta(z)``, where ``z`` = [diffusion-time
embedding, observation feature]. The observation feature is computed once per sample by
:meth:`ConditionalUnet1D.encode`: with the ``rows`` encoder a compact mask-aware encoding (the
per-row MLP, flattened, plus the current row and the step index, through an MLP to
``cond_dim``) — this keeps the FiLM layers small; with ``flatten`` the raw normalised 34 x 509
history (the thesis's 472 M-parameter model, where the FiLM layers dominate).

The sequence is padded by repeating its last step to a multiple of ``2 ** (levels - 1)`` (34 ->
36 for three levels) so that down- and up-sampling line up, and cropped back at the end.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING, cast

import torch
import torch.nn.functional as F
from torch import nn

from ...observation import OBS_DIM
from ...robot.limits import N_JOINTS, STEPS_PER_PHASE
from .common import ObservationEncoder, SinusoidalPosEmb, activation

if TYPE_CHECKING:
    from ..config import EncoderConfig, UNetConfig

__all__ = ["ConditionalUnet1D"]


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish (or the configured activation)."""

    def __init__(self, c_in: int, c_out: int, kernel: int, n_groups: int, act: str = "mish"):
        super().__init__()
        self.block = nn.Sequential(nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2), nn.GroupNorm(n_groups, c_out),
                                   activation(act))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with FiLM between them, and a residual connection."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, n_groups: int, film_scale: bool, act: str = "mish"):
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(c_in, c_out, kernel, n_groups, act), Conv1dBlock(c_out, c_out, kernel, n_groups, act)])
        self.c_out = c_out
        self.film_scale = film_scale
        self.cond_encoder = nn.Sequential(activation(act), nn.Linear(cond_dim, 2 * c_out if film_scale else c_out))
        self.residual_conv = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.blocks[0](x)
        embed = self.cond_encoder(cond)
        if self.film_scale:
            scale, bias = embed.view(embed.shape[0], 2, self.c_out, 1).unbind(1)
            out = scale * out + bias
        else:
            out = out + embed[..., None]
        out = self.blocks[1](out)
        return out + self.residual_conv(x)


class ConditionalUnet1D(nn.Module):
    """Noise predictor eps(x_k, k | observation) with a FiLM-conditioned 1-D U-Net.

    Args:
        cfg: :class:`~hybrid_planner.policies.config.UNetConfig`.
        enc: :class:`~hybrid_planner.policies.config.EncoderConfig`.
    """

    def __init__(self, cfg: UNetConfig, enc: EncoderConfig, action_dim: int = N_JOINTS,
                 horizon: int = STEPS_PER_PHASE):
        super().__init__()
        self.horizon = horizon
        self.levels = len(cfg.down_dims)
        mult = 2 ** (self.levels - 1)
        self.pad = (-horizon) % mult
        self.kind = enc.kind
        self.obs_encoder: ObservationEncoder | None
        if enc.kind == "rows":
            self.obs_encoder = ObservationEncoder(enc)
            self.obs_mlp = nn.Sequential(
                nn.Linear(horizon * enc.row_dim + enc.row_dim + enc.step_embed_dim, enc.cond_dim), activation(enc.activation),
                nn.Linear(enc.cond_dim, enc.cond_dim),
            )
            obs_feat = enc.cond_dim
        else:
            self.obs_encoder = None
            obs_feat = horizon * OBS_DIM
        dsed = cfg.step_embed_dim
        self.step_encoder = nn.Sequential(SinusoidalPosEmb(dsed), nn.Linear(dsed, 4 * dsed), activation(cfg.activation),
                                          nn.Linear(4 * dsed, dsed))
        cond_dim = dsed + obs_feat
        k, g, s, a = cfg.kernel_size, cfg.n_groups, cfg.film_scale, cfg.activation
        dims = [action_dim, *cfg.down_dims]
        in_out = list(zip(dims[:-1], dims[1:]))
        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(in_out):
            last = i == len(in_out) - 1
            self.down.append(nn.ModuleList([
                ConditionalResidualBlock1D(c_in, c_out, cond_dim, k, g, s, a),
                ConditionalResidualBlock1D(c_out, c_out, cond_dim, k, g, s, a),
                nn.Conv1d(c_out, c_out, 3, 2, 1) if not last else nn.Identity(),
            ]))
        mid = cfg.down_dims[-1]
        self.mid = nn.ModuleList([ConditionalResidualBlock1D(mid, mid, cond_dim, k, g, s, a),
                                  ConditionalResidualBlock1D(mid, mid, cond_dim, k, g, s, a)])
        self.up = nn.ModuleList()
        for c_in, c_out in reversed(in_out[1:]):  # as Chi et al.: every up level up-samples
            self.up.append(nn.ModuleList([
                ConditionalResidualBlock1D(2 * c_out, c_in, cond_dim, k, g, s, a),
                ConditionalResidualBlock1D(c_in, c_in, cond_dim, k, g, s, a),
                nn.ConvTranspose1d(c_in, c_in, 4, 2, 1),
            ]))
        start = cfg.down_dims[0]
        self.final = nn.Sequential(Conv1dBlock(start, start, k, g, a), nn.Conv1d(start, action_dim, 1))

    def encode(self, obs: torch.Tensor, t_idx: torch.Tensor) -> torch.Tensor:
        """(B, 34, 509) normalised masked history, (B,) step -> (B, F) observation feature."""
        if self.obs_encoder is None:
            return obs.reshape(obs.shape[0], -1)
        rows, current, step = self.obs_encoder(obs, t_idx)
        return self.obs_mlp(torch.cat([rows.reshape(rows.shape[0], -1), current, step], dim=-1))

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """(B, 34, 7) noisy sample, (B,) diffusion step, (B, F) feature -> (B, 34, 7) predicted noise."""
        x = sample.transpose(1, 2)
        if self.pad:
            x = F.pad(x, (0, self.pad), mode="replicate")
        z = torch.cat([self.step_encoder(timestep), cond], dim=-1)
        skips = []
        for res1, res2, down in _levels(self.down):
            x = res2(res1(x, z), z)
            skips.append(x)
            x = down(x)
        for res in self.mid:
            x = res(x, z)
        for res1, res2, up in _levels(self.up):
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(res2(res1(x, z), z))
        x = self.final(x)
        if self.pad:
            x = x[..., : self.horizon]
        return x.transpose(1, 2)


def _levels(levels: nn.ModuleList) -> Iterable[nn.ModuleList]:
    """The U-Net's levels (each ``[res1, res2, resample]``) as what they are, for the type checker."""
    return cast("Iterable[nn.ModuleList]", levels)

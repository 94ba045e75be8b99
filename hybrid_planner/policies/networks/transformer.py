"""Transformer decoder noise predictor (Chi et al., ``TransformerForDiffusion``; thesis 3.2.2).

Tokens: the 34 noisy action steps (linear embedding + learned positions). Memory: a
diffusion-time token (sinusoidal embedding) followed by the observation tokens — one per
history row (``flatten``: a linear map of the normalised 509-dim row, as Chi et al.; ``rows``:
the compact per-row encoding of :class:`~.common.ObservationEncoder`) and, with ``rows``, one
*current-step* token (the row at t plus the embedding of t). The memory passes a small MLP
(or ``n_cond_layers`` transformer-encoder layers); each decoder block then does
self-attention over the action tokens (not causal: the model predicts the whole phase),
cross-attention to the memory and a feed-forward layer (pre-norm, GELU). A final LayerNorm and
a linear head give the predicted noise.

The observation tokens do not depend on the diffusion step, so :meth:`encode` computes them once
per sample; with the MLP memory encoder (``n_cond_layers == 0``) their encoding is cached too,
and only the time token is encoded at every denoising step.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, cast

import torch
import torch.nn.functional as F
from torch import nn

from ...observation import OBS_DIM
from ...robot.limits import N_JOINTS, STEPS_PER_PHASE
from .common import ObservationEncoder, SinusoidalPosEmb, activation

if TYPE_CHECKING:
    from ..config import EncoderConfig, TransformerConfig

__all__ = ["TransformerDenoiser", "DecoderBlock"]


class DecoderBlock(nn.Module):
    """Pre-norm decoder block: self-attention, cross-attention to the memory, GELU feed-forward.

    The same maths as ``nn.TransformerDecoderLayer(norm_first=True, activation="gelu")`` (a test
    checks it with copied weights), written with :func:`torch.nn.functional.scaled_dot_product_attention`
    and with the memory's keys and values split in a per-step part (the time token) and a cached
    part (the observation tokens), which at batch 1 roughly halves the time per denoising step.
    """

    def __init__(self, d: int, n_head: int, d_ff: int, p_drop: float, act: str = "gelu"):
        super().__init__()
        self.n_head, self.d, self.p_drop = n_head, d, p_drop
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.qkv = nn.Linear(d, 3 * d)
        self.self_out = nn.Linear(d, d)
        self.q_cross = nn.Linear(d, d)
        self.kv_cross = nn.Linear(d, 2 * d)
        self.cross_out = nn.Linear(d, d)
        self.ff = nn.Sequential(nn.Linear(d, d_ff), activation(act), nn.Dropout(p_drop), nn.Linear(d_ff, d))
        self.drop1, self.drop2, self.drop3 = nn.Dropout(p_drop), nn.Dropout(p_drop), nn.Dropout(p_drop)

    def _heads(self, x: torch.Tensor) -> torch.Tensor:  # (B, N, d) -> (B, H, N, d/H)
        return x.view(x.shape[0], x.shape[1], self.n_head, -1).transpose(1, 2)

    def _merge(self, x: torch.Tensor) -> torch.Tensor:  # (B, H, N, d/H) -> (B, N, d)
        return x.transpose(1, 2).reshape(x.shape[0], x.shape[2], self.d)

    def memory_kv(self, memory: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Keys and values (B, H, N, d/H) of memory tokens (B, N, d)."""
        k, v = self.kv_cross(memory).chunk(2, dim=-1)
        return self._heads(k), self._heads(v)

    def forward(self, x: torch.Tensor, kv: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        p = self.p_drop if self.training else 0.0
        q, k, v = self.qkv(self.norm1(x)).chunk(3, dim=-1)
        a = F.scaled_dot_product_attention(self._heads(q), self._heads(k), self._heads(v), dropout_p=p)
        x = x + self.drop1(self.self_out(self._merge(a)))
        q = self._heads(self.q_cross(self.norm2(x)))
        a = F.scaled_dot_product_attention(q, kv[0], kv[1], dropout_p=p)
        x = x + self.drop2(self.cross_out(self._merge(a)))
        return x + self.drop3(self.ff(self.norm3(x)))


class TransformerDenoiser(nn.Module):
    """Noise predictor eps(x_k, k | observation) with a transformer decoder.

    Args:
        cfg: :class:`~hybrid_planner.policies.config.TransformerConfig`.
        enc: :class:`~hybrid_planner.policies.config.EncoderConfig`.
    """

    def __init__(self, cfg: TransformerConfig, enc: EncoderConfig, action_dim: int = N_JOINTS,
                 horizon: int = STEPS_PER_PHASE):
        super().__init__()
        d = cfg.n_emb
        self.kind = enc.kind
        self.obs_encoder: ObservationEncoder | None
        self.current_emb: nn.Linear | None
        if enc.kind == "rows":
            self.obs_encoder = ObservationEncoder(enc)
            self.obs_emb = nn.Linear(enc.row_dim, d)
            self.current_emb = nn.Linear(enc.row_dim + enc.step_embed_dim, d)
            n_obs_tokens = horizon + 1
        else:
            self.obs_encoder = None
            self.obs_emb = nn.Linear(OBS_DIM, d)
            self.current_emb = None
            n_obs_tokens = horizon
        self.input_emb = nn.Linear(action_dim, d)
        self.pos_emb = nn.Parameter(torch.zeros(1, horizon, d))
        self.time_emb = SinusoidalPosEmb(d)
        self.cond_pos_emb = nn.Parameter(torch.zeros(1, 1 + n_obs_tokens, d))
        self.drop = nn.Dropout(cfg.p_drop_emb)
        self.n_cond_layers = cfg.n_cond_layers
        self.memory_encoder: nn.TransformerEncoder | nn.Sequential
        if cfg.n_cond_layers > 0:
            layer = nn.TransformerEncoderLayer(d, cfg.n_head, cfg.ff_mult * d, cfg.p_drop_attn, activation="gelu",
                                               batch_first=True, norm_first=True)
            self.memory_encoder = nn.TransformerEncoder(layer, cfg.n_cond_layers, enable_nested_tensor=False)
        else:
            self.memory_encoder = nn.Sequential(nn.Linear(d, 4 * d), activation(enc.activation), nn.Linear(4 * d, d))
        self.blocks = nn.ModuleList(DecoderBlock(d, cfg.n_head, cfg.ff_mult * d, cfg.p_drop_attn, cfg.activation)
                                    for _ in range(cfg.n_layer))
        self.ln_f = nn.LayerNorm(d)
        self.head = nn.Linear(d, action_dim)
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.normal_(m.weight, mean=0.0, std=0.02)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.MultiheadAttention):
                nn.init.normal_(m.in_proj_weight, mean=0.0, std=0.02)
                nn.init.zeros_(m.in_proj_bias)
            elif isinstance(m, nn.LayerNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        nn.init.normal_(self.pos_emb, mean=0.0, std=0.02)
        nn.init.normal_(self.cond_pos_emb, mean=0.0, std=0.02)

    def encode(self, obs: torch.Tensor, t_idx: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, ...]:
        """(B, 34, 509) normalised masked history, (B,) step -> the observation condition.

        With the MLP memory encoder (``n_cond_layers == 0``) this is, per block, the cached
        keys and values of the encoded observation tokens; otherwise the tokens (B, N, n_emb).
        """
        if self.obs_encoder is None:
            tokens = self.obs_emb(obs)
        else:
            rows, current, step = self.obs_encoder(obs, t_idx)
            assert self.current_emb is not None  # made with the rows encoder
            tokens = torch.cat([self.obs_emb(rows), self.current_emb(torch.cat([current, step], dim=-1))[:, None]], dim=1)
        if self.n_cond_layers > 0:
            return tokens
        memory = self.memory_encoder(self.drop(tokens + self.cond_pos_emb[:, 1:]))
        return tuple(t for blk in _decoder_blocks(self.blocks) for t in blk.memory_kv(memory))

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor,
                cond: torch.Tensor | tuple[torch.Tensor, ...]) -> torch.Tensor:
        """(B, 34, 7) noisy sample, (B,) diffusion step, :meth:`encode`'s condition -> (B, 34, 7) noise."""
        blocks = _decoder_blocks(self.blocks)
        time_tok = self.time_emb(timestep)[:, None] + self.cond_pos_emb[:, :1]
        if self.n_cond_layers == 0:
            time_tok = self.memory_encoder(self.drop(time_tok))
            kvs: list[tuple[torch.Tensor, torch.Tensor]] = []
            for i, blk in enumerate(blocks):
                k_t, v_t = blk.memory_kv(time_tok)
                kvs.append((torch.cat([k_t, cond[2 * i]], dim=2), torch.cat([v_t, cond[2 * i + 1]], dim=2)))
        else:
            tokens = cast(torch.Tensor, cond)  # with transformer-encoder layers, encode returns the tokens
            memory = self.memory_encoder(self.drop(torch.cat([time_tok, tokens + self.cond_pos_emb[:, 1:]], dim=1)))
            kvs = [blk.memory_kv(memory) for blk in blocks]
        x = self.drop(self.input_emb(sample) + self.pos_emb)
        for blk, kv in zip(blocks, kvs):
            x = blk(x, kv)
        return self.head(self.ln_f(x))


def _decoder_blocks(blocks: nn.ModuleList) -> Sequence[DecoderBlock]:
    """``blocks`` as what they are (``nn.ModuleList`` iterates as plain modules for the type checker)."""
    return cast("Sequence[DecoderBlock]", blocks)

"""The fast DDIM sampler: the same reverse diffusion as diffusers' ``DDIMScheduler`` loop, in fewer torch calls.

:meth:`~hybrid_planner.policies.diffusion.DiffusionModel.sample_normalized` uses it by default
(``fast=True``) for the DDIM scheduler with ``eta == 0`` (the shipped setting). What it does
differently from the reference loop (``fast=False``: ``net(x, k, cond)`` and
``DDIMScheduler.step`` per step) — all *exact*, i.e. the same maths, the same outputs to float32
round-off (``tests/test_sampling_speed.py`` checks the samples against the reference loop and
diffusers' step against :func:`ddim_step` on the same noise):

* **The DDIM step** is :func:`ddim_step`: 3 tensor operations with the coefficients of every step
  precomputed in Python floats (:func:`ddim_coefficients`, from diffusers' own float32
  ``alphas_cumprod`` with diffusers' expressions, including its ``prev_timestep = t - T // steps``
  rule), instead of diffusers' ~15 small operations and its per-call bookkeeping.
* **Everything that depends only on the diffusion step is computed once per model and schedule**
  and cached (:class:`TimeCache`): the transformer's time token through the memory MLP and its
  keys/values in every block; the U-Net's sinusoidal step embedding through its MLP and the time
  half of every FiLM layer (FiLM's linear map of ``[time, observation]`` is split into a time
  part, cached, and an observation part, computed once per call).
* **Everything that depends only on the observation is computed once per call** (as before: the
  encoder) and is **not repeated for the ``n`` samples of a history**: the transformer's
  cross-attention memory (time token + observation tokens) is the same for all ``n`` samples of
  one history at a given step, so their ``n x 34`` queries attend to one ``(36, d)`` memory per
  history in a single attention call; the U-Net's FiLM scale and bias broadcast over the ``n``
  samples.
* **Direct functional calls** (``F.linear``, ``F.layer_norm``, ``F.conv1d``, ...) on the
  modules' own weights instead of ``nn.Module.__call__``, with the bias and residual additions
  fused where torch has a fused operation (``addmm``, ``addcmul``).

Lossy options stay options: fewer DDIM steps (``num_inference_steps=5`` or ``3``; their measured
cost is in docs/policies.md → Faster sampling).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

from ._deps import require_torch

if TYPE_CHECKING:
    import torch
    import torch.nn.functional as F
    from diffusers.schedulers.scheduling_ddim import DDIMScheduler
    from torch import nn

    from .diffusion import DiffusionModel
    from .networks import TransformerDenoiser
else:
    torch = require_torch()
    F = torch.nn.functional

__all__ = ["DDIMCoefficients", "Known", "ddim_coefficients", "ddim_step", "TimeCache", "fast_sample", "supports_fast",
           "fast_supported_net"]


@dataclass(frozen=True)
class DDIMCoefficients:
    """One deterministic (eta = 0) DDIM step ``k -> k_prev`` as Python floats.

    ``x0 = clip((x - sqrt_beta * eps) / sqrt_alpha)``, ``x_prev = sqrt_alpha_prev * x0 + direction * eps``.
    """

    timestep: int
    sqrt_beta: float
    sqrt_alpha: float
    sqrt_alpha_prev: float
    direction: float


def ddim_coefficients(scheduler: DDIMScheduler) -> tuple[DDIMCoefficients, ...]:
    """The coefficients of every step of a diffusers ``DDIMScheduler`` whose timesteps are set (eta = 0).

    Computed from the scheduler's float32 ``alphas_cumprod`` with diffusers' own expressions, so
    every coefficient is the float32 number diffusers' ``step`` multiplies by.
    """
    ac = scheduler.alphas_cumprod
    final = scheduler.final_alpha_cumprod
    ratio = scheduler.config["num_train_timesteps"] // scheduler.num_inference_steps
    out = []
    for k in scheduler.timesteps.tolist():
        k = int(k)
        prev = k - ratio
        a_t = ac[k]
        a_p = ac[prev] if prev >= 0 else final
        b_t = 1 - a_t
        std = 0.0 * ((1 - a_p) / b_t * (1 - a_t / a_p)) ** 0.5  # eta = 0: diffusers' std_dev_t
        out.append(DDIMCoefficients(k, float(b_t ** 0.5), float(a_t ** 0.5), float(a_p ** 0.5),
                                    float((1 - a_p - std ** 2) ** 0.5)))
    return tuple(out)


def ddim_step(x: torch.Tensor, eps: torch.Tensor, c: DDIMCoefficients, clip: float | None = 1.0,
              known: Known | None = None) -> torch.Tensor:
    """One eta = 0 DDIM step (epsilon prediction, the clean-sample estimate clipped to ``[-clip, clip]``).

    With ``known``, the clean-sample estimate of the known rows is replaced by their known values
    before the step (inpainting; see :class:`Known`)."""
    x0 = torch.sub(x, eps, alpha=c.sqrt_beta).div_(c.sqrt_alpha)
    if clip is not None:
        x0.clamp_(-clip, clip)
    if known is not None:
        x0 = torch.where(known.mask, known.x0, x0)
    return torch.add(x0.mul_(c.sqrt_alpha_prev), eps, alpha=c.direction)


def supports_fast(model: DiffusionModel, scheduler: str) -> bool:
    """Whether :func:`fast_sample` reproduces the reference loop for this model and scheduler."""
    d = model.config.diffusion
    return scheduler == "ddim" and d.eta == 0.0 and d.prediction_type == "epsilon" and not model.net.training \
        and fast_supported_net(model.net)


def _fn(act):
    """The functional form of an activation module (its ``__call__`` costs more than the op at batch 1)."""
    if isinstance(act, torch.nn.SiLU):
        return F.silu
    if isinstance(act, torch.nn.Mish):
        return F.mish
    if isinstance(act, torch.nn.GELU):
        approx = act.approximate
        return lambda v: F.gelu(v, approximate=approx)
    return act


@dataclass(frozen=True)
class Known:
    """Rows of the sample that are known (the executed steps ``0..t``): inpainting for DDIM.

    At every step the network's clean-sample estimate of these rows is replaced by their values
    before the update, so the sample is drawn *given* them (the replacement method of Diffuser,
    Janner et al. 2022, in DDIM form: for eta = 0 the update is then exactly the one that estimate
    gives), and the last step returns them unchanged up to round-off.

    Attributes:
        x0: (B * n, 34, 7) normalised known actions (anything where ``mask`` is False).
        mask: (B * n, 34, 1) bool, True on the known rows.
    """

    x0: "torch.Tensor"
    mask: "torch.Tensor"


# ---------------------------------------------------------------------------- caches
class TimeCache:
    """What depends only on the diffusion steps of one schedule, for one network (see module docstring).

    Rebuilt when the schedule (its timesteps) changes or the weights change (the parameters'
    version counters); computed under ``torch.inference_mode``.
    """

    def __init__(self, net: nn.Module, coeffs: tuple[DDIMCoefficients, ...], device: torch.device):
        self.coeffs = coeffs
        self.key = _weights_key(net, coeffs)
        ks = torch.tensor([c.timestep for c in coeffs], dtype=torch.long, device=device)
        if net.__class__.__name__ == "TransformerDenoiser":
            self.data = _transformer_time(net, ks)
        else:
            self.data = _unet_time(net, ks)


def _weights_key(net, coeffs):
    return (tuple(c.timestep for c in coeffs), tuple(c.sqrt_alpha_prev for c in coeffs),
            tuple((id(p), p._version) for p in net.parameters()))


def _cache(model, coeffs, device) -> TimeCache:
    caches = model.__dict__.setdefault("_time_caches", {})
    key = (tuple(c.timestep for c in coeffs), tuple(c.sqrt_alpha_prev for c in coeffs), str(device))
    tc = caches.get(key)
    if tc is None or tc.key != _weights_key(model.net, coeffs):
        if len(caches) > 8:
            caches.clear()
        tc = caches[key] = TimeCache(model.net, coeffs, device)
    return tc


# ---------------------------------------------------------------------------- transformer
def _transformer_time(net, ks):
    """Per step and block: the time token's key and value (S, H, 1, dh)."""
    tok = net.time_emb(ks)[:, None] + net.cond_pos_emb[:, :1]          # (S, 1, d)
    if net.n_cond_layers == 0:
        tok = net.memory_encoder(tok)
    return [blk.memory_kv(tok) for blk in net.blocks]                   # per block: (S, H, 1, dh) x 2


def _transformer_sample(net, cond, x, B: int, n: int, tc: TimeCache, clip, known: Known | None = None):
    """The reverse diffusion of the transformer from noise ``x`` (B * n, 34, 7); ``cond`` per history (B)."""
    blocks = net.blocks
    H = blocks[0].n_head
    d = blocks[0].d
    dh = d // H
    T = x.shape[1]
    S = len(tc.coeffs)
    # the full cross-attention memory (time token first, as the reference) of every step: (S, B, H, 36, dh)
    mem = []
    for i, (k_t, v_t) in enumerate(tc.data):
        k_o, v_o = cond[2 * i], cond[2 * i + 1]                         # (B, H, 35, dh)
        shp = (S, B) + k_t.shape[1:]
        kk = torch.cat([k_t[:, None].expand(shp), k_o[None].expand((S,) + k_o.shape)], dim=3)
        vv = torch.cat([v_t[:, None].expand(shp), v_o[None].expand((S,) + v_o.shape)], dim=3)
        mem.append((kk, vv))
    W_in, b_in = net.input_emb.weight, net.input_emb.bias
    pos_bias = (net.pos_emb[0] + b_in).repeat(B * n, 1)                 # (B n 34, d): bias + learned positions
    lnf = net.ln_f
    eps_ln = [(b.norm1.eps, b.norm2.eps, b.norm3.eps) for b in blocks]
    ff_act = [_fn(b.ff[1]) for b in blocks]
    BN = B * n
    M = BN * T
    for s, c in enumerate(tc.coeffs):
        h = torch.addmm(pos_bias, x.reshape(M, -1), W_in.t())           # (M, d)
        for bi, blk in enumerate(blocks):
            e1, e2, e3 = eps_ln[bi]
            # self-attention over each sample's 34 tokens
            y = F.layer_norm(h, (d,), blk.norm1.weight, blk.norm1.bias, e1)
            qkv = F.linear(y, blk.qkv.weight, blk.qkv.bias).view(BN, T, 3, H, dh).permute(2, 0, 3, 1, 4)
            a = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])  # (BN, H, T, dh)
            h = torch.addmm(h, a.transpose(1, 2).reshape(M, d), blk.self_out.weight.t()).add_(blk.self_out.bias)
            # cross-attention: the n samples of a history share one memory -> (B, H, n T, dh) queries
            y = F.layer_norm(h, (d,), blk.norm2.weight, blk.norm2.bias, e2)
            q = F.linear(y, blk.q_cross.weight, blk.q_cross.bias).view(B, n * T, H, dh).transpose(1, 2)
            kk, vv = mem[bi]
            a = F.scaled_dot_product_attention(q, kk[s], vv[s])         # (B, H, n T, dh)
            h = torch.addmm(h, a.transpose(1, 2).reshape(M, d), blk.cross_out.weight.t()).add_(blk.cross_out.bias)
            # feed-forward
            y = F.layer_norm(h, (d,), blk.norm3.weight, blk.norm3.bias, e3)
            y = ff_act[bi](F.linear(y, blk.ff[0].weight, blk.ff[0].bias))
            h = torch.addmm(h, y, blk.ff[3].weight.t()).add_(blk.ff[3].bias)
        y = F.layer_norm(h, (d,), lnf.weight, lnf.bias, lnf.eps)
        eps = F.linear(y, net.head.weight, net.head.bias).view(BN, T, -1)
        x = ddim_step(x, eps, c, clip, known)
    return x


# ---------------------------------------------------------------------------- U-Net
def _res_blocks(net):
    out = []
    for res1, res2, _ in net.down:
        out += [res1, res2]
    out += list(net.mid)
    for res1, res2, _ in net.up:
        out += [res1, res2]
    return out


def _unet_time(net, ks):
    """Per residual block: the time half of its FiLM map, ``W_time act(step_emb(k)) + b`` (S, 2C or C)."""
    s = net.step_encoder(ks)                                             # (S, dsed)
    dsed = s.shape[1]
    out = []
    for rb in _res_blocks(net):
        act, lin = rb.cond_encoder[0], rb.cond_encoder[1]
        out.append(F.linear(act(s), lin.weight[:, :dsed], lin.bias))
    return out


def _unet_film(net, cond):
    """Per residual block: the observation half of its FiLM map, ``W_obs act(cond)`` (B, 2C or C)."""
    dsed = net.step_encoder[1].in_features
    out = []
    for rb in _res_blocks(net):
        act, lin = _fn(rb.cond_encoder[0]), rb.cond_encoder[1]
        out.append(F.linear(act(cond), lin.weight[:, dsed:]))
    return out


def _conv1d(conv, x):
    """``conv(x)`` (stride 1, 'same' padding); where the input has >= 128 channels as one matrix product
    over the unfolded input (torch's batch-1 path for these shapes is its slow im2col convolution,
    2.5x slower at 128 channels x 9 steps). Traced for an ONNX export (:mod:`.onnx_runtime`), the plain
    convolution: ONNX Runtime's own is fast, and the exporter has no ``unfold`` for these shapes."""
    C = x.shape[1]
    k = conv.kernel_size[0]
    if torch.jit.is_tracing() or C < 128 or k == 1 or conv.stride[0] != 1 or conv.groups != 1 or conv.dilation[0] != 1:
        return F.conv1d(x, conv.weight, conv.bias, conv.stride, conv.padding, conv.dilation, conv.groups)
    N, _, L = x.shape
    p = conv.padding[0]
    cols = F.pad(x, (p, p)).unfold(2, k, 1).permute(0, 2, 1, 3).reshape(N * L, C * k)  # (N L, C k)
    y = torch.addmm(conv.bias, cols, conv.weight.reshape(conv.out_channels, C * k).t())
    return y.view(N, L, -1).transpose(1, 2)


def _conv_block(cb, x):
    conv, gn, act = cb.block[0], cb.block[1], cb.block[2]
    return _fn(act)(F.group_norm(_conv1d(conv, x), gn.num_groups, gn.weight, gn.bias, gn.eps))


def _unet_sample(net, cond, x, B: int, n: int, tc: TimeCache, clip, known: Known | None = None):
    blocks = _res_blocks(net)
    film_obs = _unet_film(net, cond)                                     # per block (B, F)
    film_time = tc.data                                                  # per block (S, F)
    BN = B * n

    def res(rb, i, h, s):
        out = _conv_block(rb.blocks[0], h)
        emb = film_obs[i] + film_time[i][s]                              # (B, F)
        C, L = rb.c_out, out.shape[-1]
        o = out.view(B, n, C, L)
        if rb.film_scale:
            e = emb.view(B, 1, 2, C, 1)
            o = torch.addcmul(e[:, :, 1], e[:, :, 0], o)
        else:
            o = o + emb.view(B, 1, C, 1)
        out = _conv_block(rb.blocks[1], o.view(BN, C, L))
        rc = rb.residual_conv
        if isinstance(rc, torch.nn.Identity):
            return out.add_(h)
        return out.add_(F.conv1d(h, rc.weight, rc.bias))

    for s, c in enumerate(tc.coeffs):
        h = x.transpose(1, 2)
        if net.pad:
            h = F.pad(h, (0, net.pad), mode="replicate")
        i = 0
        skips = []
        for _, _, down in net.down:
            h = res(blocks[i + 1], i + 1, res(blocks[i], i, h, s), s)
            i += 2
            skips.append(h)
            h = down(h)
        for _ in net.mid:
            h = res(blocks[i], i, h, s)
            i += 1
        for _, _, up in net.up:
            h = torch.cat([h, skips.pop()], dim=1)
            h = up(res(blocks[i + 1], i + 1, res(blocks[i], i, h, s), s))
            i += 2
        h = net.final(h)
        if net.pad:
            h = h[..., : net.horizon]
        x = ddim_step(x, h.transpose(1, 2), c, clip, known)
    return x


# ---------------------------------------------------------------------------- entry point
def fast_sample(model: DiffusionModel, cond: torch.Tensor | tuple[torch.Tensor, ...], x: torch.Tensor, B: int, n: int,
                scheduler: DDIMScheduler, known: Known | None = None) -> torch.Tensor:
    """Reverse diffusion of ``x`` (B * n, 34, 7) with the DDIM ``scheduler`` (timesteps set), ``cond``
    = ``model.net.encode(...)`` of the B histories (not repeated), given the ``known`` rows if any.
    Returns (B * n, 34, 7)."""
    coeffs = scheduler.__dict__.get("_hp_ddim_coefficients")
    if coeffs is None or coeffs[0] is not scheduler.timesteps:
        coeffs = (scheduler.timesteps, ddim_coefficients(scheduler))
        scheduler.__dict__["_hp_ddim_coefficients"] = coeffs
    coeffs = coeffs[1]
    tc = _cache(model, coeffs, x.device)
    cfg = model.config.diffusion
    clip = cfg.clip_sample_range if cfg.clip_sample else None
    if model.net.__class__.__name__ == "TransformerDenoiser":
        return _transformer_sample(model.net, cond, x, B, n, tc, clip, known)
    return _unet_sample(model.net, cond, x, B, n, tc, clip, known)


def fast_supported_net(net: nn.Module) -> bool:
    """Networks :func:`fast_sample` handles (the transformer with the MLP memory encoder, the U-Net)."""
    name = net.__class__.__name__
    return name == "ConditionalUnet1D" or (name == "TransformerDenoiser"
                                           and cast("TransformerDenoiser", net).n_cond_layers == 0)


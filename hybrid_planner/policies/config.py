"""Validated, frozen configs of the diffusion policies and their size presets.

A :class:`PolicyConfig` fully describes one model: its action space (joints or Cartesian
poses), its network (1-D FiLM U-Net or transformer decoder) and observation encoder, the
diffusion process and the training run. It is stored as JSON beside the weights, so a
checkpoint always carries the config it was trained with (:meth:`PolicyConfig.to_dict`,
:meth:`PolicyConfig.from_dict`).

Presets (:func:`preset`):

``cpu-small``
    A few MB of weights (transformer 0.38 M, U-Net 2.0 M parameters); a compact, mask-aware
    per-row observation encoder in front of the network; sized so that one 10-step DDIM sample
    of the transformer at batch 1 costs ~20 ms of CPU (``benchmarks/bench_policy.py``) and an
    epoch (160 steps of 256) takes ~2-4 minutes on one shared core (docs/policies.md).
``thesis``
    The thesis's sizes for a GPU: the transformer of Chi et al. with 12 layers, 12 heads and
    768 features (~119 M parameters) and a 3-level FiLM U-Net conditioned on the flattened
    34 x 509 history (~472 M parameters).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

from .._validate import check_choice, check_positive_int, check_range
from ..errors import OutOfRangeError, UnknownNameError
from .actions import ROTATIONS

__all__ = [
    "MODEL_NAMES",
    "MAX_SAMPLES",
    "SIZES",
    "SPACES",
    "ARCHS",
    "EncoderConfig",
    "UNetConfig",
    "TransformerConfig",
    "DiffusionConfig",
    "TrainConfig",
    "PolicyConfig",
    "preset",
    "parse_model_name",
]

#: The four shipped models: ``<space>-<arch>``.
MODEL_NAMES = ("joint-unet", "joint-transformer", "cartesian-unet", "cartesian-transformer")
#: Most trajectories one sampling call draws (histories x ``n``; ``DiffusionPolicy.sample``): it bounds
#: memory (about 0.5 MB each in the reverse diffusion; ``n = 10**6`` allocated 1.9 GB before this
#: cap) and time. The planner draws 1 per call, the offline metrics 4; more raises
#: :class:`~hybrid_planner.errors.CapExceededError`.
MAX_SAMPLES = 4096
#: Size presets.
SIZES = ("cpu-small", "thesis")
#: Action spaces: 34 x 7 joints (rad) or 34 x 7 poses (x, y, z, w, i, j, k), w >= 0.
SPACES = ("joint", "cartesian")
#: Network architectures.
ARCHS = ("unet", "transformer")
#: Activation functions a network may use.
ACTIVATIONS = ("mish", "silu", "gelu")


def _check_bool(name: str, value) -> bool:
    if not isinstance(value, bool):
        raise OutOfRangeError(name, f"expected a bool, got {value!r}")
    return value


def _check_nonneg_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise OutOfRangeError(name, f"expected an integer >= 0, got {value!r}")
    return value


def _check_dims(name: str, value) -> tuple:
    if not isinstance(value, (tuple, list)) or not value:
        raise OutOfRangeError(name, f"expected a non-empty tuple of positive integers, got {value!r}")
    for v in value:
        check_positive_int(name, v)
    return tuple(int(v) for v in value)


_C = TypeVar("_C", bound="_Config")


class _Config:
    """Shared JSON round trip of the nested frozen dataclasses."""

    if TYPE_CHECKING:  # every subclass is a dataclass
        __dataclass_fields__: ClassVar[dict[str, dataclasses.Field[Any]]]

    def to_dict(self) -> dict:
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.to_dict() if isinstance(v, _Config) else (list(v) if isinstance(v, tuple) else v)
        return out

    @classmethod
    def from_dict(cls: type[_C], data: dict) -> _C:
        if not isinstance(data, dict):
            raise OutOfRangeError(cls.__name__, f"expected a mapping, got {type(data).__name__}")
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise UnknownNameError(cls.__name__, f"unknown fields {unknown}; valid: {', '.join(known)}")
        kwargs = {}
        for k, v in data.items():
            sub = _NESTED.get((cls.__name__, k))
            if sub is not None and v is not None:
                v = sub.from_dict(v)
            elif isinstance(v, list):
                v = tuple(v)
            kwargs[k] = v
        return cls(**kwargs)

    def replace(self: _C, **changes: Any) -> _C:
        """A copy with ``changes`` applied (validated again)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class EncoderConfig(_Config):
    """Observation encoder (runs once per sample, before the denoising loop).

    Attributes:
        kind: ``"rows"`` — a per-row MLP over each normalised 509-dim step plus its seen flag,
            then the step index ``t`` and the current row are made explicit (mask-aware, compact);
            ``"flatten"`` — the thesis / Chi et al.: the normalised rows are used as they are
            (transformer: one token per row; U-Net: the flattened 34 x 509 vector is the FiLM input).
        row_hidden: hidden width of the per-row MLP (``rows`` only).
        row_dim: output width per row (``rows`` only).
        cond_dim: width of the global conditioning vector fed to FiLM (U-Net, ``rows`` only).
        step_embed_dim: width of the learned embedding of the current step index t (0..33).
        dropout: dropout on the encoded observation during training.
        activation: ``mish`` (Chi et al.), ``silu`` or ``gelu``.
    """

    kind: str = "rows"
    row_hidden: int = 128
    row_dim: int = 32
    cond_dim: int = 256
    step_embed_dim: int = 32
    dropout: float = 0.0
    activation: str = "mish"

    def __post_init__(self):
        check_choice("encoder.kind", self.kind, ("rows", "flatten"))
        for n in ("row_hidden", "row_dim", "cond_dim", "step_embed_dim"):
            check_positive_int(f"encoder.{n}", getattr(self, n))
        check_range("encoder.dropout", self.dropout, 0.0, 1.0, hi_open=True)
        check_choice("encoder.activation", self.activation, ACTIVATIONS)


@dataclass(frozen=True)
class UNetConfig(_Config):
    """1-D conditional U-Net (Chi et al.'s ``ConditionalUnet1D``).

    Attributes:
        down_dims: channels per level; ``len(down_dims) - 1`` down-samplings (the sequence is
            padded by repeating its last step to a multiple of ``2 ** (len - 1)`` and cropped back).
        kernel_size: 1-D convolution kernel (odd).
        n_groups: GroupNorm groups (must divide every channel count).
        step_embed_dim: width of the sinusoidal diffusion-time embedding.
        film_scale: FiLM predicts a per-channel scale and bias (True) or a bias only.
        activation: ``mish`` (Chi et al.), ``silu`` or ``gelu``.
    """

    down_dims: tuple = (64, 128, 256)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 64
    film_scale: bool = True
    activation: str = "mish"

    def __post_init__(self):
        object.__setattr__(self, "down_dims", _check_dims("unet.down_dims", self.down_dims))
        check_positive_int("unet.kernel_size", self.kernel_size)
        if self.kernel_size % 2 == 0:
            raise OutOfRangeError("unet.kernel_size", f"must be odd, got {self.kernel_size}")
        check_positive_int("unet.n_groups", self.n_groups)
        for d in self.down_dims:
            if d % self.n_groups:
                raise OutOfRangeError("unet.n_groups", f"must divide every channel count {self.down_dims}, got {self.n_groups}")
        check_positive_int("unet.step_embed_dim", self.step_embed_dim)
        if self.step_embed_dim % 2:
            raise OutOfRangeError("unet.step_embed_dim", f"must be even, got {self.step_embed_dim}")
        _check_bool("unet.film_scale", self.film_scale)
        check_choice("unet.activation", self.activation, ACTIVATIONS)


@dataclass(frozen=True)
class TransformerConfig(_Config):
    """Transformer decoder (Chi et al.'s ``TransformerForDiffusion``, observation as condition).

    The 34 noisy action steps are the decoder's tokens (self-attention, not causal: the model
    predicts the whole phase); they cross-attend to the memory = [diffusion-time token,
    34 observation tokens (+ a current-step token with the ``rows`` encoder)].

    Attributes:
        n_layer: decoder blocks.  n_head: attention heads.  n_emb: token width.
        ff_mult: feed-forward width / n_emb.
        n_cond_layers: transformer-encoder layers over the memory (0: a 2-layer MLP, as Chi et al.).
        p_drop_emb: dropout on the embeddings.  p_drop_attn: dropout in the blocks.
        activation: of the feed-forward layers, ``gelu`` (Chi et al.), ``silu`` or ``mish``.
    """

    n_layer: int = 4
    n_head: int = 4
    n_emb: int = 128
    ff_mult: int = 4
    n_cond_layers: int = 0
    p_drop_emb: float = 0.0
    p_drop_attn: float = 0.1
    activation: str = "gelu"

    def __post_init__(self):
        for n in ("n_layer", "n_head", "n_emb", "ff_mult"):
            check_positive_int(f"transformer.{n}", getattr(self, n))
        if self.n_emb % self.n_head:
            raise OutOfRangeError("transformer.n_head", f"must divide n_emb = {self.n_emb}, got {self.n_head}")
        if self.n_emb % 2:
            raise OutOfRangeError("transformer.n_emb", f"must be even, got {self.n_emb}")
        _check_nonneg_int("transformer.n_cond_layers", self.n_cond_layers)
        check_range("transformer.p_drop_emb", self.p_drop_emb, 0.0, 1.0, hi_open=True)
        check_range("transformer.p_drop_attn", self.p_drop_attn, 0.0, 1.0, hi_open=True)
        check_choice("transformer.activation", self.activation, ACTIVATIONS)


@dataclass(frozen=True)
class DiffusionConfig(_Config):
    """DDPM training / DDIM sampling (diffusers' schedulers).

    Attributes:
        num_train_timesteps: DDPM steps (thesis: 100).
        beta_schedule: diffusers name; ``squaredcos_cap_v2`` is the squared-cosine schedule.
        prediction_type: the network predicts the noise (``epsilon``).
        clip_sample: clip the predicted clean sample to ``[-clip_sample_range, clip_sample_range]``.
        clip_sample_range: 1.0 = the normaliser's range.
        num_inference_steps: DDIM steps at inference (thesis: 10).
        eta: DDIM stochasticity (0: deterministic given the initial noise).
    """

    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    prediction_type: str = "epsilon"
    clip_sample: bool = True
    clip_sample_range: float = 1.0
    num_inference_steps: int = 10
    eta: float = 0.0

    def __post_init__(self):
        check_positive_int("diffusion.num_train_timesteps", self.num_train_timesteps)
        check_choice("diffusion.beta_schedule", self.beta_schedule, ("squaredcos_cap_v2", "linear", "scaled_linear"))
        check_choice("diffusion.prediction_type", self.prediction_type, ("epsilon",))
        _check_bool("diffusion.clip_sample", self.clip_sample)
        check_range("diffusion.clip_sample_range", self.clip_sample_range, 0.0, lo_open=True)
        check_positive_int("diffusion.num_inference_steps", self.num_inference_steps)
        if self.num_inference_steps > self.num_train_timesteps:
            raise OutOfRangeError("diffusion.num_inference_steps",
                                  f"must be <= num_train_timesteps = {self.num_train_timesteps}, got {self.num_inference_steps}")
        check_range("diffusion.eta", self.eta, 0.0, 1.0)


@dataclass(frozen=True)
class TrainConfig(_Config):
    """One training run.

    An epoch visits every (training phase, step t) pair once, in a seeded random order; each
    sample's masked history is built on the fly from the per-phase tensors.

    Attributes:
        epochs: training epochs.
        batch_size: samples per optimiser step.
        lr: peak AdamW learning rate.  weight_decay: AdamW weight decay.
        betas: AdamW betas.
        warmup_steps: linear warm-up steps, then a cosine decay to 0 at the last step.
        grad_clip: max gradient norm (0 disables).
        ema_decay: the EMA's largest decay; ema_power / ema_inv_gamma shape its warm-up
            (decay = 1 - (1 + step / inv_gamma) ** -power, capped at ema_decay; Chi et al.).
        eval_every: epochs between full reverse-diffusion evaluations on the eval split (0: only at the end).
        eval_phases: eval-split phases used by that evaluation (at most; 0 = all).
        eval_steps: observation steps t evaluated per phase (spread over 0..33, always including 0).
        checkpoint_every: epochs between resume checkpoints (the last epoch always writes one).
        seed: seeds the weights, the sample order, the noise and the diffusion steps.
        num_threads: torch CPU threads (0: leave torch's default).
        max_minutes: stop (after writing a checkpoint) once this wall time is spent (0: no limit).
    """

    epochs: int = 300
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-4
    betas: tuple = (0.95, 0.999)
    warmup_steps: int = 200
    grad_clip: float = 1.0
    ema_decay: float = 0.999
    ema_power: float = 0.75
    ema_inv_gamma: float = 1.0
    eval_every: int = 25
    eval_phases: int = 64
    eval_steps: int = 3
    checkpoint_every: int = 1
    seed: int = 0
    num_threads: int = 0
    max_minutes: float = 0.0

    def __post_init__(self):
        check_positive_int("train.epochs", self.epochs)
        check_positive_int("train.batch_size", self.batch_size)
        check_range("train.lr", self.lr, 0.0, 1.0, lo_open=True)
        check_range("train.weight_decay", self.weight_decay, 0.0, 1.0)
        b = tuple(self.betas) if isinstance(self.betas, (list, tuple)) else None
        if b is None or len(b) != 2:
            raise OutOfRangeError("train.betas", f"expected two numbers in [0, 1), got {self.betas!r}")
        for v in b:
            check_range("train.betas", v, 0.0, 1.0, hi_open=True)
        object.__setattr__(self, "betas", tuple(float(v) for v in b))
        _check_nonneg_int("train.warmup_steps", self.warmup_steps)
        check_range("train.grad_clip", self.grad_clip, 0.0)
        check_range("train.ema_decay", self.ema_decay, 0.0, 1.0, hi_open=True)
        check_range("train.ema_power", self.ema_power, 0.0, lo_open=True)
        check_range("train.ema_inv_gamma", self.ema_inv_gamma, 0.0, lo_open=True)
        _check_nonneg_int("train.eval_every", self.eval_every)
        _check_nonneg_int("train.eval_phases", self.eval_phases)
        check_positive_int("train.eval_steps", self.eval_steps)
        if self.eval_steps > 34:
            raise OutOfRangeError("train.eval_steps", f"must be <= 34, got {self.eval_steps}")
        check_positive_int("train.checkpoint_every", self.checkpoint_every)
        _check_nonneg_int("train.seed", self.seed)
        _check_nonneg_int("train.num_threads", self.num_threads)
        check_range("train.max_minutes", self.max_minutes, 0.0)


@dataclass(frozen=True)
class PolicyConfig(_Config):
    """Everything that defines one diffusion policy.

    Attributes:
        space: ``joint`` (34 x 7 rad) or ``cartesian`` (34 x 7 poses, w >= 0; IK turns them into joints).
        arch: ``unet`` or ``transformer``.
        rotation: what a Cartesian network predicts for the orientation (one of
            :data:`~hybrid_planner.policies.actions.ROTATIONS`): ``world`` (the w >= 0 quaternion) or
            ``grasp`` (the quaternion relative to the top-down grasp, continuous where ``world``
            flips sign); joint models use ``world``. The output is always the world-frame pose.
        size: the preset it came from (``cpu-small``, ``thesis`` or ``custom``).
        encoder, unet, transformer, diffusion, train: the parts (only the chosen arch's network is used).
    """

    space: str = "joint"
    arch: str = "transformer"
    size: str = "cpu-small"
    rotation: str = "world"
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    unet: UNetConfig = field(default_factory=UNetConfig)
    transformer: TransformerConfig = field(default_factory=TransformerConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self):
        check_choice("space", self.space, SPACES)
        check_choice("arch", self.arch, ARCHS)
        check_choice("size", self.size, SIZES + ("custom",))
        check_choice("rotation", self.rotation, ROTATIONS)
        if self.space == "joint" and self.rotation != "world":
            raise OutOfRangeError("rotation", f"joint-space models predict joints; rotation must be 'world', got {self.rotation!r}")
        for n, cls in (("encoder", EncoderConfig), ("unet", UNetConfig), ("transformer", TransformerConfig),
                       ("diffusion", DiffusionConfig), ("train", TrainConfig)):
            if not isinstance(getattr(self, n), cls):
                raise OutOfRangeError(n, f"expected a {cls.__name__}, got {type(getattr(self, n)).__name__}")

    @property
    def name(self) -> str:
        """``<space>-<arch>``, e.g. ``joint-transformer``."""
        return f"{self.space}-{self.arch}"


_NESTED: dict[tuple[str, str], type[_Config]] = {
    ("PolicyConfig", "encoder"): EncoderConfig,
    ("PolicyConfig", "unet"): UNetConfig,
    ("PolicyConfig", "transformer"): TransformerConfig,
    ("PolicyConfig", "diffusion"): DiffusionConfig,
    ("PolicyConfig", "train"): TrainConfig,
}


def parse_model_name(name: str) -> tuple[str, str]:
    """``"joint-transformer"`` -> ``("joint", "transformer")``; unknown names list the valid ones."""
    check_choice("model", name, MODEL_NAMES)
    space, arch = name.split("-")
    return space, arch


def preset(name: str, size: str = "cpu-small", **train_overrides: Any) -> PolicyConfig:
    """The config of model ``name`` (one of :data:`MODEL_NAMES`) at ``size`` (one of :data:`SIZES`).

    ``train_overrides`` replace fields of its :class:`TrainConfig` (e.g. ``epochs=50``).
    """
    space, arch = parse_model_name(name)
    check_choice("size", size, SIZES)
    if size == "cpu-small":
        # SiLU instead of Mish / GELU: on this CPU build Mish and the erf-GELU cost 4-6x a SiLU
        # (54 / 33 vs 8 us on a 34 x 256 tensor), a large share of a batch-1 denoising step
        encoder = EncoderConfig(kind="rows", row_hidden=128, row_dim=32, cond_dim=256, step_embed_dim=32, activation="silu")
        unet = UNetConfig(down_dims=(32, 64, 128), kernel_size=5, n_groups=8, step_embed_dim=64, activation="silu")
        # no dropout: on 2 cores a run is ~40-60 epochs, the models underfit rather than overfit,
        # and dropout's Bernoulli draws cost ~17 % of a training step
        transformer = TransformerConfig(n_layer=4, n_head=4, n_emb=64, ff_mult=4, p_drop_attn=0.0, activation="silu")
        train = TrainConfig(epochs=40, batch_size=256, lr=1e-3 if arch == "unet" else 5e-4, warmup_steps=200,
                            eval_every=5, eval_phases=64, num_threads=2, max_minutes=60.0)
    else:
        encoder = EncoderConfig(kind="flatten")
        # Chi et al.'s U-Net with the flattened 34 x 509 history as FiLM input (thesis 3.2.2).
        unet = UNetConfig(down_dims=(360, 720, 1440), kernel_size=5, n_groups=8, step_embed_dim=256)
        transformer = TransformerConfig(n_layer=12, n_head=12, n_emb=768, ff_mult=4, p_drop_attn=0.1)
        train = TrainConfig(epochs=1500, batch_size=256, lr=1e-4, weight_decay=1e-3 if arch == "transformer" else 1e-6,
                            warmup_steps=500, eval_every=20, eval_phases=0, ema_decay=0.9999)
    if train_overrides:
        train = train.replace(**train_overrides)
    # Cartesian presets predict rotations relative to the top-down grasp (see policies.actions)
    return PolicyConfig(space=space, arch=arch, size=size, rotation="grasp" if space == "cartesian" else "world",
                        encoder=encoder, unet=unet, transformer=transformer,
                        train=train)


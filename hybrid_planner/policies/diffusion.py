"""DDPM training and DDIM sampling around a noise-prediction network (diffusers' schedulers).

Training (Ho et al.; thesis eq. 3.3-3.4): draw a diffusion step ``k ~ U{0, K-1}`` (K = 100) and
noise ``eps ~ N(0, I)``, form ``x_k = sqrt(abar_k) x_0 + sqrt(1 - abar_k) eps`` with the
squared-cosine schedule (``DDPMScheduler.add_noise``), and regress ``eps`` with an MSE loss.

Sampling: start from ``x_K ~ N(0, I)`` (34 x 7) and run ``DDIMScheduler`` for 10 steps
(k = 90, 80, ..., 0; eta = 0: deterministic given the initial noise), clipping the predicted clean
sample to [-1, 1] at every step (``clip_sample``). The actions live in the [-1, 1] space of the
action normaliser; :class:`DiffusionModel` also holds both normalisers so that a raw masked
history goes in and a raw 34 x 7 action comes out.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ..observation import OBS_DIM, OBS_LAYOUT
from ..robot.limits import N_JOINTS, STEPS_PER_PHASE
from ._deps import require_diffusers, require_torch
from .config import DiffusionConfig, PolicyConfig
from .normalizer import MinMaxNormalizer

if TYPE_CHECKING:
    import torch
    from diffusers.schedulers.scheduling_ddim import DDIMScheduler
    from diffusers.schedulers.scheduling_ddpm import DDPMScheduler
    from torch import nn

    from .onnx_runtime import OnnxSampler
    from .sampling import Known
else:
    torch = require_torch()
    nn = torch.nn

__all__ = ["make_schedulers", "DiffusionModel", "masked_columns", "infer_step"]

_TARGET = OBS_LAYOUT["target"]
_EE_QUAT = slice(OBS_LAYOUT["ee_pose"].start + 3, OBS_LAYOUT["ee_pose"].stop)


def make_schedulers(cfg: DiffusionConfig) -> tuple[DDPMScheduler, DDIMScheduler]:
    """(DDPMScheduler for training, DDIMScheduler with ``num_inference_steps`` set) of a config."""
    diffusers = require_diffusers()
    kw = dict(num_train_timesteps=cfg.num_train_timesteps, beta_schedule=cfg.beta_schedule,
              prediction_type=cfg.prediction_type, clip_sample=cfg.clip_sample, clip_sample_range=cfg.clip_sample_range)
    ddpm = diffusers.DDPMScheduler(variance_type="fixed_small", **kw)
    ddim = diffusers.DDIMScheduler(set_alpha_to_one=True, steps_offset=0, **kw)
    ddim.set_timesteps(cfg.num_inference_steps)
    return ddpm, ddim


def masked_columns() -> np.ndarray:
    """(509,) bool: the columns an unseen history row still carries (the target pose)."""
    m = np.zeros(OBS_DIM, dtype=bool)
    m[_TARGET] = True
    return m


def infer_step(history: torch.Tensor) -> torch.Tensor:
    """(B,) long: the current step t of raw masked histories (B, 34, 509) — the last row whose
    end-effector quaternion is a unit quaternion (unseen rows hold zeros there)."""
    seen = torch.linalg.vector_norm(history[..., _EE_QUAT], dim=-1) > 0.5
    idx = torch.arange(history.shape[1], device=history.device)
    return torch.where(seen, idx, torch.zeros_like(idx)).amax(dim=1)


class DiffusionModel(nn.Module):
    """A noise-prediction network with its normalisers and schedulers.

    Args:
        config: the policy config.
        obs_normalizer: (509,) fitted on the seen rows of the training split.
        action_normalizer: (7,) fitted on the training actions.

    The normalisers are non-persistent buffers: the state dict holds only the network's
    weights; the normalisers travel in the checkpoint's JSON.
    """

    # non-persistent buffers: the normalisers (float64 for the history, float32 for the actions)
    obs_mid: torch.Tensor
    obs_half: torch.Tensor
    act_mid: torch.Tensor
    act_half: torch.Tensor
    target_cols: torch.Tensor  # (509,) bool, masked_columns()

    def __init__(self, config: PolicyConfig, obs_normalizer: MinMaxNormalizer, action_normalizer: MinMaxNormalizer):
        super().__init__()
        from .networks import build_network

        if obs_normalizer.dim != OBS_DIM or action_normalizer.dim != N_JOINTS:
            from ..errors import ShapeError
            raise ShapeError("normalizer", f"expected {OBS_DIM} observation and {N_JOINTS} action dimensions, "
                                           f"got {obs_normalizer.dim} and {action_normalizer.dim}")
        self.config = config
        self.obs_normalizer = obs_normalizer
        self.action_normalizer = action_normalizer
        self.net = build_network(config)
        # float64: histories are normalised in double precision and then cast (near-constant dimensions)
        self.register_buffer("obs_mid", torch.tensor(obs_normalizer.mid, dtype=torch.float64), persistent=False)
        self.register_buffer("obs_half", torch.tensor(obs_normalizer.half, dtype=torch.float64), persistent=False)
        self.register_buffer("act_mid", torch.tensor(action_normalizer.mid, dtype=torch.float32), persistent=False)
        self.register_buffer("act_half", torch.tensor(action_normalizer.half, dtype=torch.float32), persistent=False)
        self.register_buffer("target_cols", torch.tensor(masked_columns()), persistent=False)
        self.ddpm, self.ddim = make_schedulers(config.diffusion)

    # ------------------------------------------------------------------ normalisation
    def normalize_history(self, history: torch.Tensor, t_idx: torch.Tensor) -> torch.Tensor:
        """Raw masked histories (B, 34, 509) -> normalised float32, with unseen entries kept at 0
        (computed in float64)."""
        keep = (torch.arange(history.shape[1], device=history.device)[None, :, None] <= t_idx[:, None, None]) | self.target_cols
        norm = ((history.double() - self.obs_mid) / self.obs_half).float()
        return torch.where(keep, norm, torch.zeros((), device=history.device))

    def normalize_action(self, action: torch.Tensor) -> torch.Tensor:
        return (action - self.act_mid) / self.act_half

    def unnormalize_action(self, action: torch.Tensor) -> torch.Tensor:
        return action * self.act_half + self.act_mid

    # ------------------------------------------------------------------ training
    def loss(self, obs_n: torch.Tensor, t_idx: torch.Tensor, action_n: torch.Tensor,
             generator: torch.Generator | None = None, reduction: str = "mean") -> torch.Tensor:
        """Epsilon-prediction MSE on normalised inputs (B, 34, 509), (B,), (B, 34, 7)."""
        B = action_n.shape[0]
        dev = action_n.device
        noise = torch.randn(action_n.shape, generator=generator, device=generator.device if generator else dev).to(dev)
        k = torch.randint(0, self.config.diffusion.num_train_timesteps, (B,), generator=generator,
                          device=generator.device if generator else dev).to(dev)
        # (diffusers annotates the timesteps as IntTensor; any integer tensor is what it indexes with)
        noisy = self.ddpm.add_noise(action_n, noise, k)  # type: ignore[arg-type]
        pred = self.net(noisy, k, self.net.encode(obs_n, t_idx))
        err = (pred - noise) ** 2
        return err.mean() if reduction == "mean" else err.mean(dim=(1, 2))

    # ------------------------------------------------------------------ sampling
    @torch.no_grad()
    def sample_normalized(self, obs_n: torch.Tensor, t_idx: torch.Tensor, n: int = 1,
                          generator: torch.Generator | None = None, num_inference_steps: int | None = None,
                          scheduler: str = "ddim", fast: bool = True,
                          known_n: torch.Tensor | None = None, runner: OnnxSampler | None = None) -> torch.Tensor:
        """(B, n, 34, 7) actions in [-1, 1] by reverse diffusion from seeded Gaussian noise.

        The initial noise is drawn from ``generator`` on its device (CPU by default), so the result
        for a fixed generator does not depend on where the network runs.

        ``fast`` (default): the exact fast sampler of :mod:`~hybrid_planner.policies.sampling` where it
        applies (DDIM, eta = 0, eval mode) — the same samples to float32 round-off as ``fast=False``,
        the reference loop of ``net(x, k, cond)`` calls and diffusers' ``DDIMScheduler.step``.

        ``known_n``: (B, 34, 7) normalised actions whose rows ``0..t_idx`` are known (the executed
        steps); the sample is drawn given them (inpainting, :class:`~hybrid_planner.policies.sampling.Known`;
        DDIM with eta = 0 only).

        ``runner``: an :class:`~hybrid_planner.policies.onnx_runtime.OnnxSampler` that runs the fast
        sampler as one exported graph (same samples; used where the fast sampler applies, on the CPU,
        without ``known_n``; otherwise the torch path runs).
        """
        from . import sampling

        B = obs_n.shape[0]
        dev = obs_n.device
        gdev = generator.device if generator is not None else torch.device("cpu")
        x = torch.randn((B * n, STEPS_PER_PHASE, N_JOINTS), generator=generator, device=gdev).to(dev)
        sched = self._scheduler(scheduler, num_inference_steps)
        known = None if known_n is None else self._known(known_n, t_idx, n, scheduler)
        fast = fast and sampling.supports_fast(self, scheduler)
        if fast and runner is not None and known is None and dev.type == "cpu":
            return runner.sample_normalized(obs_n, t_idx, x, B, n, sched).view(B, n, STEPS_PER_PHASE, N_JOINTS)
        cond = self.net.encode(obs_n, t_idx)
        if fast:
            return sampling.fast_sample(self, cond, x, B, n, sched, known).view(B, n, STEPS_PER_PHASE, N_JOINTS)
        if n > 1:
            from .networks import repeat_cond
            cond = repeat_cond(cond, n)
        coeffs = () if known is None else sampling.ddim_coefficients(sched)
        for i, k in enumerate(sched.timesteps):
            kk = torch.full((B * n,), int(k), device=dev, dtype=torch.long)
            eps = self.net(x, kk, cond)
            if scheduler == "ddpm":
                x = sched.step(eps, k, x, generator=generator).prev_sample
            else:
                out = sched.step(eps, k, x, eta=self.config.diffusion.eta, generator=generator)
                x = out.prev_sample
                if known is not None:  # the update the known rows' clean estimate gives (eta = 0)
                    fix = (known.x0 - out.pred_original_sample) * coeffs[i].sqrt_alpha_prev
                    x = torch.where(known.mask, x + fix, x)
        return x.view(B, n, STEPS_PER_PHASE, N_JOINTS)

    def _known(self, known_n: torch.Tensor, t_idx: torch.Tensor, n: int, scheduler: str) -> Known:
        """The :class:`~hybrid_planner.policies.sampling.Known` rows ``0..t_idx`` of ``known_n`` (B, 34, 7), per sample."""
        from ..errors import OutOfRangeError, ShapeError
        from . import sampling

        if scheduler != "ddim" or self.config.diffusion.eta != 0.0:
            raise OutOfRangeError("inpaint", "inpainting needs the DDIM scheduler with eta = 0")
        B = t_idx.shape[0]
        if tuple(known_n.shape) != (B, STEPS_PER_PHASE, N_JOINTS):
            raise ShapeError("known_n", f"expected ({B}, {STEPS_PER_PHASE}, {N_JOINTS}), got {tuple(known_n.shape)}")
        rows = torch.arange(STEPS_PER_PHASE, device=known_n.device)[None, :, None] <= t_idx[:, None, None]
        x0 = known_n.to(torch.float32)
        if n > 1:
            x0, rows = x0.repeat_interleave(n, dim=0), rows.repeat_interleave(n, dim=0)
        return sampling.Known(x0, rows)

    def _scheduler(self, kind: str, steps: int | None) -> Any:
        """The DDIM scheduler (for ``steps`` steps, cached) or a fresh DDPM one (Any: their ``step`` returns
        an output or a tuple, and only the caller knows which scheduler it asked for)."""
        if kind == "ddim":
            if steps is None or steps == len(self.ddim.timesteps):
                return self.ddim
            cache = self.__dict__.setdefault("_ddim_by_steps", {})
            if steps not in cache:
                _, cache[steps] = make_schedulers(self.config.diffusion.replace(num_inference_steps=steps))
            return cache[steps]
        if kind == "ddpm":
            import copy
            sched = copy.deepcopy(self.ddpm)
            sched.set_timesteps(steps or self.config.diffusion.num_train_timesteps)
            return sched
        from ..errors import UnknownNameError
        raise UnknownNameError("scheduler", f"unknown scheduler {kind!r}; valid: 'ddim', 'ddpm'")

    @torch.no_grad()
    def sample(self, history: torch.Tensor, n: int = 1, generator: torch.Generator | None = None,
               num_inference_steps: int | None = None, t_idx: torch.Tensor | None = None,
               fast: bool = True, known: torch.Tensor | None = None,
               runner: OnnxSampler | None = None) -> torch.Tensor:
        """Raw histories (B, 34, 509) -> raw actions (B, n, 34, 7) (normalisation both ways included).

        ``known``: (B, 34, 7) raw network actions (joints, or encoded poses) whose rows ``0..t`` are
        the executed steps, to sample given them; ``runner`` an ONNX Runtime sampler (see :meth:`sample_normalized`)."""
        if t_idx is None:
            t_idx = infer_step(history)
        obs_n = self.normalize_history(history, t_idx)
        known_n = None if known is None else self.normalize_action(known.to(self.act_mid.dtype))
        return self.unnormalize_action(self.sample_normalized(obs_n, t_idx, n, generator, num_inference_steps,
                                                              fast=fast, known_n=known_n, runner=runner))

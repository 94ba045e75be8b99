"""Exponential moving average of model weights (Chi et al.'s EMA with a power-law warm-up).

``decay(k) = min(max_decay, 1 - (1 + k / inv_gamma) ** -power)`` for the ``k``-th update (0 for the
first, ``k = 0``, which copies the weights), so early weights are forgotten quickly and the average
settles as training goes on. The averaged copy is an ordinary module (``ema.model``) that is
evaluated, exported and shipped.

The arithmetic is diffusers' :class:`~diffusers.training_utils.EMAModel` (``use_ema_warmup=True``,
``min_decay=0``, ``update_after_step=0``, ``foreach=True``), whose shadow parameters *are* the
copy's parameters, so every update lands in ``ema.model`` in place (no ``copy_to`` per step).

It replaced a hand-written EMA (``torch._foreach_lerp_``) after a measured comparison
(``benchmarks/bench_ema.py``; torch 2.13 CPU, diffusers 0.43): the same decay at every step
0..2e5 for power 2/3, 0.75, 1 and inv_gamma 1, 2.5; bitwise-equal weights after 300 AdamW steps
of a tiny transformer; the same time per update (median ratio 1.00 on 45,855 parameters, 1.04 on
the 382,567 of ``cpu-small``, about 1 ms beside its 0.8 s training step, one thread at load 6;
``foreach=False`` is 1.7x slower and differs by round-off, so it is not used). A tiny training
run (40 steps) ships byte-identical U-Net weights and transformer weights equal to float32
round-off (1 of 45,855 elements 1 ulp apart): ``torch.lerp`` computes ``end - (end - start) * d``
when ``1 - d >= 0.5`` — only the second update, d = 0.405 — and EMAModel always
``start - (1 - d) * (start - end)``. The cost is importing ``diffusers.training_utils`` once per
training process (~2.5 s; inference never imports this module).

:meth:`EMA.state_dict` is EMAModel's state without its tensors (plain JSON); the tensors are
``ema.model``'s own state dict (``ema.*`` in ``last.safetensors``), so no pickle is involved.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from ._deps import require_diffusers, require_torch

if TYPE_CHECKING:
    import torch
else:
    torch = require_torch()

__all__ = ["EMA", "STATE_KEYS"]

#: The keys of :meth:`EMA.state_dict` (EMAModel's state without ``shadow_params``).
STATE_KEYS = ("decay", "min_decay", "optimization_step", "update_after_step", "use_ema_warmup", "inv_gamma", "power")
#: The keys resume files written before the switch to EMAModel hold (``step`` updates so far).
_OLD_KEYS = {"step": "optimization_step", "max_decay": "decay"}

_M = TypeVar("_M", bound="torch.nn.Module")


class EMA(Generic[_M]):
    """EMA of a module's parameters (buffers are copied), kept in a frozen copy of the module.

    Args:
        model: the trained module (its current weights start the average).
        max_decay: the largest decay, in [0, 1) (e.g. 0.999).
        power, inv_gamma: warm-up shape (> 0; Chi et al. use 0.75 and 1).

    Attributes:
        model: the averaged copy (``eval()`` mode, no gradients); what is evaluated and saved.
    """

    def __init__(self, model: _M, max_decay: float = 0.999, power: float = 0.75, inv_gamma: float = 1.0):
        require_diffusers()
        from diffusers.training_utils import EMAModel  # ~2.5 s on first import (it loads diffusers' models)

        self.model: _M = copy.deepcopy(model).eval()
        self.model.requires_grad_(False)
        self._ema = EMAModel(self.model.parameters(), decay=float(max_decay), min_decay=0.0, update_after_step=0,
                             use_ema_warmup=True, inv_gamma=float(inv_gamma), power=float(power), foreach=True)
        # EMAModel cloned the parameters; point it at the copy's own so that its in-place update is the copy's.
        self._ema.shadow_params = list(self.model.parameters())

    @property
    def step(self) -> int:
        """Updates done so far."""
        return int(self._ema.optimization_step)

    @property
    def max_decay(self) -> float:
        return float(self._ema.decay)

    @property
    def power(self) -> float:
        return float(self._ema.power)

    @property
    def inv_gamma(self) -> float:
        return float(self._ema.inv_gamma)

    def decay(self, step: int | None = None) -> float:
        """The decay the update after ``step`` updates uses (default: the next one); 0 for ``step <= 0``."""
        s = self.step if step is None else int(step)
        return float(self._ema.get_decay(s + 1))  # EMAModel counts the update being made (1 for the first)

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        """Move the average towards ``model``'s weights: ema = d * ema + (1 - d) * w, d = :meth:`decay`.

        ``model`` must have the architecture the EMA was made from (same parameters, same order)."""
        self._ema.step(model.parameters())
        for b_ema, b in zip(self.model.buffers(), model.buffers()):
            b_ema.copy_(b)

    def state_dict(self) -> dict[str, Any]:
        """The scalar state (JSON-serialisable): EMAModel's ``state_dict()`` without ``shadow_params``,
        which are ``self.model``'s parameters (saved with its state dict)."""
        state = self._ema.state_dict()
        return {k: state[k] for k in STATE_KEYS}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict` (or the ``{"step", "max_decay", "power", "inv_gamma"}`` of resume files
        written before the switch to EMAModel); the weights are loaded separately into ``self.model``.

        Raises:
            ValueError: unknown keys, ``shadow_params`` (tensors belong to ``self.model``) or values of the
                wrong type (EMAModel's own checks).
        """
        if not isinstance(state, Mapping):
            raise ValueError(f"the EMA state is a {type(state).__name__}, not a mapping")
        new = {_OLD_KEYS.get(k, k): v for k, v in state.items()}
        unknown = sorted(set(new) - set(STATE_KEYS))
        if unknown:
            raise ValueError(f"the EMA state has unknown keys {unknown} (allowed: {list(STATE_KEYS)})")
        for key, kind in (("min_decay", float), ("inv_gamma", float), ("power", float), ("decay", float)):
            if key in new and isinstance(new[key], int) and not isinstance(new[key], bool):
                new[key] = kind(new[key])  # JSON writes 1.0 as 1.0, but a hand-edited 1 is fine too
        self._ema.load_state_dict(new)

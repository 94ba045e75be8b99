"""Exponential moving average of model weights (Chi et al.'s EMA with a power-law warm-up).

``decay(step) = min(max_decay, 1 - (1 + step / inv_gamma) ** -power)`` (0 for the first steps), so
early weights are forgotten quickly and the average settles as training goes on. The averaged
copy is an ordinary module (``ema.model``) that is evaluated, exported and shipped.
"""

from __future__ import annotations

import copy

from ._deps import require_torch

torch = require_torch()

__all__ = ["EMA"]


class EMA:
    """EMA of a module's parameters (buffers are copied).

    Args:
        model: the trained module (its current weights start the average).
        max_decay: the largest decay (e.g. 0.999).
        power, inv_gamma: warm-up shape.
    """

    def __init__(self, model: torch.nn.Module, max_decay: float = 0.999, power: float = 0.75, inv_gamma: float = 1.0):
        self.model = copy.deepcopy(model).eval()
        self.model.requires_grad_(False)
        self.max_decay, self.power, self.inv_gamma = float(max_decay), float(power), float(inv_gamma)
        self.step = 0

    def decay(self, step: int | None = None) -> float:
        s = self.step if step is None else step
        value = 1.0 - (1.0 + s / self.inv_gamma) ** -self.power
        return 0.0 if s <= 0 else min(self.max_decay, max(0.0, value))

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        """Move the average towards ``model``'s weights: ema = d * ema + (1 - d) * w."""
        d = self.decay()
        ema_p = [p for p in self.model.parameters()]
        new_p = [p.detach() for p in model.parameters()]
        if d == 0.0:
            torch._foreach_copy_(ema_p, new_p)
        else:
            torch._foreach_lerp_(ema_p, new_p, 1.0 - d)
        for b_ema, b in zip(self.model.buffers(), model.buffers()):
            b_ema.copy_(b)
        self.step += 1

    def state_dict(self) -> dict:
        return {"step": self.step, "max_decay": self.max_decay, "power": self.power, "inv_gamma": self.inv_gamma}

    def load_state_dict(self, state: dict) -> None:
        self.step = int(state["step"])

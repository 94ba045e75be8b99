"""Optional heavy dependencies of the policies (torch, diffusers), imported on demand."""

from __future__ import annotations

from ..errors import OptionalDependencyError

__all__ = ["require_torch", "require_diffusers"]


def require_torch():
    """The ``torch`` module, or :class:`OptionalDependencyError` naming the ``torch`` extra."""
    try:
        import torch
    except ImportError:  # pragma: no cover - depends on the environment
        raise OptionalDependencyError("torch", "torch") from None
    return torch


def require_diffusers():
    """The ``diffusers`` module (its schedulers), or :class:`OptionalDependencyError`."""
    try:
        import diffusers
    except ImportError:  # pragma: no cover - depends on the environment
        raise OptionalDependencyError("diffusers", "torch") from None
    return diffusers

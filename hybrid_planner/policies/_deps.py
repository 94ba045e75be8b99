"""Optional heavy dependencies of the policies (torch, diffusers), imported on demand."""

from __future__ import annotations

from types import ModuleType
from typing import TYPE_CHECKING

from ..errors import DeviceUnavailableError, OptionalDependencyError, UnknownNameError

if TYPE_CHECKING:
    import torch

__all__ = ["require_torch", "require_diffusers", "resolve_device", "DEVICE_TYPES"]

#: The torch device types the policies run on.
DEVICE_TYPES = ("cpu", "cuda", "mps")


def require_torch() -> ModuleType:
    """The ``torch`` module, or :class:`OptionalDependencyError` naming the ``torch`` extra."""
    try:
        import torch
    except ImportError:  # pragma: no cover - depends on the environment
        raise OptionalDependencyError("torch", "torch") from None
    return torch


def require_diffusers() -> ModuleType:
    """The ``diffusers`` module (its schedulers), or :class:`OptionalDependencyError`."""
    try:
        import diffusers
    except ImportError:  # pragma: no cover - depends on the environment
        raise OptionalDependencyError("diffusers", "torch") from None
    return diffusers


def resolve_device(device: str | torch.device, field: str = "device") -> torch.device:
    """``device`` (a name such as ``"cpu"``, ``"cuda"``, ``"cuda:1"``, or a ``torch.device``) as a
    ``torch.device`` this machine has.

    Raises :class:`~hybrid_planner.errors.UnknownNameError` for an unknown device type and
    :class:`~hybrid_planner.errors.DeviceUnavailableError` when it is not available (``"cuda"``
    without CUDA: torch would fail later with a bare ``AssertionError``).
    """
    torch = require_torch()
    if not isinstance(device, (str, torch.device)):
        raise UnknownNameError(field, f"expected a device name ({', '.join(DEVICE_TYPES)}) or a torch.device, "
                                      f"got {type(device).__name__}")
    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError, TypeError):
        raise UnknownNameError(field, f"unknown device {device!r}; valid types: {', '.join(DEVICE_TYPES)}") from None
    if dev.type not in DEVICE_TYPES:
        raise UnknownNameError(field, f"unknown device {str(dev)!r}; valid types: {', '.join(DEVICE_TYPES)}")
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise DeviceUnavailableError(field, f"{str(dev)!r} was asked for, but CUDA is not available on this "
                                                "machine (torch.cuda.is_available() is False); use 'cpu'")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise DeviceUnavailableError(field, f"{str(dev)!r} was asked for, but this machine has "
                                                f"{torch.cuda.device_count()} CUDA device(s)")
    if dev.type == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise DeviceUnavailableError(field, f"{str(dev)!r} was asked for, but MPS is not available on this machine")
    return dev

"""Typed errors raised by hybrid_planner.

Every error raised for bad input derives from :class:`InputError` (itself a
``ValueError``) and names the offending field and what is allowed, so that a
caller can both catch it generically and read a useful message.
"""

from __future__ import annotations

__all__ = [
    "HybridPlannerError",
    "InputError",
    "ShapeError",
    "NonFiniteError",
    "OutOfRangeError",
    "UnknownNameError",
    "QuaternionError",
    "OptionalDependencyError",
]


class HybridPlannerError(Exception):
    """Base class of every error raised on purpose by hybrid_planner."""


class InputError(HybridPlannerError, ValueError):
    """Bad input: the message names the field and the allowed values."""

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f"{field}: {message}")


class ShapeError(InputError):
    """An array has the wrong shape or number of dimensions."""


class NonFiniteError(InputError):
    """An array contains NaN or infinite values."""


class OutOfRangeError(InputError):
    """A value lies outside its allowed range (e.g. joints outside limits)."""


class UnknownNameError(InputError, KeyError):
    """A frame, link, model or option name is not known; the message lists valid names."""

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return ValueError.__str__(self)


class QuaternionError(InputError):
    """A quaternion is not of unit norm (within tolerance)."""


class OptionalDependencyError(HybridPlannerError, ImportError):
    """An optional dependency is missing; the message says which extra installs it."""

    def __init__(self, package: str, extra: str):
        self.package = package
        self.extra = extra
        super().__init__(
            f"{package} is required for this feature: pip install 'hybrid-planner[{extra}]'"
            f" (or pip install {package})"
        )

"""Typed errors raised by hybrid_planner.

Every error raised for bad input derives from :class:`InputError` (itself a
``ValueError``) and names the offending field and what is allowed, so that a
caller can both catch it generically and read a useful message.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from os import PathLike

__all__ = [
    "HybridPlannerError",
    "InputError",
    "ShapeError",
    "NonFiniteError",
    "OutOfRangeError",
    "UnknownNameError",
    "QuaternionError",
    "OptionalDependencyError",
    "FileFormatError",
    "MissingFileError",
    "DeviceUnavailableError",
    "CapExceededError",
    "WorkerDiedError",
]


def _rebuild(cls, args, state):
    """Unpickle a :class:`HybridPlannerError` without calling its ``__init__`` (whose signature varies)."""
    # the allocator of the most derived built-in base that has one (OSError's for FileNotFoundError
    # mixins: its instance layout differs from ValueError's)
    solid = max((b for b in cls.__mro__ if b.__module__ == "builtins"), key=lambda b: b.__basicsize__)
    obj = solid.__new__(cls, *args)
    BaseException.__init__(obj, *args)
    obj.__dict__.update(state)
    return obj


class HybridPlannerError(Exception):
    """Base class of every error raised on purpose by hybrid_planner.

    Picklable whatever a subclass's ``__init__`` takes, so an error raised in a worker process
    reaches its parent intact (``multiprocessing`` re-raises it there).
    """

    def __reduce__(self):
        return (_rebuild, (type(self), self.args, dict(self.__dict__)))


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


class CapExceededError(OutOfRangeError):
    """A count (obstacle spheres, samples, ...) is above a fixed cap that bounds time and memory;
    the message names the cap (e.g. ``MAX_OBSTACLE_SPHERES``) and its value, ``cap`` / ``limit`` hold them."""

    def __init__(self, field: str, value: int, cap: str, limit: int, what: str = ""):
        self.cap, self.limit, self.value = cap, int(limit), int(value)
        super().__init__(field, f"{int(value)}{' ' + what if what else ''} exceeds the cap {cap} = {int(limit)}")


class FileFormatError(InputError):
    """A file is missing, truncated, damaged or not of the expected kind.

    The message names the file and what is wrong; ``path`` holds the file, ``reason`` what is wrong,
    ``field`` the argument that named the file (``"checkpoint"``, ``"dataset"``, ``"resume"``, ...).
    """

    def __init__(self, field: str, path: str | PathLike[str], reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(field, f"{self.path!r}: {reason}")


class MissingFileError(FileFormatError, FileNotFoundError):
    """A file that should be there is not (also a ``FileNotFoundError``)."""

    def __str__(self) -> str:
        return ValueError.__str__(self)


class DeviceUnavailableError(InputError):
    """A torch device was asked for that this machine does not have (e.g. ``"cuda"`` without CUDA)."""


class OptionalDependencyError(HybridPlannerError, ImportError):
    """An optional dependency is missing; the message says which extra installs it."""

    def __init__(self, package: str, extra: str):
        self.package = package
        self.extra = extra
        super().__init__(
            f"{package} is required for this feature: pip install 'hybrid-planner[{extra}]'"
            f" (or pip install {package})"
        )


class WorkerDiedError(HybridPlannerError, RuntimeError):
    """A worker process of a pool ended without raising an exception (killed by a signal, e.g. SIGKILL
    from the out-of-memory killer, or ``os._exit``), so the pool cannot go on.

    The message names the dead worker, the work it held and how to resume. Attributes: ``field``: the
    argument whose work died (``"workers"``); ``pid`` / ``exitcode``: the dead worker's (None where not
    known; ``-N`` means killed by signal N); ``task``: what the dead worker held (e.g. ``"chunk 3"``),
    None if it had not started one; ``lost``: every unit of work in flight that was not written (the
    other workers are stopped too); ``path``: the folder the work goes to.
    """

    def __init__(self, message: str, *, field: str = "workers", pid: int | None = None,
                 exitcode: int | None = None, task: str | None = None, lost: tuple = (),
                 path: str | PathLike[str] | None = None):
        self.field = field
        self.pid = None if pid is None else int(pid)
        self.exitcode = None if exitcode is None else int(exitcode)
        self.task = task
        self.lost = tuple(lost)
        self.path = None if path is None else str(path)
        super().__init__(f"{field}: {message}")

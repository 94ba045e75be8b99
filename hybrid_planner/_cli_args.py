"""Argument types and output-path checks shared by the ``hybrid-planner`` subcommands (internal).

The ``type=`` functions raise ``argparse.ArgumentTypeError``, so a bad value ends in argparse's
usage error (exit status 2, the usage line and the option named) before any work starts.
:func:`check_output` checks a path computed at run time the same way and raises a typed
:class:`~hybrid_planner.errors.InputError` naming the option.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from pathlib import Path

from .errors import InputError

__all__ = ["positive_int", "nonneg_int", "seed_int", "positive_float", "device_arg", "device_or_auto", "output_file",
           "output_dir", "input_dir", "check_output", "int_in", "MAX_SEED"]

#: Largest seed the command line accepts (numpy and torch both take it).
MAX_SEED = 2**63 - 1


def _int(text: str) -> int:
    try:
        return int(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def positive_int(text: str) -> int:
    """An integer >= 1."""
    v = _int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {v}")
    return v


def nonneg_int(text: str) -> int:
    """An integer >= 0."""
    v = _int(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {v}")
    return v


def seed_int(text: str) -> int:
    """A seed: an integer in [0, 2**63 - 1]."""
    v = _int(text)
    if not 0 <= v <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, 2**63 - 1], got {v}")
    return v


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """A type: an integer in [lo, hi]."""
    def conv(text: str) -> int:
        v = _int(text)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer in [{lo}, {hi}], got {v}")
        return v
    conv.__name__ = f"int in [{lo}, {hi}]"
    return conv


def positive_float(text: str) -> float:
    """A finite number > 0."""
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def device_arg(text: str, *, allow_auto: bool = False) -> str:
    """A torch device this machine has: ``cpu``, ``cuda``, ``cuda:N``, ``mps`` (and ``auto`` where allowed)."""
    if text == "cpu" or (allow_auto and text == "auto"):
        return text
    try:
        from .policies._deps import resolve_device

        resolve_device(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc).split(": ", 1)[-1]) from None
    except ImportError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def device_or_auto(text: str) -> str:
    """:func:`device_arg` or ``auto`` (CUDA when available, else the CPU)."""
    return device_arg(text, allow_auto=True)


def _writable_problem(path: Path, kind: str) -> str | None:
    """Why ``path`` cannot be written as a ``kind`` ("file" or "dir"), or None when it can."""
    if path.exists():
        if kind == "file" and path.is_dir():
            return "is a folder, expected a file path"
        if kind == "dir" and not path.is_dir():
            return "exists and is not a folder"
        if not os.access(path, os.W_OK):
            return "is not writable"
        if kind == "file" and not os.access(path.parent, os.W_OK | os.X_OK):
            return f"its folder {str(path.parent)!r} is not writable (files are replaced atomically there)"
        return None
    parent = path.parent
    while not parent.exists():  # the folders that would be created
        if parent == parent.parent:
            break
        parent = parent.parent
    if not parent.is_dir():
        return f"cannot be created: {str(parent)!r} is not a folder"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"cannot be created: {str(parent)!r} is not writable"
    return None


def check_output(path, kind: str = "file", option: str = "--out") -> Path:
    """``path`` as a Path after checking it can be written (as a file, or a folder to write into).

    Raises :class:`~hybrid_planner.errors.InputError` naming ``option`` and the path.
    """
    p = Path(path)
    why = _writable_problem(p, kind)
    if why is not None:
        raise InputError(option, f"{str(p)!r} {why}")
    return p


def output_file(text: str) -> str:
    """A file path that can be written (its folder exists or can be created, and is writable)."""
    why = _writable_problem(Path(text), "file")
    if why is not None:
        raise argparse.ArgumentTypeError(f"{text!r} {why}")
    return text


def output_dir(text: str) -> str:
    """A folder that exists and is writable, or can be created."""
    why = _writable_problem(Path(text), "dir")
    if why is not None:
        raise argparse.ArgumentTypeError(f"{text!r} {why}")
    return text


def input_dir(text: str) -> str:
    """A folder that exists."""
    if not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is not an existing folder")
    return text

"""Small validation helpers shared by every module (internal)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from .errors import CapExceededError, NonFiniteError, OutOfRangeError, ShapeError, UnknownNameError


def as_array(
    name: str,
    value,
    shape: Sequence[int | None] | None = None,
    *,
    ndim_options: Iterable[int] | None = None,
    finite: bool = True,
    dtype=np.float64,
) -> np.ndarray:
    """Convert ``value`` to a float array and check its shape and finiteness.

    ``shape`` entries that are ``None`` match any length. Raises :class:`ShapeError`
    or :class:`NonFiniteError` naming ``name``; complex input to a real ``dtype`` raises
    :class:`ShapeError` too (numpy would drop the imaginary part with a mere warning).
    """
    if not np.issubdtype(np.dtype(dtype), np.complexfloating) and _is_complex(value):
        raise ShapeError(name, "complex values are not allowed (the imaginary part would be dropped); pass real numbers")
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ShapeError(name, f"cannot be converted to a {np.dtype(dtype).name} array ({exc})") from None
    if ndim_options is not None and arr.ndim not in tuple(ndim_options):
        raise ShapeError(name, f"expected {' or '.join(map(str, ndim_options))} dimensions, got shape {arr.shape}")
    if shape is not None:
        ok = arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape))
        if not ok:
            want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
            raise ShapeError(name, f"expected shape {want}, got {arr.shape}")
    if finite and arr.size and not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise NonFiniteError(name, f"contains NaN or inf (first at index {tuple(int(i) for i in bad)})")
    return arr


def _is_complex(value) -> bool:
    """Whether ``value`` holds complex numbers (an array of complex dtype, a complex scalar, or a
    sequence with one), without converting it."""
    if isinstance(value, (complex, np.complexfloating)):
        return True
    dt = getattr(value, "dtype", None)
    if dt is not None:
        return np.issubdtype(dt, np.complexfloating)
    if isinstance(value, (list, tuple)):
        try:
            return np.asarray(value).dtype.kind == "c"
        except (TypeError, ValueError):  # ragged: the conversion that follows reports it
            return False
    return False


def check_cap(name: str, value: int, cap_name: str, cap: int, what: str = "") -> int:
    """Check a count ``value`` is at most ``cap``; :class:`CapExceededError` names ``name`` and ``cap_name``."""
    if int(value) > int(cap):
        raise CapExceededError(name, int(value), cap_name, int(cap), what)
    return int(value)


def check_range(name: str, value: float, lo: float | None = None, hi: float | None = None, *, lo_open=False, hi_open=False) -> float:
    """Check a scalar lies in [lo, hi] (or the open variant); return it as float."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise OutOfRangeError(name, f"expected a number, got {value!r}") from None
    if not np.isfinite(v):
        raise NonFiniteError(name, f"expected a finite number, got {v}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise OutOfRangeError(name, f"must be {'>' if lo_open else '>='} {lo}, got {v}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise OutOfRangeError(name, f"must be {'<' if hi_open else '<='} {hi}, got {v}")
    return v


def check_positive_int(name: str, value) -> int:
    """Check ``value`` is an int >= 1."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise OutOfRangeError(name, f"expected a positive integer, got {value!r}")
    if value < 1:
        raise OutOfRangeError(name, f"must be >= 1, got {value}")
    return int(value)


def check_int_in(name: str, value, lo: int | None = None, hi: int | None = None, note: str = "",
                 verb: str = "expected") -> int:
    """Check ``value`` is an integer (not a bool, not a float) in ``[lo, hi]`` (``None``: unbounded on that
    side); the error names ``name``, the range and ``note`` (e.g. ``" (0: off)"``)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) \
            or (lo is not None and value < lo) or (hi is not None and value > hi):
        rng = ("" if lo is None and hi is None else f" >= {lo}" if hi is None else f" <= {hi}" if lo is None
               else f" in [{lo}, {hi}]")
        raise OutOfRangeError(name, f"{verb} an integer{rng}{note}, got {value!r}")
    return int(value)


def check_seconds(name: str, value, lo: float, hi: float, *, lo_open: bool = False, note: str = "") -> float:
    """Check ``value`` is a real number of seconds (not a bool, not NaN) in ``[lo, hi]`` (``(lo, hi]`` with
    ``lo_open``); the error names ``name`` and the range."""
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating))
    # (NaN fails the comparisons; an int past float's range never reaches them as a float)
    if not ok or not ((lo < value) if lo_open else (lo <= value)) or not value <= hi:
        raise OutOfRangeError(name, f"expected seconds in {'(' if lo_open else '['}{lo:g}, {hi:g}]{note}, got {value!r}")
    return float(value)


def check_choice(name: str, value: str, choices: Iterable[str]) -> str:
    """Check ``value`` is one of ``choices``; the error lists them."""
    choices = list(choices)
    if value not in choices:
        raise UnknownNameError(name, f"unknown value {value!r}; valid choices: {', '.join(map(repr, choices))}")
    return value


#: What :func:`rng_from` accepts (the samplers' ``rng``): a seed, a numpy Generator (used as is) or None
#: (fresh entropy).
SeedLike = int | np.integer | np.random.Generator | None


def rng_from(seed_or_generator) -> np.random.Generator:
    """A numpy Generator from a seed, a Generator (returned as is) or None (fresh entropy)."""
    if isinstance(seed_or_generator, np.random.Generator):
        return seed_or_generator
    if seed_or_generator is None or isinstance(seed_or_generator, (int, np.integer)):
        return np.random.default_rng(seed_or_generator)
    raise OutOfRangeError("seed", f"expected an int, a numpy Generator or None, got {type(seed_or_generator).__name__}")

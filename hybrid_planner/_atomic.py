"""Atomic file writes: a temporary file beside the target, flushed and fsynced, then ``os.replace``.

A reader never sees a half-written file; a failure leaves the previous file, or none, and no
temporary file behind. A kill (SIGKILL, SIGTERM) may leave the temporary file (``.<name>.*.tmp``
beside the target), never a damaged target; data generation removes its own at the next start.
Every writer of the package goes through these two helpers::

    with atomic_open(path, "wb") as fh:      # a file object, for writers that take one
        np.savez_compressed(fh, **arrays)
    with atomic_path(path) as tmp:           # a file name, for writers that want one (pandas)
        df.to_parquet(tmp)
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from ._validate import check_choice

__all__ = ["atomic_path", "atomic_open"]


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[str]:
    """Yield the name of a temporary file beside ``path`` (its folder is created); when the block
    ends without an error the file becomes ``path`` (mode 644), otherwise it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO[Any]]:
    """``open(path, mode)`` for writing (``"w"`` or ``"wb"``), atomically (see :func:`atomic_path`)."""
    check_choice("mode", mode, ("w", "wb"))
    with atomic_path(path) as tmp:
        with open(tmp, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())

"""Atomic writes: a failed write leaves the previous file and no temporary file behind."""

import pytest

from hybrid_planner._atomic import atomic_open, atomic_path
from hybrid_planner.errors import InputError


def test_success_replaces_and_failure_keeps_the_old_file(tmp_path):
    target = tmp_path / "sub" / "out.txt"
    with atomic_open(target, "w") as fh:
        fh.write("first")
    assert target.read_text() == "first" and oct(target.stat().st_mode & 0o777) == "0o644"
    with pytest.raises(RuntimeError):
        with atomic_open(target, "w") as fh:
            fh.write("half")
            raise RuntimeError("killed mid-write")
    assert target.read_text() == "first"
    assert sorted(p.name for p in target.parent.iterdir()) == ["out.txt"]  # no temporary left
    with atomic_path(tmp_path / "b.bin") as tmp:
        with open(tmp, "wb") as fh:
            fh.write(b"\x00\x01")
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01"
    with pytest.raises(InputError, match="mode"):
        with atomic_open(target, "a"):
            pass

"""Writing a benchmark's results file: the JSON document the benchmarks leave in ``benchmarks/results/``
(or wherever ``--json`` says), its folder created, and a line saying where it went."""

from __future__ import annotations

import json
import os

__all__ = ["write_results"]


def write_results(res: dict, path: str) -> None:
    """Write ``res`` as JSON (indent 1) to ``path``, creating its folder, and print ``wrote PATH``."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(res, f, indent=1)
    print(f"wrote {path}")

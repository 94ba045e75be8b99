"""The share of annotated public arguments (scripts/annotation_coverage.py) does not fall (issue 16,
item 6: the goal is >= 90 %; the floor below is what the package had when it was measured, raise
it as annotations are added)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FLOOR = 0.64  # measured 64.8 % (1,057 of 1,630) when the script was added


def _script():
    spec = importlib.util.spec_from_file_location("annotation_coverage", ROOT / "scripts" / "annotation_coverage.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_public_arguments_stay_annotated():
    n_ann, n_arg, n_ret, n_fn, missing = _script().coverage()
    assert n_arg > 1000 and n_fn > 500  # it found the package
    assert len(missing) == n_arg - n_ann
    assert n_ann / n_arg >= FLOOR, f"{n_ann}/{n_arg} public arguments annotated; see --missing"


"""Every public argument and return of the package is annotated (scripts/annotation_coverage.py;
issue 16, item 6 asked for >= 90 %, and session 9 annotated all of them): a new unannotated public
argument fails here, listed."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _script():
    spec = importlib.util.spec_from_file_location("annotation_coverage", ROOT / "scripts" / "annotation_coverage.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_public_arguments_stay_annotated():
    n_ann, n_arg, n_ret, n_fn, missing = _script().coverage()
    assert n_arg > 1000 and n_fn > 500  # it found the package
    assert len(missing) == n_arg - n_ann
    assert not missing, "unannotated public arguments: " + ", ".join(missing[:20])
    assert n_ret == n_fn, f"{n_fn - n_ret} public functions without a return annotation"


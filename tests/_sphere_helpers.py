"""Helpers shared by the sphere-geometry tests (not a test module: pytest does not collect it).

* :func:`write_chain_urdf`: the small 3-joint arm that the FK, fitting and checker tests run on besides
  the Panda (test_spheres.py, test_fk_blocked.py), with links of the caller's geometry.
* :func:`assert_same_narrowphase`: two ``SphereGeometry.evaluate`` results (the numpy and the numba
  narrowphase) have the same samples and pairs, and clearances equal to rounding (test_geometry.py,
  test_fast_geometry.py).
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

#: The chain's joints: j1 revolute about z; j2 revolute about an unaligned axis after a rotated
#: placement; j3 prismatic. Links ``base``, ``arm``, ``tip``, ``slider`` (the end effector).
CHAIN_JOINTS = textwrap.dedent("""\
    <joint name="j1" type="revolute"><parent link="base"/><child link="arm"/><origin xyz="0 0 0.1"/>
      <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
    <joint name="j2" type="revolute"><parent link="arm"/><child link="tip"/><origin xyz="0.25 0 0" rpy="0 0.4 0"/>
      <axis xyz="0 0.6 0.8"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
    <joint name="j3" type="prismatic"><parent link="tip"/><child link="slider"/><origin xyz="0 0.05 0.1"/>
      <axis xyz="1 0 0"/><limit lower="-0.1" upper="0.1" effort="1" velocity="1"/></joint>
    """)

#: The keyword arguments of the narrowphase comparisons on ``crafted_problem(1)``.
NARROWPHASE_KW = dict(threshold=0.08, resolve_lb=0.0025, spacing=0.015, min_substeps=1, max_bisections=7)


def write_chain_urdf(folder: Path, name: str, links: str) -> Path:
    """Write ``folder / f"{name}.urdf"``: a robot ``name`` with the ``<link>`` elements ``links`` (XML, one
    per line; they must define ``base``, ``arm``, ``tip`` and ``slider``) and :data:`CHAIN_JOINTS`."""
    body = textwrap.indent(textwrap.dedent(links).strip() + "\n" + CHAIN_JOINTS, "  ")
    path = Path(folder) / f"{name}.urdf"
    path.write_text(f'<?xml version="1.0"?>\n<robot name="{name}">\n{body}</robot>\n')
    return path


def assert_same_narrowphase(a, b) -> None:
    """``a`` and ``b`` (``SphereGeometry.evaluate`` results of one path) have the same sample times and the
    same pairs in the same order, and pair clearances, sample bounds and least clearance within 1e-12 m."""
    np.testing.assert_array_equal(a.time, b.time)
    for f in ("pair_sample", "pair_robot", "pair_obstacle"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    np.testing.assert_allclose(b.pair_clearance, a.pair_clearance, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.sample_lb, a.sample_lb, rtol=0, atol=1e-12)
    assert b.min_clearance == pytest.approx(a.min_clearance, abs=1e-12)

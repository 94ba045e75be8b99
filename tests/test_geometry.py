"""The refinement's sphere geometry against brute force: every pair below the threshold is found
with its exact nearest obstacle sphere, and the per-sample bounds are lower bounds."""

import numpy as np
import pytest
from _sphere_helpers import NARROWPHASE_KW, assert_same_narrowphase  # tests/_sphere_helpers.py

from hybrid_planner.errors import OptionalDependencyError, UnknownNameError
from hybrid_planner.refinement import _kernels
from hybrid_planner.refinement.geometry import SphereGeometry, _pairwise
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.robot.spheres import load_sphere_model

ROBOT, SPHERES = load_panda(), load_sphere_model("panda")
GEOMS = {"numpy": SphereGeometry(ROBOT, SPHERES, "numpy")}
if _kernels.HAVE_NUMBA:
    GEOMS["numba"] = SphereGeometry(ROBOT, SPHERES, "numba")
GEOM = GEOMS["numpy"]
BACKENDS = [pytest.param("numpy"), pytest.param("numba", marks=pytest.mark.skipif(
    not _kernels.HAVE_NUMBA, reason="numba not installed: pip install 'hybrid-planner[fast]'"))]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("n_obstacles,hold", [(7, 0), (61, 0), (183, 0), (61, 1), (30, 3), (150, 1)])
def test_pairs_and_bounds_match_brute_force(n_obstacles, hold, backend):
    # hold > 0: the obstacles of forecast.with_terminal_hold (copies on all rows but the last), whose
    # copies the evaluation skips before the last interval
    from hybrid_planner.forecast import with_terminal_hold

    rng = np.random.default_rng(n_obstacles)
    q = HOME_Q + np.cumsum(rng.normal(0, 0.04, (34, 7)), axis=0)
    obst = np.zeros((34 + hold, n_obstacles, 4))
    obst[..., :3] = rng.uniform([0.0, -0.6, 0.0], [0.9, 0.6, 1.1], (1, n_obstacles, 3))
    obst[..., :3] += np.cumsum(rng.normal(0, 0.01, (34 + hold, n_obstacles, 3)), axis=0)
    obst[..., 3] = rng.uniform(0.02, 0.08, (1, n_obstacles))
    obst = with_terminal_hold(obst, 34)
    if hold:  # make the hold rows come close to the arm's last configuration
        obst[-1, n_obstacles:, :3] = GEOM.positions(q[-1:])[0, rng.integers(0, 61, obst.shape[1] - n_obstacles), :3]
    threshold = 0.06
    ev = GEOMS[backend].evaluate(q, obst, 3, threshold=threshold, resolve_lb=0.01, spacing=0.01)
    found = {(int(s), int(r)): (int(o), float(d)) for s, r, o, d in
             zip(ev.pair_sample, ev.pair_robot, ev.pair_obstacle, ev.pair_clearance)}
    n_expected = 0
    for m in range(ev.n_samples):
        d = _pairwise(ev.robot[m], ev.obstacles[m])  # (S, N) exact
        assert ev.sample_lb[m] <= d.min() + 1e-7
        if d.min() < threshold:
            assert ev.sample_lb[m] == pytest.approx(d.min(), abs=1e-7)
        for r in np.flatnonzero(d.min(axis=1) < threshold):
            n_expected += 1
            o, dist = found[(m, int(r))]
            assert dist == pytest.approx(d[r].min(), abs=1e-7)
            assert d[r, o] == pytest.approx(d[r].min(), abs=1e-7)
    assert len(found) == n_expected
    assert ev.min_clearance == pytest.approx(min(_pairwise(ev.robot[m], ev.obstacles[m]).min()
                                                 for m in range(ev.n_samples)), abs=1e-7)


@pytest.mark.skipif(not _kernels.HAVE_NUMBA, reason="numba not installed: pip install 'hybrid-planner[fast]'")
def test_numba_narrowphase_agrees_with_numpy():
    # a path that passes close to the ghost: the same samples, the same pairs in the same order,
    # clearances equal to rounding
    from hybrid_planner.refinement.crafted import crafted_problem

    prob = crafted_problem(1)
    a = GEOMS["numpy"].evaluate(prob.proposal, prob.obstacles, 1, **NARROWPHASE_KW)
    b = GEOMS["numba"].evaluate(prob.proposal, prob.obstacles, 1, **NARROWPHASE_KW)
    assert a.pair_sample.size > 50  # the case does exercise the narrowphase
    assert_same_narrowphase(a, b)


def test_geometry_backend_choices(monkeypatch):
    with pytest.raises(UnknownNameError, match="backend"):
        SphereGeometry(ROBOT, SPHERES, "cuda")
    monkeypatch.setattr(_kernels, "_numba", None)
    with pytest.raises(OptionalDependencyError, match=r"hybrid-planner\[fast\]"):
        _kernels.require_numba()

"""Compiled geometry against independent references: the refinement's compiled narrowphase for any
number of obstacles (equal to the numpy forms, and to brute force), the compiled sphere FK (equal to
``spheres.sphere_positions``) and the compiled configuration checker (equal to FK + all pairwise
distances)."""

import numpy as np
import pytest
from _sphere_helpers import NARROWPHASE_KW, assert_same_narrowphase  # tests/_sphere_helpers.py

from hybrid_planner.config_check import ConfigurationChecker
from hybrid_planner.errors import NonFiniteError, OutOfRangeError, ShapeError
from hybrid_planner.refinement import _kernels
from hybrid_planner.refinement.geometry import SphereGeometry, _bounding, _obstacle_groups
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.robot.fast_kinematics import SphereKinematics, compiled_sphere_positions
from hybrid_planner.robot.sphere_kinematics import sphere_positions
from hybrid_planner.robot.spheres import load_sphere_model

ROBOT, SPHERES = load_panda(), load_sphere_model("panda")
GEOM = SphereGeometry(ROBOT, SPHERES, "numpy")
LO, HI = ROBOT.limits.q_min, ROBOT.limits.q_max
needs_numba = pytest.mark.skipif(not _kernels.HAVE_NUMBA, reason="numba not installed: pip install 'hybrid-planner[fast]'")


def brute_clearances(q, obstacles):
    """(M, S, N) clearances of every robot/obstacle sphere pair: FK by sphere_positions, then all pairs."""
    rob = sphere_positions(ROBOT, SPHERES, q, check_limits=False)
    obst = np.broadcast_to(obstacles, (rob.shape[0],) + np.shape(obstacles)[-2:])
    diff = rob[:, :, None, :3] - obst[:, None, :, :3]
    return np.linalg.norm(diff, axis=-1) - rob[:, :, None, 3] - obst[:, None, :, 3]


def ghost_rows():
    """(102, 61, 4) ghost spheres and (102, 7) arm joints of the first evaluation episode."""
    from hybrid_planner.datasets import load_dataset

    ds = load_dataset("collision_avoidance")
    ep = int(ds.split("eval")[0])
    q = np.concatenate([ds.phase(ep, k).q for k in range(3)])
    return ds.ghost_spheres_episode(ep), q


GHOST, ARM_Q = ghost_rows()


# ============================================================================ narrowphase
def narrow_inputs(N, n=40, seed=0, near=False):
    """Robot spheres and group bounds of ``n`` configurations, ``N`` random obstacles (some at the arm)."""
    rng = np.random.default_rng(seed)
    q = HOME_Q + rng.normal(0, 0.5, (n, 7))
    allsph = sphere_positions(ROBOT, GEOM._combined, q, check_limits=False)
    rob, rbound = allsph[:, :61], allsph[:, 61:]
    obst = np.zeros((n, N, 4))
    obst[..., :3] = rng.uniform([0.0, -0.6, 0.0], [0.9, 0.6, 1.1], (n, N, 3))
    obst[..., 3] = rng.uniform(0.02, 0.08, (n, N))
    if near and N:  # a quarter of the obstacles right at robot spheres: many close triples, penetrations
        k = max(1, N // 4)
        obst[:, :k, :3] = rob[:, rng.integers(0, 61, k), :3] + rng.normal(0, 0.05, (n, k, 3))
    if N >= 2:  # an exact tie: obstacle 1 repeats obstacle 0 (the lowest index must win)
        obst[:, 1] = obst[:, 0]
    return rob, rbound, obst, _bounding(obst, _obstacle_groups(N))


def assert_same(a, b):
    np.testing.assert_allclose(b[0], a[0], rtol=0, atol=1e-12)
    for k in range(3):
        np.testing.assert_array_equal(np.asarray(b[1][k]), np.asarray(a[1][k]))
    np.testing.assert_allclose(b[1][3], a[1][3], rtol=0, atol=1e-12)


@needs_numba
@pytest.mark.parametrize("near", [False, True])
@pytest.mark.parametrize("N", [1, 2, 61, 183, 366, 1000])
def test_compiled_narrowphase_equals_numpy(N, near):
    rob, rbound, obst, ob = narrow_inputs(N, seed=N, near=near)
    og = _obstacle_groups(N)
    for thr in (0.0, 0.05, 0.3):
        a = GEOM._near_groups(rob, rbound, obst, ob, thr)
        assert_same(a, _kernels.near_groups(rob, rbound, GEOM.groups, obst, ob, og, thr))
        a = GEOM._near_scan(rob, rbound, obst, ob, thr)  # the scan form, also beyond SCAN_ALL_MAX
        assert_same(a, _kernels.near_scan(rob, rbound, GEOM.groups, obst, ob, og, thr))
    assert a[1][0].size > 0  # pairs are found (the case exercises the exact scan)


@needs_numba
@pytest.mark.parametrize("N", [1, 61, 366, 1000])
def test_compiled_group_narrowphase_against_brute_force(N):
    rob, rbound, obst, ob = narrow_inputs(N, seed=100 + N, near=True)
    thr = 0.05
    lb, (ps, pr, po, pd) = _kernels.near_groups(rob, rbound, GEOM.groups, obst, ob, _obstacle_groups(N), thr)
    d = np.linalg.norm(rob[:, :, None, :3] - obst[:, None, :, :3], axis=-1) - rob[:, :, None, 3] - obst[:, None, :, 3]
    found = {(int(s), int(r)): (int(o), float(c)) for s, r, o, c in zip(ps, pr, po, pd)}
    expected = 0
    for m in range(rob.shape[0]):
        assert lb[m] <= d[m].min() + 1e-12
        if d[m].min() < thr:
            assert lb[m] == pytest.approx(d[m].min(), abs=1e-12)
        for r in np.flatnonzero(d[m].min(axis=1) < thr):
            expected += 1
            o, c = found[(m, int(r))]
            assert c == pytest.approx(d[m, r].min(), abs=1e-12)
            assert o == int(np.flatnonzero(d[m, r] == d[m, r].min())[0])  # ties: the lowest index
    assert len(found) == expected > 0


@needs_numba
@pytest.mark.parametrize("copies", [0, 1, 3, 6])
def test_path_evaluation_backends_agree_for_many_obstacles(copies):
    # ghost copies shifted around the arm (a union forecast, like the library's k = 3) plus a terminal
    # hold: N = 0, 122 (the scan form), 366 and 732 (the group form, above SCAN_ALL_MAX)
    from hybrid_planner.forecast import with_terminal_hold
    from hybrid_planner.refinement.crafted import crafted_problem

    rng = np.random.default_rng(copies)
    prob = crafted_problem(1)  # a path that passes close to the ghost
    q = prob.proposal
    ghost = np.concatenate([prob.obstacles, prob.obstacles[-1:]])  # one row after the phase for the hold
    parts = [ghost + np.array([*rng.normal(0, 0.05, 3), 0.0]) for _ in range(max(1, copies))]
    obst = np.concatenate(parts, axis=1)
    obst = with_terminal_hold(obst, 34) if copies else obst[:34, :0]
    a = GEOM.evaluate(q, obst, 1, **NARROWPHASE_KW)
    b = SphereGeometry(ROBOT, SPHERES, "numba").evaluate(q, obst, 1, **NARROWPHASE_KW)
    assert_same_narrowphase(a, b)
    if copies:
        assert a.pair_sample.size > 0
        assert b.min_clearance == pytest.approx(brute_clearances(b.q, b.obstacles).min(), abs=1e-9)


# ============================================================================ sphere FK
@pytest.mark.parametrize("seed", [0, 1])
def test_compiled_sphere_fk_equals_sphere_positions(seed):
    rng = np.random.default_rng(seed)
    q = np.vstack([rng.uniform(LO, HI, (500, 7)), rng.uniform(LO - 1, HI + 1, (100, 7)), ARM_Q])  # outside too
    ref = sphere_positions(ROBOT, SPHERES, q, check_limits=False)
    np.testing.assert_allclose(compiled_sphere_positions(ROBOT, SPHERES, q), ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(compiled_sphere_positions(None, None, q[0]), ref[0], rtol=0, atol=1e-12)
    assert compiled_sphere_positions(None, None, np.zeros((0, 7))).shape == (0, 61, 4)


def test_compiled_sphere_fk_fallback_and_errors(monkeypatch):
    kin = SphereKinematics(ROBOT, SPHERES)
    assert kin.compiled == _kernels.HAVE_NUMBA
    q = np.random.default_rng(3).uniform(LO, HI, (20, 7))
    fast = kin.positions(q)
    monkeypatch.setattr(kin, "compiled", False)  # the documented fallback: sphere_positions itself
    np.testing.assert_array_equal(kin.positions(q), sphere_positions(ROBOT, SPHERES, q, check_limits=False))
    np.testing.assert_allclose(fast, kin.positions(q), rtol=0, atol=1e-12)
    with pytest.raises(ShapeError, match=r"^q: .*\(M, 7\)"):
        kin.positions(np.zeros((3, 6)))
    with pytest.raises(NonFiniteError, match="^q:"):
        kin.positions(np.full(7, np.nan))


# ============================================================================ configuration checker
CHECKER = ConfigurationChecker()


def near_collision_obstacles(q, margin, rng):
    """(M, 61, 4) per configuration: a far-away ghost, with one obstacle sphere placed at ``margin ± 0.2 mm``
    from a random robot sphere (so, unless it overlaps another robot sphere, that pair decides)."""
    rob = sphere_positions(ROBOT, SPHERES, q, check_limits=False)
    M = q.shape[0]
    obst = np.repeat(GHOST[60:61] + np.array([5.0, 0.0, 0.0, 0.0]), M, axis=0)  # far away: not the nearest
    s = rng.integers(0, 61, M)
    u = rng.normal(size=(M, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    gap = margin + rng.choice([-2e-4, 2e-4], M)
    r = 0.03
    obst[:, 7, :3] = rob[np.arange(M), s, :3] + u * (rob[np.arange(M), s, 3] + r + gap)[:, None]
    obst[:, 7, 3] = r
    return obst


@pytest.mark.parametrize("compiled", [True, False])
def test_checker_against_brute_force(compiled, monkeypatch):
    if compiled and not _kernels.HAVE_NUMBA:
        pytest.skip("numba not installed: pip install 'hybrid-planner[fast]'")
    chk = ConfigurationChecker()
    if not compiled:
        monkeypatch.setattr(chk, "compiled", False)
    rng = np.random.default_rng(7)
    q = rng.uniform(LO, HI, (400, 7))
    for obst in (GHOST[40], GHOST[5]):  # one ghost for all configurations
        d = brute_clearances(q, obst).min(axis=(1, 2))
        np.testing.assert_allclose(chk.min_clearance(q, obst), d, rtol=0, atol=1e-12)
        for margin in (0.0, 0.01, 0.1):
            np.testing.assert_array_equal(chk.clear(q, obst, margin), d >= margin)
        assert 0.02 < np.mean(d < 0.01) < 0.98  # both answers occur
    # realistic: the recorded arm against the ghost at the same step (one set per configuration)
    d = brute_clearances(ARM_Q, GHOST).min(axis=(1, 2))
    np.testing.assert_allclose(chk.min_clearance(ARM_Q, GHOST), d, rtol=0, atol=1e-12)
    for margin in (0.01, float(np.median(d))):
        np.testing.assert_array_equal(chk.clear(ARM_Q, GHOST, margin), d >= margin)
    # near collision: one pair 0.2 mm inside or outside the margin decides
    margin = 0.01
    obst = near_collision_obstacles(q, margin, rng)
    d = brute_clearances(q, obst).min(axis=(1, 2))
    decided = np.abs(d - margin) < 2.1e-4  # elsewhere another robot sphere overlaps the placed obstacle
    assert decided.mean() > 0.1 and 0 < np.mean(d[decided] >= margin) < 1
    np.testing.assert_array_equal(chk.clear(q, obst, margin), d >= margin)
    np.testing.assert_allclose(chk.min_clearance(q, obst), d, rtol=0, atol=1e-12)


@needs_numba
def test_checker_grid_and_hierarchy_agree_near_the_margin():
    # one obstacle set, many configurations right around the decision: the distance-grid path (large
    # batches) and the bounding-sphere hierarchy (small batches) both equal brute force
    rng = np.random.default_rng(11)
    for t in (20, 50, 80):
        q = np.clip(ARM_Q[t] + rng.normal(0, 0.08, (600, 7)), LO, HI)
        d = brute_clearances(q, GHOST[t]).min(axis=(1, 2))
        margin = float(np.clip(np.median(d), 0.0, 1.0))
        grid = ConfigurationChecker()
        grid.grid_min_batch = 1
        tree = ConfigurationChecker()
        tree.grid_min_batch = 10 ** 9
        for chk in (grid, tree):
            np.testing.assert_array_equal(chk.clear(q, GHOST[t], margin), d >= margin)
            np.testing.assert_array_equal(chk.clear(q, GHOST[t], 0.01), d >= 0.01)
        assert 0.3 < np.mean(d >= margin) < 0.7


def test_checker_shapes_and_edge_cases():
    q = ARM_Q[:5]
    assert CHECKER.clear(q, np.zeros((0, 4)), 0.01).tolist() == [True] * 5
    assert np.all(np.isinf(CHECKER.min_clearance(q, np.zeros((5, 0, 4)))))
    d1 = CHECKER.min_clearance(q[0], GHOST[0])
    assert isinstance(d1, float) and d1 == pytest.approx(brute_clearances(q[:1], GHOST[0]).min(), abs=1e-12)
    assert isinstance(CHECKER.clear(q[0], GHOST[0], 0.01), bool)
    one = np.array([[0.3, 0.0, 0.5, 0.05]])  # a single obstacle sphere, N = 1
    np.testing.assert_allclose(CHECKER.min_clearance(q, one), brute_clearances(q, one).min(axis=(1, 2)), atol=1e-12)
    # groups of any size give the same answers
    other = ConfigurationChecker(ROBOT, SPHERES, robot_group=1, obstacle_group=7)
    np.testing.assert_allclose(other.min_clearance(ARM_Q, GHOST), CHECKER.min_clearance(ARM_Q, GHOST), atol=1e-12)


def test_checker_input_errors():
    q = ARM_Q[:3]
    with pytest.raises(ShapeError, match=r"^q: .*\(M, 7\)"):
        CHECKER.clear(np.zeros((3, 6)), GHOST[0], 0.01)
    with pytest.raises(OutOfRangeError, match="^q"):
        CHECKER.clear(np.full((1, 7), 3.5), GHOST[0], 0.01)
    assert CHECKER.clear(np.full((1, 7), 3.5), GHOST[0], 0.01, check_limits=False).shape == (1,)
    with pytest.raises(ShapeError, match=r"^obstacles: .*\(N, 4\)"):
        CHECKER.clear(q, np.zeros((61, 3)), 0.01)
    with pytest.raises(ShapeError, match=r"^obstacles: .*M=3"):
        CHECKER.clear(q, GHOST[:2], 0.01)
    with pytest.raises(NonFiniteError, match="^obstacles"):
        CHECKER.min_clearance(q, np.full((2, 4), np.inf))
    bad = GHOST[0].copy()
    bad[3, 3] = -0.01
    with pytest.raises(OutOfRangeError, match=r"^obstacles: radii .*>= 0"):
        CHECKER.clear(q, bad, 0.01)
    with pytest.raises(OutOfRangeError, match=r"^margin_m: must be >= 0"):
        CHECKER.clear(q, GHOST[0], -0.01)
    with pytest.raises(OutOfRangeError, match="^robot_group"):
        ConfigurationChecker(robot_group=0)


@needs_numba
def test_least_clearance_kernel_is_the_numpy_minimum_to_the_bit():
    from hybrid_planner.refinement.geometry import _pairwise

    rng = np.random.default_rng(7)
    for na, nb in ((61, 366), (1, 1), (5, 200)):
        a = np.c_[rng.uniform(-1, 1, (na, 3)), rng.uniform(0.01, 0.1, na)]
        b = np.c_[rng.uniform(-1, 1, (nb, 3)), rng.uniform(0.01, 0.1, nb)]
        assert _kernels.least_clearance(a, b) == float(_pairwise(a, b).min())
    assert _kernels.least_clearance(np.zeros((0, 4)), np.zeros((3, 4))) == np.inf

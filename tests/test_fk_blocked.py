"""The blocked kernels (``kernel="blocked"`` of fast_kinematics and config_check) against independent
references: the vectorised sine/cosine against libm, the sparse placement terms against the dense
products, the blocked sphere FK against ``spheres.sphere_positions`` (the numpy / Pinocchio path) on
batches that do and do not fill the blocks, on the Panda and on a chain with an unaligned revolute
axis and a prismatic joint, and the blocked checker against FK + all pairwise distances and
against the scalar kernel."""

import math

import numpy as np
import pytest
from _sphere_helpers import write_chain_urdf  # tests/_sphere_helpers.py

from hybrid_planner.config_check import ConfigurationChecker, _grid_build, _grid_build_rows
from hybrid_planner.errors import OutOfRangeError, UnknownNameError
from hybrid_planner.refinement import _kernels
from hybrid_planner.robot import RobotModel, load_panda
from hybrid_planner.robot.fast_kinematics import (
    BLOCK_SIZE,
    SphereKinematics,
    _placement_terms,
    _sincos_into,
    compiled_sphere_positions,
)
from hybrid_planner.robot.sphere_kinematics import sphere_positions
from hybrid_planner.robot.spheres import SphereModel, load_sphere_model

pytestmark = pytest.mark.skipif(not _kernels.HAVE_NUMBA,
                                reason="numba not installed: pip install 'hybrid-planner[fast]'")

ROBOT, SPHERES = load_panda(), load_sphere_model("panda")
LO, HI = ROBOT.limits.q_min, ROBOT.limits.q_max
ULP1 = np.spacing(1.0)  # 2.2e-16: sin and cos lie in [-1, 1]


def panda_q(M, seed):
    """(M, 7) rad: half within the limits, half up to 1.5 rad beyond them."""
    rng = np.random.default_rng(seed)
    k = M // 2
    return np.vstack([rng.uniform(LO, HI, (k, 7)), rng.uniform(LO - 1.5, HI + 1.5, (M - k, 7))])


def ghost_and_arm():
    """(102, 61, 4) ghost spheres and (102, 7) arm joints of the first evaluation episode."""
    from hybrid_planner.datasets import load_dataset

    ds = load_dataset("collision_avoidance")
    ep = int(ds.split("eval")[0])
    return ds.ghost_spheres_episode(ep), np.concatenate([ds.phase(ep, k).q for k in range(3)]).astype(float)


GHOST, ARM_Q = ghost_and_arm()


def brute_min(robot, spheres, q, obstacles):
    """(M,) least clearance: FK by sphere_positions, then every robot/obstacle pair."""
    rob = sphere_positions(robot, spheres, q, check_limits=False)
    obst = np.broadcast_to(obstacles, (rob.shape[0],) + np.shape(obstacles)[-2:])
    d = np.linalg.norm(rob[:, :, None, :3] - obst[:, None, :, :3], axis=-1)
    return (d - rob[:, :, None, 3] - obst[:, None, :, 3]).min(axis=(1, 2))


# ============================================================================ sine and cosine
@pytest.mark.parametrize("scale", [4.0, 100.0, 2.0 ** 19])
def test_sincos_equals_libm(scale):
    rng = np.random.default_rng(int(scale))
    x = np.concatenate([rng.uniform(-scale, scale, 200_000),
                        np.arange(-40, 41) * (np.pi / 4),  # the quadrant boundaries and the zeros
                        [0.0, -0.0, 1e-300, -5e-324, 1e-8, np.nextafter(np.pi / 4, 0), 2.8973, -2.8973]])
    s, c = np.empty_like(x), np.empty_like(x)
    _sincos_into(x, s, c)
    ref_s, ref_c = np.array([math.sin(v) for v in x]), np.array([math.cos(v) for v in x])
    assert np.abs(s - ref_s).max() <= ULP1 / 2 and np.abs(c - ref_c).max() <= ULP1 / 2
    small = np.abs(x) < 1e-3  # relative accuracy where the value is tiny
    assert np.all(np.abs(s[small] - ref_s[small]) <= np.spacing(np.abs(ref_s[small])))


def test_sincos_beyond_the_fast_range_takes_libm():
    x = np.array([0.3, 2.0 ** 19 + 1.0, 1e10, -3e15, 1e300, -2.5])  # one large value: the whole call
    s, c = np.empty_like(x), np.empty_like(x)
    _sincos_into(x, s, c)
    np.testing.assert_allclose(s, [math.sin(v) for v in x], rtol=0, atol=ULP1 / 2)
    np.testing.assert_allclose(c, [math.cos(v) for v in x], rtol=0, atol=ULP1 / 2)


# ============================================================================ placement terms
def test_placement_terms_reproduce_the_dense_placements():
    rng = np.random.default_rng(4)
    nj = 6
    rot = rng.normal(size=(nj, 3, 3))
    rot[rng.random((nj, 3, 3)) < 0.4] = 0.0  # exact zeros: left out
    rot[0] = np.eye(3)
    rot[1] = 0.0
    trans = rng.normal(size=(nj, 3))
    trans[rng.random((nj, 3)) < 0.5] = 0.0
    rows, coefs, nterms = _placement_terms(rot, trans)
    P = rng.normal(size=(nj, 12))  # a parent frame per joint: rotation rows 0-8, origin 9-11
    for j in range(nj):
        got = np.array([sum(P[j, rows[j, e, t]] * coefs[j, e, t] for t in range(nterms[j, e])) for e in range(12)])
        Rp, pp = P[j, :9].reshape(3, 3), P[j, 9:]
        np.testing.assert_allclose(got[:9].reshape(3, 3), Rp @ rot[j], rtol=0, atol=1e-14)
        np.testing.assert_allclose(got[9:], pp + Rp @ trans[j], rtol=0, atol=1e-14)
        assert nterms[j, :9].sum() == 3 * np.count_nonzero(rot[j])
        assert nterms[j, 9:].sum() == 3 + 3 * np.count_nonzero(trans[j])


# ============================================================================ blocked sphere FK
@pytest.mark.parametrize("M", [1, BLOCK_SIZE - 1, BLOCK_SIZE, BLOCK_SIZE + 1, 1000])
def test_blocked_fk_equals_sphere_positions(M):
    q = panda_q(M, seed=M)
    ref = sphere_positions(ROBOT, SPHERES, q, check_limits=False)
    kin = SphereKinematics(ROBOT, SPHERES)
    assert kin.kernel == "blocked" and kin.compiled
    got = kin.positions(q)
    assert got.shape == (M, 61, 4)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(compiled_sphere_positions(ROBOT, SPHERES, q), ref, rtol=0, atol=1e-12)
    scalar = SphereKinematics(ROBOT, SPHERES, kernel="scalar").positions(q)
    np.testing.assert_allclose(got, scalar, rtol=0, atol=1e-14)  # the same sums: only sin / cos differ


@pytest.mark.parametrize("block", [1, 7, 256])
def test_blocked_fk_any_block_size(block):
    q = panda_q(300, seed=block)
    kin = SphereKinematics(ROBOT, SPHERES)
    kin.block_size = block
    np.testing.assert_allclose(kin.positions(q), sphere_positions(ROBOT, SPHERES, q, check_limits=False),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(kin.positions(q[5]), sphere_positions(ROBOT, SPHERES, q[5:6], check_limits=False)[0],
                               rtol=0, atol=1e-12)


def test_blocked_fk_huge_angles():
    q = panda_q(70, seed=9)
    q[3, 2] = 1e7  # beyond the vectorised sine's range: that block takes libm
    q[40, 0] = -3e6
    np.testing.assert_allclose(compiled_sphere_positions(ROBOT, SPHERES, q),
                               sphere_positions(ROBOT, SPHERES, q, check_limits=False), rtol=0, atol=1e-12)


def test_blocked_fk_edge_cases():
    kin = SphereKinematics(ROBOT, SPHERES)
    assert kin.positions(np.zeros((0, 7))).shape == (0, 61, 4)
    with pytest.raises(UnknownNameError, match="^kernel: .*'blocked'"):
        SphereKinematics(ROBOT, SPHERES, kernel="simd")
    kin.block_size = 0
    with pytest.raises(OutOfRangeError, match="^block_size"):
        kin.positions(np.zeros((2, 7)))


@pytest.fixture(scope="module")
def small_arm(tmp_path_factory):
    """A 3-joint chain (revolute z; revolute about an unaligned axis after a rotated placement;
    prismatic) with hand-placed spheres on every link."""
    d = tmp_path_factory.mktemp("chain")
    path = write_chain_urdf(d, "chain", """\
        <link name="base"><collision><geometry><sphere radius="0.05"/></geometry></collision></link>
        <link name="arm"><collision><geometry><box size="0.2 0.05 0.05"/></geometry></collision></link>
        <link name="tip"><collision><geometry><sphere radius="0.03"/></geometry></collision></link>
        <link name="slider"><collision><geometry><box size="0.04 0.05 0.12"/></geometry></collision></link>
        """)
    robot = RobotModel(str(path), str(d), ee_frame="slider")
    rng = np.random.default_rng(0)
    links = ("base",) * 2 + ("arm",) * 5 + ("tip",) * 3 + ("slider",) * 4
    spheres = SphereModel(links, rng.uniform(-0.1, 0.1, (len(links), 3)), rng.uniform(0.01, 0.05, len(links)), "chain")
    return robot, spheres


def test_blocked_fk_other_chain(small_arm):
    robot, spheres = small_arm
    kin = SphereKinematics(robot, spheres)
    assert kin.compiled and not kin.zaxis[2] and kin.kind[3] == 1  # the Rodrigues and prismatic branches run
    rng = np.random.default_rng(1)
    for M in (1, BLOCK_SIZE + 1, 500):
        q = rng.uniform(-4, 4, (M, 3)) * [1.0, 1.0, 0.1]
        ref = sphere_positions(robot, spheres, q, check_limits=False)
        np.testing.assert_allclose(kin.positions(q), ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(SphereKinematics(robot, spheres, kernel="scalar").positions(q), ref,
                                   rtol=0, atol=1e-12)


# ============================================================================ blocked checker
def test_blocked_grid_build_equals_the_original():
    rng = np.random.default_rng(2)
    for ob in (GHOST[10], GHOST[70], np.column_stack([rng.uniform(-1, 1, (30, 3)), rng.uniform(0, 0.1, 30)])):
        for h, cap in ((0.04, 0.155), (0.05, 0.25), (0.03, 0.1)):
            D0, lo0 = _grid_build(ob, h, cap)
            D1, lo1 = _grid_build_rows(ob, h, cap)
            np.testing.assert_array_equal(D1, D0)
            np.testing.assert_array_equal(lo1, lo0)


@pytest.mark.parametrize("M", [BLOCK_SIZE + 1, 1000])
def test_blocked_checker_equals_brute_force_and_scalar(M):
    # M >= grid_min_batch: the grid path; near the decision (margin = the median clearance) and not
    rng = np.random.default_rng(M)
    blocked, scalar = ConfigurationChecker(), ConfigurationChecker(kernel="scalar")
    assert blocked.kernel == "blocked"
    for t in (20, 60):
        near = np.clip(ARM_Q[t] + rng.normal(0, 0.1, (M // 2, 7)), LO, HI)  # about the recorded arm
        q = np.vstack([near, rng.uniform(LO, HI, (M - M // 2, 7))])
        d = brute_min(ROBOT, SPHERES, q, GHOST[t])
        mid = float(np.clip(np.sort(d)[M // 2 - 1:M // 2 + 1].mean(), 0.0, 1.0))  # between two clearances
        for margin in (0.0, 0.01, mid):
            for chk in (blocked, scalar):
                for min_batch in (1, 10 ** 9):  # the grid path and the bounding-sphere hierarchy
                    chk.grid_min_batch = min_batch
                    np.testing.assert_array_equal(chk.clear(q, GHOST[t], margin), d >= margin)
        assert 0.2 < np.mean(d >= mid) < 0.8
        np.testing.assert_allclose(blocked.min_clearance(q, GHOST[t]), d, rtol=0, atol=1e-12)


@pytest.mark.parametrize("block", [1, 7])
def test_blocked_checker_any_block_size(block):
    rng = np.random.default_rng(block)
    q = rng.uniform(LO, HI, (300, 7))
    chk = ConfigurationChecker()
    chk.kinematics.block_size = block
    d = brute_min(ROBOT, SPHERES, q, GHOST[40])
    np.testing.assert_array_equal(chk.clear(q, GHOST[40], 0.01), d >= 0.01)
    np.testing.assert_allclose(chk.min_clearance(q, GHOST[40]), d, rtol=0, atol=1e-12)
    per = GHOST[rng.integers(0, GHOST.shape[0], 300)]  # one obstacle set per configuration
    d = brute_min(ROBOT, SPHERES, q, per)
    np.testing.assert_array_equal(chk.clear(q, per, 0.01), d >= 0.01)
    np.testing.assert_allclose(chk.min_clearance(q, per), d, rtol=0, atol=1e-12)


def test_blocked_checker_other_chain(small_arm):
    robot, spheres = small_arm
    chk = ConfigurationChecker(robot, spheres, robot_group=2)
    rng = np.random.default_rng(3)
    q = rng.uniform(-3, 3, (700, 3)) * [1.0, 1.0, 0.03]
    ob = np.column_stack([rng.uniform([-0.45, -0.45, 0.15], [0.45, 0.45, 0.5], (15, 3)), rng.uniform(0.01, 0.04, 15)])
    d = brute_min(robot, spheres, q, ob)
    assert 0.05 < np.mean(d >= 0.01) < 0.95
    np.testing.assert_array_equal(chk.clear(q, ob, 0.01, check_limits=False), d >= 0.01)
    np.testing.assert_allclose(chk.min_clearance(q, ob, check_limits=False), d, rtol=0, atol=1e-12)


def test_blocked_checker_kernel_names():
    with pytest.raises(UnknownNameError, match="^kernel: .*'scalar'"):
        ConfigurationChecker(kernel="gpu")
    assert ConfigurationChecker(kernel="scalar").kinematics.kernel == "scalar"


def _kd_order_reference(centres, group):
    """The original recursion of ``config_check._kd_order`` (the compiled loop must give its order)."""
    out = []

    def split(idx):
        n = idx.size
        if n <= group:
            out.extend(idx.tolist())
            return
        unit = group * group if n > group * group else group
        left = min(max(unit, int(round(n / 2 / unit)) * unit), n - 1)
        axis = int(np.argmax(np.ptp(centres[idx], axis=0)))
        srt = idx[np.argsort(centres[idx, axis], kind="stable")]
        split(srt[:left])
        split(srt[left:])

    split(np.arange(centres.shape[0]))
    return np.array(out, dtype=np.int64)


def test_kd_order_equals_the_recursion():
    from hybrid_planner.config_check import _kd_order

    rng = np.random.default_rng(5)
    cases = [GHOST[0, :, :3], GHOST[90, :, :3], rng.normal(size=(1, 3)), rng.normal(size=(17, 3)),
             np.round(rng.normal(size=(366, 3)), 1)]  # many ties: the stable sort decides
    for c in cases:
        for group in (1, 3, 4, 7):
            np.testing.assert_array_equal(_kd_order(c, group), _kd_order_reference(c, group))

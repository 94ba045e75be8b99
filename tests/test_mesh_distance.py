"""Exact link-mesh distances (coal): known answers on a one-cube robot, the Panda against its
mirrored / rotated ghost, and consistency with the sphere proxy."""

import textwrap

import numpy as np
import pytest

from hybrid_planner.robot.collision import min_clearance, spheres_collide
from hybrid_planner.errors import InputError, OutOfRangeError, ShapeError, UnknownNameError
from hybrid_planner.robot.mesh_distance import (
    MeshDistanceChecker,
    apply_placement,
    apply_placement_spheres,
    placement_matrix,
)
from hybrid_planner.robot import HOME_Q, RobotModel, load_panda
from hybrid_planner.robot.meshes import link_collision_meshes
from hybrid_planner.robot.spheres import load_sphere_model
from hybrid_planner.robot.sphere_kinematics import sphere_positions

H = 0.05  # half side of the cube, m
_CUBE_OBJ = "\n".join(
    [f"v {x} {y} {z}" for x in (-H, H) for y in (-H, H) for z in (-H, H)]
    + ["f 1 3 4 2", "f 5 6 8 7", "f 1 2 6 5", "f 3 7 8 4", "f 1 5 7 3", "f 2 4 8 6"]
)


@pytest.fixture(scope="module")
def cube_robot(tmp_path_factory):
    """One revolute joint about z at the origin carrying a 0.1 m cube centred at (0.3, 0, 0)."""
    d = tmp_path_factory.mktemp("cube")
    (d / "cube.obj").write_text(_CUBE_OBJ + "\n")
    (d / "cube.urdf").write_text(textwrap.dedent("""\
        <?xml version="1.0"?>
        <robot name="cube">
          <link name="base"/>
          <link name="cube"><collision><origin xyz="0.3 0 0"/><geometry><mesh filename="cube.obj"/></geometry></collision></link>
          <joint name="j1" type="revolute"><parent link="base"/><child link="cube"/><origin xyz="0 0 0"/>
            <axis xyz="0 0 1"/><limit lower="-3.2" upper="3.2" effort="1" velocity="1"/></joint>
        </robot>
        """))
    return RobotModel(str(d / "cube.urdf"), str(d), ee_frame="cube")


@pytest.fixture(scope="module")
def panda():
    return load_panda()


@pytest.fixture(scope="module")
def mirror(panda):
    return MeshDistanceChecker(panda, placement="mirror_x")


def box_distance(lo_a, hi_a, lo_b, hi_b):
    """Distance between two disjoint axis-aligned boxes."""
    gap = np.maximum(0.0, np.maximum(np.asarray(lo_b) - hi_a, np.asarray(lo_a) - hi_b))
    return float(np.linalg.norm(gap))


# ------------------------------------------------------------------ placement maps
def test_apply_placement_values():
    p = np.array([[0.2, 0.3, 0.4], [1.0, -1.0, 0.0]])
    np.testing.assert_allclose(apply_placement(p, "mirror_x"), [[0.8, 0.3, 0.4], [0.0, -1.0, 0.0]])
    np.testing.assert_allclose(apply_placement(p, "rotate_180"), [[0.8, -0.3, 0.4], [0.0, 1.0, 0.0]])
    np.testing.assert_allclose(apply_placement(p, "mirror_x", x_offset=2.0)[0], [1.8, 0.3, 0.4])
    M = np.eye(4)
    M[:3, 3] = [1.0, 2.0, 3.0]
    np.testing.assert_allclose(apply_placement(p, M), p + [1.0, 2.0, 3.0])
    s = np.array([[[0.2, 0.3, 0.4, 0.07]]])
    np.testing.assert_allclose(apply_placement_spheres(s, "rotate_180"), [[[0.8, -0.3, 0.4, 0.07]]])
    assert np.linalg.det(placement_matrix("mirror_x")[:3, :3]) == pytest.approx(-1.0)
    assert np.linalg.det(placement_matrix("rotate_180")[:3, :3]) == pytest.approx(1.0)


def test_placement_errors(panda):
    with pytest.raises(UnknownNameError, match="mirror_x"):
        apply_placement(np.zeros(3), "mirror_y")
    with pytest.raises(UnknownNameError, match="rotate_180"):
        MeshDistanceChecker(panda, placement="flip")
    with pytest.raises(OutOfRangeError):
        placement_matrix(np.diag([2.0, 1.0, 1.0, 1.0]))  # not orthogonal
    with pytest.raises(UnknownNameError):
        placement_matrix(np.eye(3))
    with pytest.raises(ShapeError):
        apply_placement(np.zeros((2, 2)), "mirror_x")
    with pytest.raises(UnknownNameError):
        MeshDistanceChecker(panda, geometry="voxels")


# ------------------------------------------------------------------ known answers on cubes
@pytest.mark.parametrize("geometry", ["convex", "mesh"])
def test_cube_known_distances(cube_robot, geometry):
    mx = MeshDistanceChecker(cube_robot, placement="mirror_x", geometry=geometry, check_limits=False)
    rz = MeshDistanceChecker(cube_robot, placement="rotate_180", geometry=geometry, check_limits=False)
    # q = 0: cube A at x in [0.25, 0.35]; ghost at x in [0.65, 0.75]
    r = mx.distance_to_robot([0.0], [0.0])
    assert r.distance == pytest.approx(0.3, abs=1e-9)
    assert not r.collides and (r.link_a, r.link_b) == ("cube", "cube")
    assert r.point_a[0] == pytest.approx(0.35) and r.point_b[0] == pytest.approx(0.65)
    # A turned to +y; ghost at q = 0
    r = mx.distance_to_robot([np.pi / 2], [0.0])
    assert r.distance == pytest.approx(box_distance([-H, 0.25, -H], [H, 0.35, H], [0.65, -H, -H], [0.75, H, H]), abs=1e-9)
    # ghost recorded at +y: the mirror keeps +y, the rotation sends it to -y
    a_lo, a_hi = [-H, 0.25, -H], [H, 0.35, H]
    d_m = mx.distance_to_robot([np.pi / 2], [np.pi / 2]).distance
    d_r = rz.distance_to_robot([np.pi / 2], [np.pi / 2]).distance
    assert d_m == pytest.approx(box_distance(a_lo, a_hi, [1 - H, 0.25, -H], [1 + H, 0.35, H]), abs=1e-9)
    assert d_r == pytest.approx(box_distance(a_lo, a_hi, [1 - H, -0.35, -H], [1 + H, -0.25, H]), abs=1e-9)
    # static obstacles
    b = mx.distance_to_box([0.0], center=[0.3, 0.0, 0.3], half_extents=[0.2, 0.2, 0.05])
    assert b.distance == pytest.approx(0.3 - 0.05 - H, abs=1e-9) and b.link_b == "box"
    s = mx.distance_to_spheres([0.0], [[0.3, 0.0, -0.5, 0.1], [0.6, 0.0, 0.0, 0.05]])
    assert s.distance == pytest.approx(0.6 - 0.35 - 0.05, abs=1e-6) and s.link_b == "sphere[1]"


def test_cube_penetration(cube_robot):
    # x_offset 0.6: the ghost cube sits exactly on cube A -> penetration depth 0.1 (convex), contact (mesh)
    cv = MeshDistanceChecker(cube_robot, placement="mirror_x", x_offset=0.6, check_limits=False)
    r = cv.distance_to_robot([0.0], [0.0])
    assert r.collides and r.distance == pytest.approx(-2 * H, abs=1e-6)
    ms = MeshDistanceChecker(cube_robot, placement="mirror_x", x_offset=0.65, geometry="mesh", check_limits=False)
    r = ms.distance_to_robot([0.0], [0.0])
    assert r.collides and r.distance <= 1e-9
    # a small sphere entirely inside the cube: a collision for the convex geometry
    assert cv.distance_to_spheres([0.0], [[0.3, 0.0, 0.0, 0.01]]).collides


def test_generic_matrix_equals_named(cube_robot):
    named = MeshDistanceChecker(cube_robot, placement="mirror_x", check_limits=False)
    generic = MeshDistanceChecker(cube_robot, placement=placement_matrix("mirror_x"), check_limits=False)
    for qa, qb in [(0.3, -0.4), (1.0, 2.0), (-2.0, 0.5)]:
        assert generic.distance_to_robot([qa], [qb]).distance == pytest.approx(named.distance_to_robot([qa], [qb]).distance, abs=1e-12)


# ------------------------------------------------------------------ the Panda
def random_q(robot, n, seed):
    rng = np.random.default_rng(seed)
    return robot.limits.q_min + rng.random((n, 7)) * (robot.limits.q_max - robot.limits.q_min)


def _manual_ghost_distance(panda, q_a, q_b, placement):
    """Independent reference: hulls built directly from world vertices, the ghost's mapped by hand."""
    import coal

    meshes = link_collision_meshes(panda)

    def hull(points):
        bvh = coal.BVHModelOBBRSS()
        bvh.beginModel(0, len(points))
        bvh.addVertices(np.ascontiguousarray(points))
        bvh.endModel()
        bvh.buildConvexHull(True, "Qt")
        return bvh.convex

    def mapped(p):
        if placement == "mirror_x":
            return np.stack([1.0 - p[:, 0], p[:, 1], p[:, 2]], axis=1)
        return np.stack([1.0 - p[:, 0], -p[:, 1], p[:, 2]], axis=1)

    I = coal.Transform3s()
    best = np.inf
    A = [hull(panda.points_world(q_a, l, m.vertices)) for l, m in meshes.items()]
    B = [hull(mapped(panda.points_world(q_b, l, m.vertices))) for l, m in meshes.items()]
    req = coal.DistanceRequest()
    for a in A:
        for b in B:
            best = min(best, coal.distance(a, I, b, I, req, coal.DistanceResult()))
    return best


@pytest.mark.parametrize("placement", ["mirror_x", "rotate_180"])
def test_placement_against_manual_mapping(panda, placement):
    checker = MeshDistanceChecker(panda, placement=placement)
    q_a, q_b = random_q(panda, 2, seed=4)
    got = checker.distance_to_robot(q_a, q_b).distance
    assert got == pytest.approx(_manual_ghost_distance(panda, q_a, q_b, placement), abs=1e-6)


@pytest.mark.parametrize("placement", ["mirror_x", "rotate_180"])
def test_ghost_transforms_are_rigid_and_map_vertices(panda, placement):
    """coal gets proper rotations; transform x (reflected) vertices == apply_placement(world vertices)."""
    checker = MeshDistanceChecker(panda, placement=placement)
    assert checker.reflected == (placement == "mirror_x")
    q = random_q(panda, 3, seed=8)
    T = checker.ghost_link_transforms(q)
    assert T.shape == (3, len(checker.links_b.names), 4, 4)
    np.testing.assert_allclose(np.linalg.det(T[..., :3, :3]), 1.0, atol=1e-12)
    meshes = link_collision_meshes(panda)
    S = np.diag([-1.0, 1.0, 1.0]) if checker.reflected else np.eye(3)
    for k, link in enumerate(checker.links_b.names):
        V = np.asarray(meshes[link].vertices)
        placed = np.einsum("tij,vj->tvi", T[:, k, :3, :3], V @ S.T) + T[:, k, None, :3, 3]
        by_hand = panda.points_world(q, link, V)
        by_hand = np.stack([1.0 - by_hand[..., 0], by_hand[..., 1] if placement == "mirror_x" else -by_hand[..., 1],
                            by_hand[..., 2]], axis=-1)
        np.testing.assert_allclose(placed, by_hand, atol=1e-12)


def test_mirror_symmetry(mirror, panda):
    """The placements are involutive isometries: d(q_a, q_b) = d(q_b, q_a)."""
    for q_a, q_b in random_q(panda, 6, seed=5).reshape(3, 2, 7):
        assert mirror.distance_to_robot(q_a, q_b).distance == pytest.approx(mirror.distance_to_robot(q_b, q_a).distance, abs=1e-7)


def test_sphere_proxy_is_conservative(panda, mirror):
    spheres = load_sphere_model()
    rz = MeshDistanceChecker(panda, placement="rotate_180")
    Q = random_q(panda, 8, seed=6)
    for checker, name in [(mirror, "mirror_x"), (rz, "rotate_180")]:
        for q_a, q_b in zip(Q, Q[::-1]):
            d_mesh = checker.distance_to_robot(q_a, q_b).distance
            sa = sphere_positions(panda, spheres, q_a)
            sb = apply_placement_spheres(sphere_positions(panda, spheres, q_b), name)
            d_sph = min_clearance(sa, sb)
            assert d_sph <= max(d_mesh, 0.0) + 0.010  # spheres cover the meshes (5 mm each)
            if d_mesh > 0.0:
                assert d_sph >= d_mesh - 0.10  # and are not absurdly loose


def test_far_apart_home(panda, mirror):
    r = mirror.distance_to_robot(HOME_Q, HOME_Q)
    assert r.distance > 0.1 and not r.collides
    spheres = load_sphere_model()
    sa = sphere_positions(panda, spheres, HOME_Q)
    d_sph = min_clearance(sa, apply_placement_spheres(sa, "mirror_x"))
    assert r.distance - 0.06 <= d_sph <= r.distance + 0.01
    # the closest points are the reported distance apart
    assert np.linalg.norm(r.point_b - r.point_a) == pytest.approx(r.distance, abs=1e-6)


def test_contact_reported_by_both(panda, mirror):
    q = HOME_Q.copy()
    q[1], q[3] = 1.2, -0.6  # lean forward towards +x: the mirrored twin leans towards -x
    r = mirror.distance_to_robot(q, q)
    assert r.collides and r.distance <= 0.0
    spheres = load_sphere_model()
    sa = sphere_positions(panda, spheres, q)
    assert spheres_collide(sa, apply_placement_spheres(sa, "mirror_x"))


def test_phase_distances(panda, mirror):
    q_far = HOME_Q.copy()
    q_near = HOME_Q.copy()
    q_near[1], q_near[3] = 1.2, -0.6
    Q = np.linspace(q_far, q_near, 6)
    d = mirror.phase_min_distances(Q, Q)
    assert d.shape == (6,)
    for t in (0, 3, 5):
        assert d[t] == pytest.approx(mirror.distance_to_robot(Q[t], Q[t]).distance, abs=1e-12)
    hit, first = mirror.phase_collides(Q, Q)
    assert hit and first == int(np.argmax(d <= 0.0))
    assert mirror.phase_collides(Q[:1], Q[:1]) == (False, None)


def test_static_obstacles_panda(panda, mirror):
    bar = mirror.distance_to_box(HOME_Q, center=[0.5, 0.0, 0.1], half_extents=[0.02, 0.3, 0.02])
    assert bar.distance > 0.0
    # brute-force upper bound from vertices, and the closest point lies on the box surface
    meshes = link_collision_meshes(panda)
    V = np.vstack([panda.points_world(HOME_Q, l, m.vertices) for l, m in meshes.items()])
    gap = np.maximum(0.0, np.abs(V - [0.5, 0.0, 0.1]) - [0.02, 0.3, 0.02])
    assert bar.distance <= np.linalg.norm(gap, axis=1).min() + 1e-9
    assert np.all(np.abs(bar.point_b - [0.5, 0.0, 0.1]) <= np.array([0.02, 0.3, 0.02]) + 1e-6)
    ee = panda.frame_transforms(HOME_Q, "panda_hand")[:3, 3]
    s = mirror.distance_to_spheres(HOME_Q, [[*ee, 0.02]])
    assert s.collides  # a sphere at the hand's origin is inside the hand


def test_bad_input(panda, mirror):
    with pytest.raises(ShapeError):
        mirror.distance_to_robot(np.tile(HOME_Q, (2, 1)), HOME_Q)
    with pytest.raises(InputError):
        mirror.distance_to_robot(np.full(7, np.nan), HOME_Q)
    with pytest.raises(ShapeError):
        mirror.phase_min_distances(np.tile(HOME_Q, (3, 1)), np.tile(HOME_Q, (4, 1)))
    with pytest.raises(OutOfRangeError):
        mirror.distance_to_box(HOME_Q, [0, 0, 0], [0.1, -0.1, 0.1])
    with pytest.raises(ShapeError):
        mirror.distance_to_spheres(HOME_Q, np.zeros((2, 3)))
    with pytest.raises(OutOfRangeError):
        mirror.distance_to_spheres(HOME_Q, [[0, 0, 0, 0.0]])
    alone = MeshDistanceChecker(panda, placement=None)
    with pytest.raises(InputError):
        alone.distance_to_robot(HOME_Q, HOME_Q)
    assert alone.distance_to_box(HOME_Q, [2.0, 0.0, 0.5], [0.1, 0.1, 0.1]).distance > 1.0

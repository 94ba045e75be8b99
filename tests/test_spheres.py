"""Collision spheres: coverage of the shipped Panda set, kinematics against independent
references (robot.points_world, PyBullet, finite differences), fitting another URDF, I/O."""

import os

import numpy as np
import pytest
from _sphere_helpers import write_chain_urdf  # tests/_sphere_helpers.py

from hybrid_planner.errors import InputError, NonFiniteError, OutOfRangeError, ShapeError, UnknownNameError
from hybrid_planner.robot import HOME_Q, PANDA_COLLISION_LINKS, RobotModel, load_panda
from hybrid_planner.robot.meshes import link_collision_meshes, sample_surface, winding_numbers
from hybrid_planner.robot.sphere_fit import FitConfig, fit_report, fit_spheres
from hybrid_planner.robot.sphere_kinematics import sphere_jacobians, sphere_point_jacobians, sphere_positions
from hybrid_planner.robot.spheres import (
    PANDA_SPHERE_COUNTS,
    SphereModel,
    load_sphere_model,
    outside_distances,
)

TOL_OUTSIDE = 0.005  # m: every surface point within 5 mm of its link's spheres


@pytest.fixture(scope="module")
def robot():
    return load_panda()


@pytest.fixture(scope="module")
def spheres():
    return load_sphere_model("panda")


@pytest.fixture(scope="module")
def meshes(robot):
    return link_collision_meshes(robot)


def random_q(robot, n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = robot.limits.q_min, robot.limits.q_max
    return lo + rng.random((n, robot.nq)) * (hi - lo)


# ------------------------------------------------------------------ the shipped set
def test_counts(spheres):
    assert spheres.n_spheres == 61
    assert spheres.counts() == PANDA_SPHERE_COUNTS
    assert sum(PANDA_SPHERE_COUNTS.values()) == 61
    assert set(spheres.link_names) == set(PANDA_COLLISION_LINKS)
    assert np.all(spheres.radii > 0)


@pytest.mark.parametrize("link", PANDA_COLLISION_LINKS)
def test_every_vertex_and_surface_sample_covered(link, spheres, meshes):
    mesh = meshes[link]
    idx = spheres.indices_of(link)
    c, r = spheres.centers_link[idx], spheres.radii[idx]
    V = np.asarray(mesh.vertices)
    S = sample_surface(mesh, 20000, seed=1234)  # a fresh sample, not the fit's
    # independent of outside_distances: brute force with explicit loops over spheres
    def outside(P):
        d = np.full(len(P), np.inf)
        for ck, rk in zip(c, r):
            d = np.minimum(d, np.sqrt(((P - ck) ** 2).sum(axis=1)) - rk)
        return d
    assert outside(V).max() <= TOL_OUTSIDE, f"{link}: a vertex lies {1e3 * outside(V).max():.2f} mm outside"
    assert outside(S).max() <= TOL_OUTSIDE, f"{link}: a surface point lies {1e3 * outside(S).max():.2f} mm outside"


def test_meshes_in_link_frames_match_pinocchio_placements(robot, meshes):
    """The meshes used for fitting sit where coal/Pinocchio put the collision geometry."""
    import pinocchio as pin

    q = random_q(robot, 1, seed=3)[0]
    pin.forwardKinematics(robot.model, robot.data, q)
    pin.updateGeometryPlacements(robot.model, robot.data, robot.collision_model, robot.collision_data)
    for k, go in enumerate(robot.collision_model.geometryObjects):
        link = robot.model.frames[go.parentFrame].name
        bvh = go.geometry
        V_geom = np.array([bvh.vertex(i) for i in range(min(bvh.num_vertices, 20))])
        oMg = robot.collision_data.oMg[k]
        world = V_geom @ oMg.rotation.T + oMg.translation
        mine = robot.points_world(q, link, np.asarray(meshes[link].vertices))
        d = np.min(np.linalg.norm(world[:, None] - mine[None], axis=-1), axis=1)
        assert d.max() < 1e-6, link


def test_shipped_metadata(spheres):
    md = spheres.metadata
    assert md["urdf"] == "panda.urdf"
    assert md["counts"] == PANDA_SPHERE_COUNTS
    assert set(md["report"]) == set(PANDA_COLLISION_LINKS)
    for link, rep in md["report"].items():
        assert rep["max_outside_samples_m"] <= TOL_OUTSIDE
        assert 1.0 <= rep["volume_ratio"] < 4.0, link


# ------------------------------------------------------------------ kinematics
def test_sphere_positions_equal_points_world(robot, spheres):
    Q = random_q(robot, 34)
    X = sphere_positions(robot, spheres, Q)
    assert X.shape == (34, 61, 4)
    for link in spheres.link_names:
        idx = spheres.indices_of(link)
        ref = robot.points_world(Q, link, spheres.centers_link[idx])
        np.testing.assert_allclose(X[:, idx, :3], ref, atol=1e-12)
        np.testing.assert_array_equal(X[:, idx, 3], np.broadcast_to(spheres.radii[idx], (34, len(idx))))
    one = sphere_positions(robot, spheres, Q[5])
    assert one.shape == (61, 4)
    np.testing.assert_allclose(one, X[5], atol=1e-14)
    np.testing.assert_allclose(sphere_positions(robot, spheres, Q, backend="pinocchio"), X, atol=1e-12)


def test_sphere_positions_match_pybullet(robot, spheres):
    pybullet = pytest.importorskip("pybullet")
    from hybrid_planner.robot import panda_urdf_path

    cid = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(panda_urdf_path(), useFixedBase=True, physicsClientId=cid)
        names = {pybullet.getJointInfo(body, j, physicsClientId=cid)[12].decode(): j
                 for j in range(pybullet.getNumJoints(body, physicsClientId=cid))}
        arm = [j for j in range(pybullet.getNumJoints(body, physicsClientId=cid))
               if pybullet.getJointInfo(body, j, physicsClientId=cid)[1].decode() in robot.joint_names]
        fingers = [j for j in range(pybullet.getNumJoints(body, physicsClientId=cid))
                   if "finger_joint" in pybullet.getJointInfo(body, j, physicsClientId=cid)[1].decode()]
        for q in random_q(robot, 3, seed=7):
            for j, v in zip(arm, q):
                pybullet.resetJointState(body, j, v, physicsClientId=cid)
            for j in fingers:
                pybullet.resetJointState(body, j, 0.04, physicsClientId=cid)
            X = sphere_positions(robot, spheres, q)
            for link in spheres.link_names:
                if link == "panda_link0":  # loadURDF puts the base's URDF frame at the origin
                    pos, orn = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
                else:
                    st = pybullet.getLinkState(body, names[link], computeForwardKinematics=True, physicsClientId=cid)
                    pos, orn = st[4], st[5]  # URDF link frame
                R = np.array(pybullet.getMatrixFromQuaternion(orn)).reshape(3, 3)
                idx = spheres.indices_of(link)
                ref = spheres.centers_link[idx] @ R.T + np.array(pos)
                np.testing.assert_allclose(X[idx, :3], ref, atol=1e-6)
    finally:
        pybullet.disconnect(cid)


def test_sphere_point_jacobians_pick_the_same_rows(robot, spheres):
    # the refinement's row-wise Jacobians equal the full ones at the chosen (configuration, sphere)
    # pairs; the full ones are checked against finite differences below
    Q = random_q(robot, 5, seed=12)
    rng = np.random.default_rng(3)
    sample, sphere = rng.integers(0, 5, 40), rng.integers(0, 61, 40)
    c, J = sphere_point_jacobians(robot, spheres, Q, sample, sphere)
    assert c.shape == (40, 3) and J.shape == (40, 3, 7)
    np.testing.assert_allclose(c, sphere_positions(robot, spheres, Q)[sample, sphere, :3], atol=1e-14)
    np.testing.assert_allclose(J, sphere_jacobians(robot, spheres, Q)[sample, sphere], atol=1e-14)
    with pytest.raises(OutOfRangeError, match="sphere"):
        sphere_point_jacobians(robot, spheres, Q, [0], [61])
    with pytest.raises(OutOfRangeError, match="sample"):
        sphere_point_jacobians(robot, spheres, Q, [5], [0])
    with pytest.raises(ShapeError, match="sample/sphere"):
        sphere_point_jacobians(robot, spheres, Q, [0, 1], [0])


def test_sphere_jacobians_finite_differences(robot, spheres):
    Q = random_q(robot, 3, seed=11)
    Q = np.clip(Q, robot.limits.q_min + 1e-3, robot.limits.q_max - 1e-3)
    J = sphere_jacobians(robot, spheres, Q)
    assert J.shape == (3, 61, 3, 7)
    h = 1e-6
    for t in range(len(Q)):
        fd = np.empty((61, 3, 7))
        for k in range(7):
            dq = np.zeros(7)
            dq[k] = h
            fd[:, :, k] = (sphere_positions(robot, spheres, Q[t] + dq)[:, :3]
                           - sphere_positions(robot, spheres, Q[t] - dq)[:, :3]) / (2 * h)
        np.testing.assert_allclose(J[t], fd, atol=1e-6)
    np.testing.assert_allclose(sphere_jacobians(robot, spheres, Q, backend="pinocchio"), J, atol=1e-12)
    np.testing.assert_allclose(sphere_jacobians(robot, spheres, Q[0]), J[0], atol=1e-14)
    # against the robot's own point Jacobians
    for link in spheres.link_names:
        idx = spheres.indices_of(link)
        np.testing.assert_allclose(J[:, idx], robot.point_jacobians(Q, link, spheres.centers_link[idx]), atol=1e-12)


# ------------------------------------------------------------------ another URDF
_BOX_OBJ = "\n".join(
    [f"v {x} {y} {z}" for x in (-0.1, 0.1) for y in (-0.03, 0.03) for z in (-0.02, 0.02)]
    + ["f 1 3 4 2", "f 5 6 8 7", "f 1 2 6 5", "f 3 7 8 4", "f 1 5 7 3", "f 2 4 8 6"]
)


def make_small_robot(d) -> RobotModel:
    """A 3-joint arm written into folder ``d``: a box mesh (offset, rotated, scaled), cylinder,
    sphere and box primitives; joints revolute z, revolute about an unaligned axis, prismatic."""
    (d / "box.obj").write_text(_BOX_OBJ + "\n")
    path = write_chain_urdf(d, "tiny", """\
        <link name="base"><collision><origin xyz="0 0 0.05"/><geometry><cylinder radius="0.06" length="0.1"/></geometry></collision></link>
        <link name="arm"><collision><origin xyz="0.1 0 0.02" rpy="0.3 0.2 0.5"/>
          <geometry><mesh filename="box.obj" scale="1.5 1.5 1.5"/></geometry></collision></link>
        <link name="tip"><collision><origin xyz="0 0 0.03"/><geometry><sphere radius="0.03"/></geometry></collision></link>
        <link name="slider"><collision><geometry><box size="0.04 0.05 0.12"/></geometry></collision></link>
        """)
    return RobotModel(str(path), str(d), ee_frame="slider")


@pytest.fixture(scope="module")
def small_robot(tmp_path_factory):
    return make_small_robot(tmp_path_factory.mktemp("urdf"))


SMALL_COUNTS = {"base": 3, "arm": 4, "tip": 1, "slider": 2}
FAST = FitConfig(surface_samples=1500, cover_samples=8000, restarts=1, volume_points=6000,
                 eval_samples=5000, volume_samples=50000, max_iter=150)


@pytest.fixture(scope="module")
def small_fit(small_robot):
    return fit_spheres(small_robot, SMALL_COUNTS, seed=0, config=FAST, name="tiny")


def test_fit_other_urdf_covers(small_robot, small_fit):
    assert small_fit.counts() == SMALL_COUNTS
    meshes = link_collision_meshes(small_robot)
    assert set(meshes) == set(SMALL_COUNTS)
    for link, mesh in meshes.items():
        idx = small_fit.indices_of(link)
        P = np.vstack([mesh.vertices, sample_surface(mesh, 10000, seed=99)])
        out = outside_distances(P, small_fit.centers_link[idx], small_fit.radii[idx])
        assert out.max() <= TOL_OUTSIDE, link
    rep = small_fit.metadata["report"]
    assert rep["tip"]["volume_ratio"] == pytest.approx(1.0, abs=0.05)  # one sphere fits a sphere
    for link in SMALL_COUNTS:
        assert rep[link]["volume_ratio"] >= 0.95


def test_fit_other_urdf_box_mesh_is_where_the_urdf_says(small_robot):
    """Independent check of mesh placement and scale: box corners from the URDF by hand."""
    from scipy.spatial.transform import Rotation

    mesh = link_collision_meshes(small_robot)["arm"]
    corners = 1.5 * np.array([[x, y, z] for x in (-0.1, 0.1) for y in (-0.03, 0.03) for z in (-0.02, 0.02)])
    R = Rotation.from_euler("xyz", [0.3, 0.2, 0.5]).as_matrix()  # URDF rpy: fixed-axis x, y, z
    ref = corners @ R.T + [0.1, 0.0, 0.02]
    d = np.min(np.linalg.norm(ref[:, None] - np.asarray(mesh.vertices)[None], axis=-1), axis=1)
    assert d.max() < 1e-9


def test_other_urdf_kinematics(small_robot, small_fit):
    rng = np.random.default_rng(2)
    Q = rng.uniform(-1, 1, (4, 3)) * [2.0, 2.0, 0.1]
    X = sphere_positions(small_robot, small_fit, Q, check_limits=False)
    for link in small_fit.link_names:
        idx = small_fit.indices_of(link)
        ref = small_robot.points_world(Q, link, small_fit.centers_link[idx], check_limits=False)
        np.testing.assert_allclose(X[:, idx, :3], ref, atol=1e-12)
    J = sphere_jacobians(small_robot, small_fit, Q, check_limits=False)
    Jp = sphere_jacobians(small_robot, small_fit, Q, check_limits=False, backend="pinocchio")
    np.testing.assert_allclose(J, Jp, atol=1e-12)
    h = 1e-6
    for k in range(3):
        dq = np.zeros(3)
        dq[k] = h
        fd = (sphere_positions(small_robot, small_fit, Q + dq, check_limits=False)[..., :3]
              - sphere_positions(small_robot, small_fit, Q - dq, check_limits=False)[..., :3]) / (2 * h)
        np.testing.assert_allclose(J[..., k], fd, atol=1e-6)


def test_fit_is_deterministic(small_robot):
    cfg = FitConfig(surface_samples=500, cover_samples=1000, restarts=1, volume_points=2000,
                    eval_samples=500, volume_samples=5000, max_iter=50, objective="sum_r3")
    a = fit_spheres(small_robot, {"arm": 3}, seed=5, config=cfg, report=False)
    b = fit_spheres(small_robot, {"arm": 3}, seed=5, config=cfg, report=False)
    assert a == b
    np.testing.assert_array_equal(a.radii, b.radii)


def _hand_written_kmeans(points, k, rng, iters=30):
    """The Lloyd loop the fitter had before it used scipy's kmeans2 (the reference), from the same
    seeded k-means++ start (the seeding was not changed)."""
    from hybrid_planner.robot.sphere_fit import _kmeans_pp

    centers = _kmeans_pp(points, k, rng)
    for _ in range(iters):
        lab = np.argmin(np.sum((points[:, None] - centers[None]) ** 2, axis=2), axis=1)
        for i in range(k):
            sel = points[lab == i]
            if len(sel):
                centers[i] = sel.mean(axis=0)
    return centers


@pytest.mark.parametrize("link", ["panda_link0", "panda_link5", "panda_hand"])
def test_kmeans2_gives_the_hand_written_centres(link, meshes):
    """scipy's kmeans2 (minit="matrix") from the same seeded k-means++ start: bit for bit the old loop."""
    from hybrid_planner.robot.sphere_fit import _kmeans

    mesh = meshes[link]
    P = np.vstack([mesh.vertices, sample_surface(mesh, 2000, seed=0)])
    P = (P - P.mean(axis=0)) / np.ptp(P, axis=0).max()
    for k, seed in ((2, 0), (5, 1), (18, 2)):
        for iters in (10, 30):
            ref = _hand_written_kmeans(P, k, np.random.default_rng(seed), iters)
            np.testing.assert_array_equal(_kmeans(P, k, np.random.default_rng(seed), iters), ref)


def test_fit_numbers_are_pinned(small_robot):
    """The fitter's numbers for one seed, as the code before the robot/ split (its own k-means loop,
    the ctypes OpenBLAS switch) gave them (rounded here to 1e-12 m). They were bit for bit then; the
    dependencies a fresh install takes today (numpy 2.4.6, scipy 1.17.1, ...; numpy 2.4.5 gives the same) end the fit up to
    1.7 µm elsewhere, so they are pinned to 10 µm — a change of the fitter itself moves them by mm —
    and the same seed must still give the same numbers bit for bit."""
    cfg = FitConfig(surface_samples=800, cover_samples=2000, restarts=2, volume_points=3000,
                    eval_samples=500, volume_samples=5000, max_iter=80)
    m = fit_spheres(small_robot, {"base": 2, "arm": 3, "tip": 1}, seed=3, config=cfg, report=False)
    centres = [[3.6183e-08, 2.1617e-08, 0.024837432843], [-5.6782e-08, 3.991e-09, 0.075648448961],
               [0.193738701761, 0.051209778561, -0.001648696933], [0.105320642916, 0.00290769887, 0.019125741311],
               [0.011104010566, -0.048557255214, 0.040557137161], [-3.602e-09, -3.722e-09, 0.029999991593]]
    radii = [0.065097560584, 0.064917202455, 0.070790791728, 0.075842999002, 0.074988531208, 0.030000009803]
    np.testing.assert_allclose(m.centers_link, centres, rtol=0, atol=1e-5)
    np.testing.assert_allclose(m.radii, radii, rtol=0, atol=1e-5)
    again = fit_spheres(small_robot, {"base": 2, "arm": 3, "tip": 1}, seed=3, config=cfg, report=False)
    np.testing.assert_array_equal(again.centers_link, m.centers_link)
    np.testing.assert_array_equal(again.radii, m.radii)


def test_fit_runs_blas_on_one_thread(monkeypatch):
    """L-BFGS-B's BLAS runs on one thread inside the fit (threadpoolctl), and is restored after."""
    from threadpoolctl import threadpool_info

    from hybrid_planner.robot import sphere_fit

    seen = []

    def spy(*args, **kwargs):
        seen.append([i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"])
        return real(*args, **kwargs)

    import scipy.optimize

    real = scipy.optimize.minimize
    monkeypatch.setattr(scipy.optimize, "minimize", spy)
    before = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    P = np.random.default_rng(0).normal(size=(50, 3))
    cfg = FitConfig(max_iter=5, penalty_rounds=(1e4,))
    sphere_fit._minimise(P, P[:2].copy(), np.ones(2), cfg)
    assert seen and all(n == 1 for s in seen for n in s)
    assert [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"] == before


def test_main_fit_cli(small_robot, tmp_path, capsys):
    from hybrid_planner.robot.sphere_fit import main_fit

    out = tmp_path / "tiny.json"
    model = main_fit(["--urdf", small_robot.urdf_path, "--counts", "arm=3,tip=1", "--out", str(out),
                      "--objective", "sum_r3", "--restarts", "1", "--surface-samples", "500"])
    assert SphereModel.load_json(out) == model
    assert model.counts() == {"arm": 3, "tip": 1}
    assert "| arm | 3 |" in capsys.readouterr().out
    with pytest.raises(InputError):
        main_fit(["--urdf", small_robot.urdf_path, "--counts", "arm:3", "--out", str(out)])


def test_winding_numbers(meshes):
    mesh = meshes["panda_link1"]
    inside = np.asarray(mesh.vertices).mean(axis=0)
    far = inside + [1.0, 0.0, 0.0]
    w = winding_numbers(mesh, np.array([inside, far]))
    assert w[0] == pytest.approx(1.0, abs=1e-6) and w[1] == pytest.approx(0.0, abs=1e-6)


# ------------------------------------------------------------------ I/O and errors
def test_json_round_trip(tmp_path, spheres):
    path = tmp_path / "sub" / "s.json"
    spheres.save_json(path)
    back = SphereModel.load_json(path)
    assert back == spheres
    np.testing.assert_array_equal(back.centers_link, spheres.centers_link)
    assert back.metadata == spheres.metadata
    assert SphereModel.from_dict(spheres.to_dict()) == spheres
    assert not [p for p in os.listdir(path.parent) if p.startswith(".spheres-")]  # no temp file left


def test_model_views(spheres):
    idx = spheres.indices_of("panda_hand")
    assert len(idx) == 18
    assert all(spheres.links[i] == "panda_hand" for i in idx)
    assert spheres.link_names[0] == "panda_link0"
    sub = spheres.subset(["panda_leftfinger", "panda_rightfinger"])
    assert sub.n_spheres == 4
    assert hash(spheres) == hash(load_sphere_model())
    with pytest.raises(UnknownNameError):
        spheres.indices_of("panda_link99")


def test_load_unknown_name():
    with pytest.raises(UnknownNameError, match="panda"):
        load_sphere_model("ur5")


@pytest.mark.parametrize("kwargs, err", [
    (dict(links=("a", "b"), centers_link=np.zeros((3, 3)), radii=[0.1, 0.1]), ShapeError),
    (dict(links=("a",), centers_link=[[0, 0, np.nan]], radii=[0.1]), NonFiniteError),
    (dict(links=("a",), centers_link=[[0, 0, 0]], radii=[0.0]), OutOfRangeError),
    (dict(links=("a",), centers_link=[[0, 0, 0]], radii=[0.1, 0.2]), ShapeError),
    (dict(links=(), centers_link=np.zeros((0, 3)), radii=[]), ShapeError),
    (dict(links="ab", centers_link=np.zeros((2, 3)), radii=[0.1, 0.1]), InputError),
])
def test_sphere_model_validation(kwargs, err):
    with pytest.raises(err):
        SphereModel(**kwargs)


def test_kinematics_bad_input(robot, spheres):
    with pytest.raises(ShapeError):
        sphere_positions(robot, spheres, np.zeros(6))
    with pytest.raises(ShapeError):
        sphere_positions(robot, spheres, np.zeros((2, 3, 7)))
    q = HOME_Q.copy()
    q[2] = np.nan
    with pytest.raises(NonFiniteError):
        sphere_positions(robot, spheres, q)
    q = HOME_Q.copy()
    q[3] = 1.0  # joint 4 must be negative
    with pytest.raises(OutOfRangeError):
        sphere_jacobians(robot, spheres, q)
    other = SphereModel(("no_such_link",), [[0, 0, 0]], [0.1])
    with pytest.raises(UnknownNameError):
        sphere_positions(robot, other, HOME_Q)
    with pytest.raises(UnknownNameError):
        sphere_positions(robot, spheres, HOME_Q, backend="cuda")
    with pytest.raises(InputError):
        sphere_positions(robot, spheres.to_dict(), HOME_Q)


def test_fit_bad_input(small_robot):
    with pytest.raises(UnknownNameError, match="arm"):
        fit_spheres(small_robot, {"nope": 2}, config=FAST)
    with pytest.raises(OutOfRangeError):
        fit_spheres(small_robot, {"arm": 0}, config=FAST)
    with pytest.raises(InputError):
        fit_spheres(small_robot, {}, config=FAST)
    with pytest.raises(UnknownNameError):
        FitConfig(objective="fast")
    with pytest.raises(OutOfRangeError):
        FitConfig(surface_samples=0)


def test_fit_report_on_shipped(robot, spheres):
    rep = fit_report(robot, spheres.subset(["panda_leftfinger"]),
                     config=FitConfig(eval_samples=2000, volume_samples=20000))
    assert set(rep) == {"panda_leftfinger"}
    r = rep["panda_leftfinger"]
    assert r["volume_source"] == "mesh" and r["max_outside_vertices_m"] <= TOL_OUTSIDE
    assert r["volume_ratio"] > 1.0

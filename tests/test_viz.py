"""hybrid_planner.viz: episode views, the Meshcat scene, the offline page, the live viewer, the CLI.

Browser rendering is tested in test_viz_browser.py.
"""

from __future__ import annotations

import base64
import json
import re
import socket
import urllib.request

import numpy as np
import pinocchio as pin
import pytest

pytest.importorskip("meshcat")
umsgpack = pytest.importorskip("umsgpack")

from hybrid_planner.cli import main as cli_main  # noqa: E402
from hybrid_planner.errors import InputError, OutOfRangeError, QuaternionError, ShapeError, UnknownNameError  # noqa: E402
from hybrid_planner.robot.limits import STEPS_PER_PHASE  # noqa: E402
from hybrid_planner.robot.mesh_distance import apply_placement_spheres  # noqa: E402
from hybrid_planner.robot import HOME_Q, load_panda  # noqa: E402
from hybrid_planner.robot.spheres import load_sphere_model  # noqa: E402
from hybrid_planner.robot.sphere_kinematics import sphere_positions  # noqa: E402
from hybrid_planner.viz import COLORS, EpisodeView, PathSegment, SceneOptions, build_scene, demo_episode, ee_points  # noqa: E402
from hybrid_planner.viz.html import page_html, write_html  # noqa: E402
from hybrid_planner.viz.meshes import robot_meshes  # noqa: E402

T34 = STEPS_PER_PHASE


@pytest.fixture(scope="module")
def robot():
    return load_panda()


@pytest.fixture(scope="module")
def demo():
    return demo_episode()


@pytest.fixture(scope="module")
def demo_scene(demo):
    return build_scene(demo)


def _f32(ext) -> np.ndarray:
    return np.frombuffer(ext.data, dtype="<f4")


def _clip(scene, path):
    cmd = scene.commands[-1]
    assert cmd["type"] == "set_animation"
    for a in cmd["animations"]:
        if a["path"] == path:
            return {t["name"]: t for t in a["clip"]["tracks"]}
    raise KeyError(path)


def _bool_at(track, T):
    """Expand a discrete boolean track to per-step values."""
    times, vals = _f32(track["times"]), track["values"]
    return np.array([vals[np.searchsorted(times, t, side="right") - 1] for t in range(T)])


# ============================================================================ meshes
@pytest.mark.parametrize("kind", ["collision", "visual"])
def test_link_meshes_sit_where_pinocchio_puts_the_geometry(robot, kind):
    """T_world_link @ T_link_mesh equals Pinocchio's own geometry placement oMg."""
    q = np.array([0.3, -0.5, 0.2, -2.0, 0.4, 1.8, -0.6])
    meshes = robot_meshes(robot, kind)
    gtype = pin.GeometryType.VISUAL if kind == "visual" else pin.GeometryType.COLLISION
    geom = pin.buildGeomFromUrdf(robot.model, robot.urdf_path, gtype, package_dirs=[robot.package_dir])
    gdata = pin.GeometryData(geom)
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    pin.updateGeometryPlacements(robot.model, data, geom, gdata)
    expected = {robot.model.frames[g.parentFrame].name: gdata.oMg[k].homogeneous for k, g in enumerate(geom.geometryObjects)}
    assert {m.link for m in meshes} == set(expected)
    for m in meshes:
        got = robot.frame_transforms(q, m.link) @ m.T_link_mesh
        np.testing.assert_allclose(got, expected[m.link], atol=1e-9)
        assert m.faces.max() < len(m.vertices) and m.vertices.dtype == np.float32


def test_visual_meshes_are_compact_and_coloured(robot):
    meshes = robot_meshes(robot, "visual")
    n_bytes = sum(m.vertices.nbytes + m.faces.nbytes for m in meshes)
    assert n_bytes < 2_000_000  # 52.5 k vertices, 102 k triangles after merging duplicates
    colors = {m.color for m in meshes}
    assert any(c >= 0xE0E0E0 for c in colors) and any(c <= 0x909090 for c in colors)  # Panda white and dark parts


# ============================================================================ EpisodeView
def test_episode_view_validates_its_input(demo):
    q = demo.q
    with pytest.raises(ShapeError, match="q"):
        EpisodeView(q=q[:, :6])
    with pytest.raises(ShapeError, match="ghost_spheres"):
        EpisodeView(q=q, ghost_spheres=demo.ghost_spheres[:-1])
    bad = demo.targets.copy()
    bad[0, 3:7] *= 1.5
    with pytest.raises(QuaternionError, match="targets"):
        EpisodeView(q=q, targets=bad)
    with pytest.raises(UnknownNameError, match="paths"):
        EpisodeView(q=q, paths={"teleport": [PathSegment(np.zeros((2, 3)))]})
    with pytest.raises(UnknownNameError, match="ghost_placement"):
        EpisodeView(q=q, ghost_placement="mirror_y")
    with pytest.raises(OutOfRangeError, match="end_step"):
        PathSegment(np.zeros((3, 3)), start_step=5, end_step=5)
    with pytest.raises(OutOfRangeError, match="areas"):
        EpisodeView(q=q, areas={"pick": [0.4, 0.3, 0.0, 0.1]})
    with pytest.raises(InputError, match="nan|NaN"):
        EpisodeView(q=np.full((3, 7), np.nan))


def test_collisions_match_a_brute_force_sphere_check(demo, robot):
    spheres = load_sphere_model("panda")
    R = sphere_positions(robot, spheres, demo.q, check_limits=False)
    np.testing.assert_allclose(demo.robot_sphere_trajectory, R, atol=1e-12)
    for t in (0, 20, 48, 52, 57, 58, 101):
        pairs = {(i, j) for i in range(R.shape[1]) for j in range(R.shape[1])
                 if np.linalg.norm(R[t, i, :3] - demo.ghost_spheres[t, j, :3]) < R[t, i, 3] + demo.ghost_spheres[t, j, 3]}
        got = {(c.robot_sphere, c.other_sphere) for c in demo.collisions[t]}
        assert got == pairs, t
        d = [c.distance for c in demo.collisions[t]]
        assert d == sorted(d) and all(x < 0 for x in d)
    colliding = [t for t in range(demo.n_steps) if demo.collisions[t]]
    assert colliding == list(range(48, 58))


def test_demo_ghost_is_the_placed_recording(robot):
    for placement in ("mirror_x", "rotate_180"):
        v = demo_episode(ghost_placement=placement)
        rec = sphere_positions(robot, load_sphere_model("panda"), v.ghost_q, check_limits=False)
        np.testing.assert_allclose(v.ghost_spheres, apply_placement_spheres(rec, placement), atol=1e-12)


# ============================================================================ the scene
def test_scene_animates_the_robot_along_its_forward_kinematics(demo, demo_scene, robot):
    T = demo.n_steps
    for link in ("panda_link3", "panda_hand"):
        tracks = _clip(demo_scene, f"/meshcat/robot/{link}")
        pos = _f32(tracks[".position"]["values"]).reshape(T, 3)
        np.testing.assert_allclose(pos, robot.frame_transforms(demo.q, link)[:, :3, 3], atol=1e-6)
        quat = _f32(tracks[".quaternion"]["values"]).reshape(T, 4).astype(float)  # (x, y, z, w)
        Rm = robot.frame_transforms(demo.q, link)[:, :3, :3]
        for t in (0, 40, 101):
            x, y, z, w = quat[t] / np.linalg.norm(quat[t])
            np.testing.assert_allclose(pin.Quaternion(w, x, y, z).matrix(), Rm[t], atol=1e-5)
        np.testing.assert_array_equal(_f32(tracks[".position"]["times"]), np.arange(T))
    assert demo_scene.fps == pytest.approx(1 / demo.dt)


def test_scene_emits_each_mesh_once(demo_scene, robot):
    meshes = robot_meshes(robot, "visual")
    buffers = [c for c in demo_scene.commands if c["type"] == "set_object" and c["path"].startswith("/meshcat/robot/")]
    assert len(buffers) == len(meshes)
    for c in buffers:
        assert c["object"]["geometries"][0]["type"] == "BufferGeometry"
    assert sum(c["type"] == "set_animation" for c in demo_scene.commands) == 1
    assert demo_scene.commands[-1]["type"] == "set_animation"


def test_collision_highlights_are_visible_exactly_when_their_pair_collides(demo, demo_scene):
    T = demo.n_steps
    for i in sorted({c.robot_sphere for cs in demo.collisions for c in cs})[:6]:
        vis = _bool_at(_clip(demo_scene, f"/meshcat/collisions/robot/s{i}")[".visible"], T)
        expected = [any(c.robot_sphere == i for c in demo.collisions[t]) for t in range(T)]
        np.testing.assert_array_equal(vis, expected)
    j = demo.collisions[52][0].other_sphere
    tracks = _clip(demo_scene, f"/meshcat/collisions/ghost/s{j}")
    np.testing.assert_allclose(_f32(tracks[".position"]["values"]).reshape(T, 3), demo.ghost_spheres[:, j, :3], atol=1e-6)
    # the red bars join the centres of each step's deepest pair
    bar = _clip(demo_scene, "/meshcat/collisions/links/0")
    pos, scale = _f32(bar[".position"]["values"]).reshape(T, 3), _f32(bar[".scale"]["values"]).reshape(T, 3)
    c = demo.collisions[52][0]
    a, b = demo.robot_sphere_trajectory[52, c.robot_sphere, :3], demo.ghost_spheres[52, c.other_sphere, :3]
    np.testing.assert_allclose(pos[52], (a + b) / 2, atol=1e-6)
    assert scale[52, 1] == pytest.approx(np.linalg.norm(b - a), abs=1e-6)
    np.testing.assert_array_equal(_bool_at(bar[".visible"], T), [bool(x) for x in demo.collisions])


def test_replanned_paths_are_shown_in_turn(demo, demo_scene):
    T = demo.n_steps
    for kind in ("proposal", "refined"):
        for n in range(3):
            vis = _bool_at(_clip(demo_scene, f"/meshcat/paths/{kind}/{n}")[".visible"], T)
            np.testing.assert_array_equal(vis, [n * T34 <= t < (n + 1) * T34 for t in range(T)])
    with pytest.raises(KeyError):  # the ground truth is always shown: no track
        _clip(demo_scene, "/meshcat/paths/ground_truth/0")
    legend = dict(demo_scene.legend)
    assert legend["proposal"] == "#ff8c1a" and legend["refined"] == "#2ecc40"
    assert legend["executed"] == "#2f7fff" and legend["ground truth"] == "#b8b8b8"
    assert len(set(COLORS[k] for k in ("proposal", "refined", "executed", "ground_truth"))) == 4


def test_sphere_sets_and_ghost_modes(demo):
    both = build_scene(demo, SceneOptions(spheres="both"))
    paths = {c["path"] for c in both.commands if c["type"] == "set_object"}
    assert sum(p.startswith("/meshcat/robot_spheres/") for p in paths) == 61
    assert sum(p.startswith("/meshcat/ghost/spheres/") for p in paths) == 61
    none = build_scene(demo, SceneOptions(spheres="none"))
    assert not any("/spheres" in c.get("path", "") and c["type"] == "set_object" for c in none.commands)
    with pytest.raises(InputError, match="mirror_x is a reflection"):
        build_scene(demo, SceneOptions(ghost="meshes"))
    rot = build_scene(demo_episode(ghost_placement="rotate_180"))
    assert rot.ghost_mode == "meshes" and rot.sphere_mode == "none"
    # the ghost Panda's links stand where the rotated recording puts them
    robot = load_panda()
    v = demo_episode(ghost_placement="rotate_180")
    pos = _f32(_clip(rot, "/meshcat/ghost/panda/panda_hand")[".position"]["values"]).reshape(-1, 3)
    p = robot.frame_transforms(v.ghost_q, "panda_hand")[:, :3, 3]
    np.testing.assert_allclose(pos, np.column_stack([1 - p[:, 0], -p[:, 1], p[:, 2]]), atol=1e-6)


def test_a_one_step_episode_is_a_still():
    v = EpisodeView(q=np.asarray(HOME_Q)[None])
    s = build_scene(v)
    assert all(c["type"] != "set_animation" for c in s.commands)
    meta = json.loads(page_html(s).split("var HP = ", 1)[1].split(";\n", 1)[0])
    assert meta["n_steps"] == 1 and meta["steps"][0]["clearance"] is None  # no ghost: no clearance


# ============================================================================ the page
def test_page_is_self_contained_and_decodes_to_the_scene(demo_scene, tmp_path):
    rep = write_html(demo_scene, tmp_path / "ep.html")
    text = (tmp_path / "ep.html").read_text(encoding="utf-8")
    assert rep.n_bytes == len(text.encode("utf-8"))
    assert rep.n_bytes < 5_000_000, rep.n_bytes  # viewer 0.85 MB + meshes 1.7 MB + animation
    # nothing is fetched from anywhere: no external scripts, styles, images or network calls
    assert not re.search(r"<(script|link|img|iframe)[^>]+(src|href)\s*=", text, re.I)
    assert "fetch(" not in text.split("var HP_COMMANDS")[1]
    blob = text.split("var HP_COMMANDS = [\n", 1)[1].split("\n];", 1)[0]
    cmds = [umsgpack.unpackb(base64.b64decode(s.strip().strip(",").strip('"'))) for s in blob.split(",\n")]
    assert len(cmds) == len(demo_scene.commands)
    assert [c["type"] for c in cmds] == [c["type"] for c in demo_scene.commands]
    assert cmds[-1]["options"]["repetitions"] == float("inf")
    meta = json.loads(text.split("var HP = ", 1)[1].split(";\n", 1)[0])
    assert meta["n_steps"] == 102 and meta["steps"][52]["collisions"] == len(demo_episode().collisions[52])


def test_page_is_deterministic(demo, tmp_path):
    a = page_html(build_scene(demo))
    b = page_html(build_scene(demo_episode()))
    assert a == b


# ============================================================================ sources: datasets and runs
def _write_tiny_datasets(folder):
    """Two-episode ghost and collision-avoidance dataset files in the stored format."""
    from hybrid_planner.datasets.storage import FORMAT, save_npz_atomic
    from hybrid_planner.scenes import COLLISION_AVOIDANCE_SCENE, GHOST_RECORDING_SCENE

    robot = load_panda()
    base = demo_episode().q.reshape(3, T34, 7)
    q = np.stack([base, base[:, ::-1][::-1]]).astype(np.float32)  # episode 1: the motion reversed
    targets = np.stack([robot.ee_pose(q[e, :, -1].astype(float)) for e in range(2)])
    common = dict(q=q, targets=targets, pick_area=np.tile([0.3, 0.45, -0.4, -0.25], (2, 1)),
                  place_area=np.tile([0.3, 0.45, 0.25, 0.4], (2, 1)), attempt=np.arange(2))
    ghost_meta = {"format": FORMAT, "name": "ghost", "config": {"scene": GHOST_RECORDING_SCENE.to_dict(),
                                                               "bar_sphere_radius": 0.04}}
    save_npz_atomic(folder / "ghost.npz", **common, static_sphere=np.tile([0.45, 0.0, 0.42, 0.04], (2, 1)),
                    meta=np.array(json.dumps(ghost_meta)))
    ca_meta = {"format": FORMAT, "name": "collision_avoidance",
               "config": {"placement": "mirror_x", "scene": COLLISION_AVOIDANCE_SCENE.to_dict()}}
    save_npz_atomic(folder / "collision_avoidance.npz", **common, ghost_episode=np.array([1, 0]),
                    ghost_offset=np.array([5, -3]), split=np.array([0, 1], dtype=np.uint8),
                    meta=np.array(json.dumps(ca_meta)))


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("datasets")
    _write_tiny_datasets(d)
    return d


def test_from_dataset_collision_avoidance(dataset_dir, robot):
    from hybrid_planner.datasets import load_dataset
    from hybrid_planner.viz.sources import from_dataset

    ds = load_dataset("collision_avoidance", dataset_dir)
    v = from_dataset("collision_avoidance", 1, directory=dataset_dir)
    np.testing.assert_allclose(v.q, ds.q[1].reshape(-1, 7))
    np.testing.assert_allclose(v.ghost_spheres, ds.ghost_spheres_episode(1), atol=1e-9)  # tables.ghost_spheres_for
    rec = sphere_positions(robot, load_sphere_model("panda"), v.ghost_q, check_limits=False)
    np.testing.assert_allclose(apply_placement_spheres(rec, "mirror_x"), v.ghost_spheres, atol=1e-9)
    np.testing.assert_allclose(v.paths["ground_truth"][0].points, ee_points(v.q), atol=1e-12)
    assert v.info["split"] == "eval" and v.info["ghost_offset"] == -3
    one = from_dataset("collision_avoidance", 1, phase="place", directory=dataset_dir)
    assert one.n_steps == T34 and one.targets.shape == (1, 7) and set(one.phases) == {2}
    np.testing.assert_allclose(one.ghost_spheres, v.ghost_spheres[T34:2 * T34])
    with pytest.raises(OutOfRangeError, match=r"episode: must be an integer in \[0, 1\]"):
        from_dataset("collision_avoidance", 7, directory=dataset_dir)


def test_from_dataset_ghost_recording_has_the_static_obstacles(dataset_dir):
    from hybrid_planner.viz.sources import from_dataset

    v = from_dataset("ghost", 0, directory=dataset_dir)
    assert v.ghost_spheres is None and v.obstacles is not None and "bar" in v.boxes
    np.testing.assert_allclose(v.obstacles[-1], [0.45, 0.0, 0.42, 0.04])
    s = build_scene(v)
    assert s.ghost_mode == "none"


def _fake_run(tmp_path, refine=True):
    import hybrid_planner.evaluation.run as run_mod
    from hybrid_planner.evaluation import EvalConfig

    demo = demo_episode()
    E, K = 2, 5
    q = np.stack([demo.q.reshape(3, T34, 7)] * E)
    steps = np.arange(0, T34, 8)[:K]
    plans = np.full((E, 3, K, T34, 7), np.nan, dtype=np.float32)
    plans[:, :, :] = q[:, :, None]
    plans[1, 2, 4] = np.nan  # a plan that was never made
    props = plans + np.float32(0.05)
    A = {"episode_ids": np.array([412, 7]), "q": q, "targets": np.stack([demo.targets] * E),
         "reference_q": q.astype(np.float32), "plan_steps": steps, "plans": plans, "proposals": props,
         "ghost_spheres": np.stack([demo.ghost_spheres.reshape(3, T34, 61, 4)] * E).astype(np.float32),
         "ghost_q": np.stack([demo.ghost_q.reshape(3, T34, 7)] * E).astype(np.float32),
         "pick_area": np.tile([0.3, 0.45, -0.4, -0.25], (E, 1)), "place_area": np.tile([0.3, 0.45, 0.25, 0.4], (E, 1)),
         "sphere_collides": np.array([[False, True, False]] * E)}
    res = run_mod.RunResult(name="fake run", model="joint-unet", refine=refine, forecast="static" if refine else None,
                            config=EvalConfig(), summary={}, episodes=[], arrays=A)
    js, _ = run_mod.save_run(res, tmp_path)
    return js


def test_from_run_shows_every_replan(tmp_path):
    from hybrid_planner.viz.sources import from_run

    js = _fake_run(tmp_path)
    v = from_run(js, 7)
    assert v.info["episode"] == 7 and v.info["collided phases"] == 1
    assert len(v.paths["refined"]) == 3 * 5 - 1 and len(v.paths["proposal"]) == 3 * 5 - 1
    starts = [s.start_step for s in v.paths["refined"]]
    assert starts == sorted(starts) and starts[:6] == [0, 8, 16, 24, 32, 34]
    seg = v.paths["refined"][1]  # the replan at step 8 of pick: rows 8.. of the plan
    np.testing.assert_allclose(seg.points, ee_points(v.q[8:T34]), atol=1e-5)
    windows = {s.start_step: (a, b) for s, a, b in v.segment_windows("refined")}
    assert windows[8] == (8, 16) and windows[32] == (32, 34)
    np.testing.assert_allclose(v.paths["executed"][0].points, ee_points(v.q), atol=1e-12)
    assert len(v.paths["ground_truth"]) == 3
    place = from_run(js, 412, phase="place")
    assert place.n_steps == T34 and [s.start_step for s in place.paths["refined"]] == [0, 8, 16, 24, 32]
    raw = from_run(_fake_run(tmp_path / "raw", refine=False), 412)
    assert "refined" not in raw.paths and len(raw.paths["proposal"]) == 15
    with pytest.raises(UnknownNameError, match="its episodes: 412, 7"):
        from_run(js, 3)
    with pytest.raises(InputError, match="no (such )?run file"):
        from_run(tmp_path / "missing.json")


# ============================================================================ the live viewer
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening_addresses(port: int) -> set[str]:
    """Local addresses of LISTEN sockets on ``port`` from /proc/net/tcp{,6}."""
    out = set()
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(name).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            addr, p = f[1].split(":")
            if int(p, 16) == port and f[3] == "0A":
                out.add(addr)
    return out


def test_live_viewer_serves_the_scene_on_loopback_only(demo_scene):
    import asyncio

    import tornado.websocket

    from hybrid_planner.viz.live import LiveViewer, PortInUseError, serve

    port = _free_port()
    with serve(demo_scene, port=port) as viewer:
        assert viewer.url == f"http://127.0.0.1:{port}/static/"
        assert urllib.request.urlopen(viewer.url, timeout=10).status == 200
        assert _listening_addresses(port) == {"0100007F"}  # 127.0.0.1, nothing else
        zmq_port = int(viewer.zmq_url.rsplit(":", 1)[1])
        assert _listening_addresses(zmq_port) == {"0100007F"}

        async def receive():
            conn = await tornado.websocket.websocket_connect(f"ws://127.0.0.1:{port}/")
            msgs = []
            while True:
                try:
                    m = await asyncio.wait_for(conn.read_message(), 3.0)
                except asyncio.TimeoutError:
                    break
                if m is None:
                    break
                msgs.append(umsgpack.unpackb(m))
            conn.close()
            return msgs

        msgs = asyncio.run(receive())
        sent = {c["path"] for c in demo_scene.commands if c["type"] == "set_object"}
        got = {m["path"] for m in msgs if m["type"] == "set_object"}
        assert got == sent
        assert sum(m["type"] == "set_animation" for m in msgs) == 1
        # a second server on the same ports is refused with a clear message
        with pytest.raises(PortInUseError, match=rf"port: 127.0.0.1:{port} is already in use"):
            LiveViewer(port=port)
        with pytest.raises(PortInUseError, match=rf"zmq_port: 127.0.0.1:{zmq_port} is already in use"):
            LiveViewer(zmq_port=zmq_port)
    assert not viewer.running


# ============================================================================ the command line
def test_cli_writes_a_page(tmp_path, capsys):
    out = tmp_path / "demo.html"
    assert cli_main(["viz", "--demo", "--html", str(out), "--spheres", "both"]) == 0
    assert out.is_file() and "10 steps with colliding sphere pairs" in capsys.readouterr().out


def test_cli_dataset_episode_and_bad_input(dataset_dir, tmp_path, capsys):
    out = tmp_path / "ep.html"
    assert cli_main(["viz", "--dataset-dir", str(dataset_dir), "--episode", "1", "--phase", "pick",
                     "--html", str(out)]) == 0
    assert out.is_file()
    capsys.readouterr()
    assert cli_main(["viz", "--dataset-dir", str(dataset_dir), "--episode", "9", "--html", str(out)]) == 2
    assert "episode: must be an integer in [0, 1], got 9" in capsys.readouterr().err
    assert cli_main(["viz", "--dataset-dir", str(tmp_path / "none"), "--html", str(out)]) == 2
    assert "no dataset file" in capsys.readouterr().err
    assert cli_main(["viz", "--run", str(tmp_path / "missing.json"), "--html", str(out)]) == 2
    assert re.search("no (such )?run file", capsys.readouterr().err)


def test_cli_port_in_use(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert cli_main(["viz", "--demo", "--port", str(port)]) == 2
    err = capsys.readouterr().err
    assert f"port: 127.0.0.1:{port} is already in use" in err


def test_missing_meshcat_names_the_extra(without_meshcat):
    from hybrid_planner.errors import OptionalDependencyError
    from hybrid_planner.viz import html

    with pytest.raises(OptionalDependencyError, match=r"hybrid-planner\[viz\]"):
        html.meshcat_js()

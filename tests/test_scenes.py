"""Scenes: areas, samplers, obstacles, ghost timing and placement."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hybrid_planner.errors import InputError, OutOfRangeError, ShapeError, UnknownNameError
from hybrid_planner.robot.pose import quat_to_matrix
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.scenes import (
    COLLISION_AVOIDANCE_SCENE,
    GHOST_RECORDING_SCENE,
    Area,
    BoxObstacle,
    BoxRegion,
    Scene,
    SphereObstacle,
    get_scene,
    ghost_step_index,
    home_ee_pose,
    place_ghost_spheres,
    sample_episode_targets,
    sample_ghost_offset,
    sample_static_sphere,
    sample_target,
    sample_targets,
)

SCENES = (GHOST_RECORDING_SCENE, COLLISION_AVOIDANCE_SCENE)


@pytest.mark.parametrize("scene", SCENES, ids=lambda s: s.name)
def test_sampled_targets_lie_in_areas_and_point_down(scene):
    rng = np.random.default_rng(0)
    for area in (scene.pick_area, scene.place_area):
        poses = sample_targets(area, rng, 500)
        assert poses.shape == (500, 7)
        assert np.all(area.contains(poses[:, :2]))
        np.testing.assert_allclose(poses[:, 2], area.z)
        q = poses[:, 3:]
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
        assert np.all(q[:, 0] >= 0.0)
        R = quat_to_matrix(q)
        np.testing.assert_allclose(R[:, :, 2], np.tile([0.0, 0.0, -1.0], (500, 1)), atol=1e-12)  # gripper z down
        yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])  # gripper x axis in the table plane
        assert np.all(np.abs(yaw) <= math.pi / 2 + 1e-12)
        # the samples fill the area (not all in one corner)
        assert np.ptp(poses[:, 0]) > 0.9 * (area.x_max - area.x_min)
        assert np.ptp(poses[:, 1]) > 0.9 * (area.y_max - area.y_min)


def test_single_target_and_yaw_range():
    pose = sample_target(GHOST_RECORDING_SCENE.pick_area, 3, yaw_range=(0.2, 0.3))
    assert pose.shape == (7,)
    R = quat_to_matrix(pose[3:])
    assert 0.2 <= math.atan2(R[1, 0], R[0, 0]) <= 0.3
    with pytest.raises(OutOfRangeError):
        sample_target(GHOST_RECORDING_SCENE.pick_area, 0, yaw_range=(0.3, 0.2))
    with pytest.raises(OutOfRangeError):
        sample_target(GHOST_RECORDING_SCENE.pick_area, 0, yaw_range=(-4.0, 0.0))


def test_seeded_determinism():
    for scene in SCENES:
        a = sample_episode_targets(scene, 42)
        b = sample_episode_targets(scene, 42)
        for k in ("pick", "place", "retract"):
            np.testing.assert_array_equal(a[k], b[k])
        c = sample_episode_targets(scene, 43)
        assert not np.array_equal(a["pick"], c["pick"])
    np.testing.assert_array_equal(sample_static_sphere(GHOST_RECORDING_SCENE, 5), sample_static_sphere(GHOST_RECORDING_SCENE, 5))
    assert sample_ghost_offset(COLLISION_AVOIDANCE_SCENE, 9) == sample_ghost_offset(COLLISION_AVOIDANCE_SCENE, 9)
    g1, g2 = np.random.default_rng(1), np.random.default_rng(1)
    np.testing.assert_array_equal(sample_target(COLLISION_AVOIDANCE_SCENE.place_area, g1),
                                  sample_target(COLLISION_AVOIDANCE_SCENE.place_area, g2))


def test_episode_targets():
    for scene in SCENES:
        t = sample_episode_targets(scene, 0)
        assert scene.pick_area.contains(t["pick"][:2]) and scene.place_area.contains(t["place"][:2])
        np.testing.assert_allclose(t["retract"], load_panda().ee_pose(HOME_Q))
    np.testing.assert_allclose(home_ee_pose()[:3], [0.3069, 0.0, 0.4853], atol=1e-4)


def test_collision_avoidance_areas_lie_inside_recording_areas():
    for name in ("pick_area", "place_area"):
        big, small = getattr(GHOST_RECORDING_SCENE, name), getattr(COLLISION_AVOIDANCE_SCENE, name)
        assert big.x_min <= small.x_min < small.x_max <= big.x_max
        assert big.y_min <= small.y_min < small.y_max <= big.y_max
    assert GHOST_RECORDING_SCENE.pick_area.y_max < 0 < GHOST_RECORDING_SCENE.place_area.y_min


def test_area_array_layout_and_contains():
    a = Area(0.1, 0.2, -0.3, -0.1, 0.15)
    np.testing.assert_array_equal(a.as_array(), [0.1, 0.2, -0.3, -0.1])
    assert a.contains([0.15, -0.2]) and a.contains([0.1, -0.3, 9.0])
    assert not a.contains([0.25, -0.2])
    np.testing.assert_array_equal(a.contains([[0.15, -0.2], [0.0, 0.0]]), [True, False])
    with pytest.raises(ShapeError):
        a.contains([1.0, 2.0, 3.0, 4.0])


@pytest.mark.parametrize("kwargs, field", [
    (dict(x_min=0.5, x_max=0.4, y_min=0.0, y_max=0.1, z=0.1), "x_max"),
    (dict(x_min=0.4, x_max=0.5, y_min=0.1, y_max=0.1, z=0.1), "y_max"),
    (dict(x_min=float("nan"), x_max=0.5, y_min=0.0, y_max=0.1, z=0.1), "x_min"),
    (dict(x_min=0.4, x_max=0.5, y_min=0.0, y_max=0.1, z=float("inf")), "z"),
])
def test_impossible_area_bounds_raise(kwargs, field):
    with pytest.raises(InputError) as info:
        Area(**kwargs)
    assert info.value.field == field


def test_bad_scene_fields_raise():
    base = COLLISION_AVOIDANCE_SCENE
    with pytest.raises(UnknownNameError) as info:
        dataclasses.replace(base, ghost_placement="mirror_y")
    assert info.value.field == "ghost_placement"
    with pytest.raises(OutOfRangeError) as info:
        dataclasses.replace(base, ghost_offset_range=(5, -5))
    assert info.value.field == "ghost_offset_range"
    with pytest.raises(OutOfRangeError):
        dataclasses.replace(base, ghost_offset_range=(0.5, 2))
    with pytest.raises(OutOfRangeError) as info:
        dataclasses.replace(base, home_q=tuple(HOME_Q[:3]) + (0.5,) + tuple(HOME_Q[4:]))
    assert info.value.field == "home_q"
    with pytest.raises(OutOfRangeError):
        dataclasses.replace(base, dt=0.0)
    with pytest.raises(OutOfRangeError):
        dataclasses.replace(base, sphere_radius_range=(0.0, 0.1))
    with pytest.raises(InputError):
        dataclasses.replace(base, static_obstacles=("bar",))
    with pytest.raises(OutOfRangeError):
        BoxObstacle((0, 0, 0), (0.1, 0.0, 0.1))
    with pytest.raises(ShapeError):
        BoxObstacle((0, 0), (0.1, 0.1, 0.1))
    with pytest.raises(OutOfRangeError):
        SphereObstacle(0, 0, 0, -0.1)
    with pytest.raises(OutOfRangeError):
        BoxRegion((0, 0, 0), (1, 0, 1))
    with pytest.raises(UnknownNameError):
        get_scene("nope")
    assert get_scene("collision_avoidance") is COLLISION_AVOIDANCE_SCENE


def test_scenes_are_modifiable_data():
    s = dataclasses.replace(COLLISION_AVOIDANCE_SCENE, ghost_placement="rotate_180", ghost_offset_range=(0, 0))
    assert s.ghost_placement == "rotate_180" and COLLISION_AVOIDANCE_SCENE.ghost_placement == "mirror_x"
    for scene in SCENES + (s,):
        assert Scene.from_dict(scene.to_dict()) == scene
    assert GHOST_RECORDING_SCENE.n_steps_total == 102
    np.testing.assert_allclose(GHOST_RECORDING_SCENE.home_q, HOME_Q)


def test_ghost_step_index_clamps():
    n = 102
    assert ghost_step_index(0, 0, n) == 0
    assert ghost_step_index(50, 10, n) == 40
    assert ghost_step_index(5, 10, n) == 0  # before the ghost starts: its first step
    assert ghost_step_index(101, 10, n) == 91
    assert ghost_step_index(95, -10, n) == 101  # after it ends: its last step
    idx = ghost_step_index(np.arange(n), -17, n)
    assert idx[0] == 17 and np.all(idx[85:] == 101) and np.all(np.diff(idx) >= 0)
    with pytest.raises(OutOfRangeError):
        ghost_step_index(-1, 0, n)
    with pytest.raises(OutOfRangeError):
        ghost_step_index(1.5, 0, n)
    with pytest.raises(OutOfRangeError):
        ghost_step_index(1, 0.5, n)


def test_ghost_offsets_cover_the_range():
    rng = np.random.default_rng(0)
    lo, hi = COLLISION_AVOIDANCE_SCENE.ghost_offset_range
    offs = {sample_ghost_offset(COLLISION_AVOIDANCE_SCENE, rng) for _ in range(2000)}
    assert offs == set(range(lo, hi + 1))


def test_static_sphere_samples_in_region():
    rng = np.random.default_rng(0)
    region = GHOST_RECORDING_SCENE.sphere_region
    r_lo, r_hi = GHOST_RECORDING_SCENE.sphere_radius_range
    for _ in range(200):
        s = sample_static_sphere(GHOST_RECORDING_SCENE, rng)
        assert region.contains(s[:3]) and r_lo <= s[3] <= r_hi
    with pytest.raises(InputError):
        sample_static_sphere(COLLISION_AVOIDANCE_SCENE, 0)


def test_random_sphere_lies_above_the_bar():
    bar = GHOST_RECORDING_SCENE.static_obstacles[0]
    region = GHOST_RECORDING_SCENE.sphere_region
    r_max = GHOST_RECORDING_SCENE.sphere_radius_range[1]
    assert region.lo[2] - r_max > bar.hi[2]  # never touches the bar
    assert bar.lo[0] <= region.lo[0] and region.hi[0] <= bar.hi[0]


@pytest.mark.parametrize("radius", [0.02, 0.05, 0.3])
def test_box_spheres_cover_the_box(radius):
    box = BoxObstacle((0.4, 0.0, 0.15), (0.16, 0.02, 0.15))
    spheres = box.to_spheres(radius)
    assert spheres.shape[1] == 4 and np.all(spheres[:, 3] == radius)
    assert np.all(box.contains(spheres[:, :3]))  # centres inside
    rng = np.random.default_rng(0)
    points = np.vstack([box.corners(), rng.uniform(box.lo, box.hi, size=(3000, 3))])
    d = np.linalg.norm(points[:, None, :] - spheres[None, :, :3], axis=-1) - spheres[None, :, 3]
    assert np.all(d.min(axis=1) <= 1e-12)  # every corner and sample point covered
    # each cell's half-diagonal fits in the radius
    cell = 2.0 * np.array(box.half_extents) / np.array(box.grid_counts(radius))
    assert np.linalg.norm(cell) / 2.0 <= radius
    assert len(spheres) == int(np.prod(box.grid_counts(radius)))


def test_sphere_obstacle_and_scene_spheres():
    s = SphereObstacle(0.1, 0.2, 0.3, 0.05)
    np.testing.assert_array_equal(s.as_array(), [0.1, 0.2, 0.3, 0.05])
    assert s.to_spheres().shape == (1, 4)
    assert GHOST_RECORDING_SCENE.static_obstacle_spheres(0.03).shape[1] == 4
    assert COLLISION_AVOIDANCE_SCENE.static_obstacle_spheres().shape == (0, 4)


def test_place_ghost_spheres():
    spheres = np.array([[0.3, -0.2, 0.5, 0.05], [0.1, 0.4, 0.2, 0.02]])
    mirrored = place_ghost_spheres(COLLISION_AVOIDANCE_SCENE, spheres)
    np.testing.assert_allclose(mirrored, [[0.7, -0.2, 0.5, 0.05], [0.9, 0.4, 0.2, 0.02]])
    rotated = place_ghost_spheres(dataclasses.replace(COLLISION_AVOIDANCE_SCENE, ghost_placement="rotate_180"), spheres)
    np.testing.assert_allclose(rotated, [[0.7, 0.2, 0.5, 0.05], [0.9, -0.4, 0.2, 0.02]])
    with pytest.raises(InputError):
        place_ghost_spheres(GHOST_RECORDING_SCENE, spheres)


def test_home_is_clear_of_static_obstacles_and_worst_random_sphere():
    from hybrid_planner.robot.spheres import load_sphere_model
    from hybrid_planner.robot.sphere_kinematics import sphere_positions

    robot = load_panda()
    home = sphere_positions(robot, load_sphere_model("panda"), np.array(GHOST_RECORDING_SCENE.home_q))
    region = GHOST_RECORDING_SCENE.sphere_region
    r_max = GHOST_RECORDING_SCENE.sphere_radius_range[1]
    grid = np.stack(np.meshgrid(*[np.linspace(region.lo[k], region.hi[k], 5) for k in range(3)], indexing="ij"), -1)
    obstacles = np.vstack([GHOST_RECORDING_SCENE.static_obstacle_spheres(0.02),
                           np.column_stack([grid.reshape(-1, 3), np.full(125, r_max)])])
    d = np.linalg.norm(home[:, None, :3] - obstacles[None, :, :3], axis=-1) - home[:, None, 3] - obstacles[None, :, 3]
    assert d.min() > 0.01

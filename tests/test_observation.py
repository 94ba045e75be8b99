"""Observation step layout and masked history: round trips and bad input."""

import numpy as np
import pytest

from hybrid_planner.columns import COLLISION_AVOIDANCE_TABLE, GHOST_TABLE
from hybrid_planner.errors import NonFiniteError, OutOfRangeError, QuaternionError, ShapeError, UnknownNameError
from hybrid_planner.observation import (
    HISTORY_SHAPE, OBS_DIM, OBS_LAYOUT, history_mask, make_history, pack_step, split_history, unpack_step,
)


def unit_quat(rng, n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return q


def random_parts(rng, n):
    ee = np.concatenate([rng.normal(size=(n, 3)), unit_quat(rng, n)], axis=1)
    tgt = np.concatenate([rng.normal(size=3), unit_quat(rng, 1)[0]])
    return dict(joints=rng.normal(size=(n, 7)), ee_pose=ee, target=tgt,
                ghost_spheres=rng.normal(size=(n, 61, 4)), panda_spheres=rng.normal(size=(n, 61, 4)))


def test_layout_widths_match_design():
    assert OBS_DIM == 509
    assert [OBS_LAYOUT[k].stop - OBS_LAYOUT[k].start for k in OBS_LAYOUT.names] == [7, 7, 7, 244, 244]
    assert GHOST_TABLE.n_columns == 282
    assert COLLISION_AVOIDANCE_TABLE.n_columns == 522
    # spot-check the thesis's index ranges (tables 3.1 and 3.2)
    assert GHOST_TABLE["panda_spheres"] == slice(25, 269)
    assert GHOST_TABLE["static_sphere"] == slice(278, 282)
    assert GHOST_TABLE.index("phase") == 277
    assert COLLISION_AVOIDANCE_TABLE["ghost_spheres"] == slice(277, 521)
    assert COLLISION_AVOIDANCE_TABLE.index("phase") == 521
    with pytest.raises(UnknownNameError, match="valid"):
        GHOST_TABLE["ghost_spheres"]


def test_step_round_trip():
    rng = np.random.default_rng(0)
    parts = random_parts(rng, 1)
    one = {k: (v[0] if k != "target" else v) for k, v in parts.items()}
    vec = pack_step(**one)
    assert vec.shape == (509,)
    back = unpack_step(vec)
    for k, v in one.items():
        np.testing.assert_array_equal(back[k], v)


@pytest.mark.parametrize("t", [0, 7, 33])
def test_history_round_trip_and_mask(t):
    rng = np.random.default_rng(t)
    parts = random_parts(rng, t + 1)
    h = make_history(t, **parts)
    assert h.shape == HISTORY_SHAPE
    np.testing.assert_array_equal(h[~history_mask(t)], 0.0)
    back = split_history(h)
    assert back.t == t
    for k, v in parts.items():
        np.testing.assert_array_equal(getattr(back, k), v)
    # the target is known in every row, even unseen ones
    np.testing.assert_array_equal(h[:, OBS_LAYOUT["target"]], np.broadcast_to(parts["target"], (34, 7)))


def test_history_bad_input():
    rng = np.random.default_rng(3)
    parts = random_parts(rng, 3)
    with pytest.raises(OutOfRangeError, match="t"):
        make_history(34, **parts)
    with pytest.raises(ShapeError, match="joints"):
        make_history(3, **parts)  # 3 rows given, t=3 needs 4
    bad = dict(parts, target=parts["target"] * np.r_[1, 1, 1, 2, 2, 2, 2])
    with pytest.raises(QuaternionError, match="target"):
        make_history(2, **bad)
    nan = dict(parts)
    nan["ghost_spheres"] = parts["ghost_spheres"].copy()
    nan["ghost_spheres"][1, 5, 2] = np.nan
    with pytest.raises(NonFiniteError, match="ghost_spheres"):
        make_history(2, **nan)
    with pytest.raises(ShapeError, match="history"):
        split_history(np.zeros((34, 500)))
    h = make_history(2, **parts)
    h[10, 0] = 1.0  # data leaking into an unseen row
    with pytest.raises(ShapeError, match="after t"):
        split_history(h)


def test_observations_whose_parts_contradict_the_joints_are_rejected():
    from hybrid_planner import Observation, Planner
    from hybrid_planner.errors import InputError, OutOfRangeError
    from hybrid_planner.robot.mesh_distance import apply_placement_spheres
    from hybrid_planner.robot import HOME_Q, load_panda
    from hybrid_planner.robot.spheres import load_sphere_model
    from hybrid_planner.robot.sphere_kinematics import sphere_positions

    robot, sm = load_panda(), load_sphere_model("panda")
    ghost = apply_placement_spheres(sphere_positions(robot, sm, HOME_Q), "mirror_x")
    target = robot.ee_pose(HOME_Q)
    moved = target[None].copy()
    moved[0, 2] += 0.01  # 1 cm off the forward kinematics
    with pytest.raises(InputError, match="ee_pose: row 0 is 10.00 mm"):
        Observation.from_parts(HOME_Q, target, ghost, ee_pose=moved)
    flipped = target[None].copy()
    flipped[0, 3:] *= -1  # the same rotation: accepted
    Observation.from_parts(HOME_Q, target, ghost, ee_pose=flipped)
    spheres = sphere_positions(robot, sm, HOME_Q)[None].copy()
    spheres[0, 30, 1] += 0.005
    obs = Observation.from_parts(HOME_Q, target, ghost, panda_spheres=spheres)
    with pytest.raises(InputError, match="panda_spheres: row 0 is 5.00 mm"):
        Planner(deadline_s=None).plan(obs)
    q = HOME_Q.copy()
    q[3] = 0.5  # joint 4 must stay below -0.0698 rad
    with pytest.raises(OutOfRangeError, match="joints: joint 4"):
        Observation(0, q[None], robot.ee_pose(q[None], check_limits=False), target, ghost[None],
                    sphere_positions(robot, sm, q[None], check_limits=False))

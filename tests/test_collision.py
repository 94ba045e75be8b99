"""Sphere-sphere collision maths against hand-computed answers."""

import numpy as np
import pytest

from hybrid_planner.robot.collision import (
    ClosestPair,
    closest_pair,
    min_clearance,
    phase_collides,
    signed_distances,
    spheres_collide,
)
from hybrid_planner.errors import InputError, NonFiniteError, OutOfRangeError, ShapeError


A = np.array([[0.0, 0.0, 0.0, 1.0], [10.0, 0.0, 0.0, 0.5]])
B = np.array([[3.0, 4.0, 0.0, 1.0], [0.0, 0.0, 12.0, 2.0], [10.0, 0.0, 1.0, 0.25]])


def test_signed_distances_hand_computed():
    D = signed_distances(A, B)
    assert D.shape == (2, 3)
    # |(3,4,0)| = 5; |(0,0,12)| = 12; |(10,0,1)| = sqrt(101)
    expect = np.array([
        [5 - 2, 12 - 3, np.sqrt(101) - 1.25],
        [np.sqrt(49 + 16) - 1.5, np.sqrt(100 + 144) - 2.5, 1 - 0.75],
    ])
    np.testing.assert_allclose(D, expect, atol=1e-12)


def test_signed_distance_negative_is_penetration():
    a = np.array([[0.0, 0.0, 0.0, 1.0]])
    b = np.array([[1.5, 0.0, 0.0, 1.0]])
    assert signed_distances(a, b)[0, 0] == pytest.approx(-0.5)
    assert spheres_collide(a, b)
    assert min_clearance(a, b) == pytest.approx(-0.5)


def test_closest_pair_crafted():
    cp = closest_pair(A, B)
    assert isinstance(cp, ClosestPair)
    assert (cp.index_a, cp.index_b) == (1, 2)
    assert cp.distance == pytest.approx(0.25)
    np.testing.assert_allclose(cp.point_a, [10.0, 0.0, 0.5])
    np.testing.assert_allclose(cp.point_b, [10.0, 0.0, 0.75])
    # the points are on the sphere surfaces and their gap equals the distance
    assert np.linalg.norm(cp.point_b - cp.point_a) == pytest.approx(cp.distance)


def test_collide_margin():
    a = np.array([[0.0, 0.0, 0.0, 0.1]])
    b = np.array([[0.3, 0.0, 0.0, 0.1]])  # clearance 0.1
    assert not spheres_collide(a, b)
    assert not spheres_collide(a, b, margin=0.09)
    assert spheres_collide(a, b, margin=0.11)
    assert not spheres_collide(a, b, margin=-0.05)
    touching = np.array([[0.2, 0.0, 0.0, 0.1]])
    assert not spheres_collide(a, touching)  # distance 0 is not < 0
    assert spheres_collide(a, touching, margin=1e-9)


def test_batched_shapes_and_values():
    rng = np.random.default_rng(0)
    T, Na, Nb = 5, 4, 6
    a = np.concatenate([rng.normal(size=(T, Na, 3)), rng.uniform(0.05, 0.2, (T, Na, 1))], axis=-1)
    b = np.concatenate([rng.normal(size=(T, Nb, 3)), rng.uniform(0.05, 0.2, (T, Nb, 1))], axis=-1)
    D = signed_distances(a, b)
    assert D.shape == (T, Na, Nb)
    for t in range(T):  # loop reference
        for i in range(Na):
            for j in range(Nb):
                ref = np.linalg.norm(a[t, i, :3] - b[t, j, :3]) - a[t, i, 3] - b[t, j, 3]
                assert D[t, i, j] == pytest.approx(ref, abs=1e-12)
    mc = min_clearance(a, b)
    assert mc.shape == (T,)
    np.testing.assert_allclose(mc, D.min(axis=(1, 2)))
    cp = closest_pair(a, b)
    assert cp.distance.shape == (T,) and cp.point_a.shape == (T, 3) and cp.index_a.shape == (T,)
    for t in range(T):
        single = closest_pair(a[t], b[t])
        assert single.distance == pytest.approx(cp.distance[t])
        np.testing.assert_allclose(single.point_b, cp.point_b[t])
    flags = spheres_collide(a, b, margin=0.3)
    assert flags.shape == (T,) and flags.dtype == bool
    np.testing.assert_array_equal(flags, mc < 0.3)
    # a static set broadcasts against a trajectory
    assert min_clearance(a, b[0]).shape == (T,)


def test_phase_collides_first_step():
    T = 10
    a = np.zeros((T, 1, 4))
    a[:, 0, 3] = 0.1
    b = np.zeros((T, 2, 4))
    b[:, :, 3] = 0.1
    b[:, 0, 0] = np.linspace(2.0, 0.0, T)  # approaching: gap = x - 0.2
    b[:, 1, 0] = 5.0
    hit, first = phase_collides(a, b)
    gaps = b[:, 0, 0] - 0.2
    assert hit and first == int(np.argmax(gaps < 0))
    hit, first = phase_collides(a, b, margin=10.0)
    assert hit and first == 0
    b[:, 0, 0] = 3.0
    assert phase_collides(a, b) == (False, None)
    # static obstacle set
    assert phase_collides(a, np.array([[0.0, 0.0, 0.15, 0.1]])) == (True, 0)


@pytest.mark.parametrize("bad, err", [
    (np.zeros((3,)), ShapeError),
    (np.zeros((2, 3)), ShapeError),
    (np.zeros((0, 4)), ShapeError),
    (np.array([[0.0, 0.0, np.nan, 0.1]]), NonFiniteError),
    (np.array([[0.0, 0.0, 0.0, -0.1]]), OutOfRangeError),
    ("spheres", ShapeError),
])
def test_bad_input(bad, err):
    with pytest.raises(err):
        signed_distances(bad, A)
    with pytest.raises(InputError):
        min_clearance(A, bad)


def test_bad_batch_and_margin():
    with pytest.raises(ShapeError):
        signed_distances(np.zeros((3, 2, 4)), np.zeros((4, 2, 4)))
    with pytest.raises(ShapeError):
        phase_collides(np.zeros((3, 2, 4)), np.zeros((4, 2, 4)))
    with pytest.raises(ShapeError):
        phase_collides(A, B)  # not a trajectory
    with pytest.raises(InputError):
        spheres_collide(A, B, margin=np.nan)

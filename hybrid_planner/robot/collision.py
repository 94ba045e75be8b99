"""Sphere-sphere collision tests (pure numpy).

Sphere sets are arrays ``(..., N, 4)`` of ``(x, y, z, r)`` in one common frame (the world),
metres — as returned by :func:`hybrid_planner.robot.sphere_kinematics.sphere_positions`. Leading dimensions
``...`` (e.g. trajectory steps ``T``) broadcast between the two sets.

The thesis's collision test: two robots collide when any sphere of one intersects any
sphere of the other, i.e. some signed distance ``||c_a - c_b|| - r_a - r_b`` is below the
margin (:func:`spheres_collide`, :func:`phase_collides`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .._validate import as_array, check_range
from ..errors import OutOfRangeError, ShapeError

__all__ = [
    "ClosestPair",
    "check_spheres",
    "signed_distances",
    "closest_pair",
    "min_clearance",
    "spheres_collide",
    "phase_collides",
]


def check_spheres(name: str, spheres: ArrayLike, *, min_ndim: int = 2, max_ndim: int | None = None) -> np.ndarray:
    """Validate a sphere array ``(..., N, 4)``: finite, N >= 1, radii >= 0. Returns a float array."""
    arr = as_array(name, spheres)
    if arr.ndim < min_ndim or (max_ndim is not None and arr.ndim > max_ndim) or arr.shape[-1] != 4:
        want = "(N, 4)" if max_ndim == 2 else ("(T, N, 4)" if min_ndim == 3 and max_ndim == 3 else "(..., N, 4)")
        raise ShapeError(name, f"expected spheres of shape {want} (x, y, z, r) m, got {arr.shape}")
    if arr.shape[-2] == 0:
        raise ShapeError(name, f"needs at least one sphere, got shape {arr.shape}")
    if np.any(arr[..., 3] < 0):
        raise OutOfRangeError(name, f"radii (column 3) must be >= 0 m, got min {arr[..., 3].min():.6g}")
    return arr


def _pair(a, b, name_a: str = "a", name_b: str = "b") -> tuple[np.ndarray, np.ndarray]:
    A, B = check_spheres(name_a, a), check_spheres(name_b, b)
    try:
        np.broadcast_shapes(A.shape[:-2], B.shape[:-2])
    except ValueError:
        raise ShapeError(name_b, f"leading dimensions {B.shape[:-2]} do not broadcast with {name_a}'s {A.shape[:-2]}") from None
    return A, B


def _signed(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(..., Na, Nb) signed distances; coordinates are split into contiguous planes first
    (about 3x faster than differencing (..., Na, Nb, 3) arrays)."""
    Ac = np.ascontiguousarray(np.moveaxis(A, -1, 0))
    Bc = np.ascontiguousarray(np.moveaxis(B, -1, 0))
    d2 = np.square(Ac[0][..., :, None] - Bc[0][..., None, :])
    for k in (1, 2):
        d2 += np.square(Ac[k][..., :, None] - Bc[k][..., None, :])
    out = np.sqrt(d2, out=d2)
    out -= Ac[3][..., :, None]
    out -= Bc[3][..., None, :]
    return out


def signed_distances(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Signed distances ``(..., Na, Nb)`` m between every sphere of ``a (..., Na, 4)`` and ``b (..., Nb, 4)``.

    ``||c_a - c_b|| - r_a - r_b``; negative values are penetration depths.
    """
    A, B = _pair(a, b)
    return _signed(A, B)


@dataclass(frozen=True)
class ClosestPair:
    """The closest sphere pair of two sets (arrays over the leading dimensions for batched input).

    Attributes:
        distance: signed distance (m), () or (...,).
        index_a, index_b: sphere indices into ``a`` and ``b``, int, () or (...,).
        point_a, point_b: closest surface points (3,) or (..., 3) m: on the surface of sphere
            ``index_a`` towards ``b``'s centre, and vice versa (for penetrating spheres they
            lie inside the other sphere; for coincident centres the +x direction is used).
    """

    distance: np.ndarray | float
    index_a: np.ndarray | int
    index_b: np.ndarray | int
    point_a: np.ndarray
    point_b: np.ndarray


def closest_pair(a: ArrayLike, b: ArrayLike) -> ClosestPair:
    """The pair of spheres with the least signed distance, for ``a (..., Na, 4)`` and ``b (..., Nb, 4)``."""
    A, B = _pair(a, b)
    lead = np.broadcast_shapes(A.shape[:-2], B.shape[:-2])
    A = np.broadcast_to(A, lead + A.shape[-2:])
    B = np.broadcast_to(B, lead + B.shape[-2:])
    D = _signed(A, B)
    nb = D.shape[-1]
    flat = np.argmin(D.reshape(lead + (-1,)), axis=-1)
    ia, ib = np.divmod(flat, nb)
    sa = np.take_along_axis(A, ia[..., None, None], axis=-2)[..., 0, :]
    sb = np.take_along_axis(B, ib[..., None, None], axis=-2)[..., 0, :]
    dist = np.take_along_axis(D.reshape(lead + (-1,)), flat[..., None], axis=-1)[..., 0]
    v = sb[..., :3] - sa[..., :3]
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    u = np.where(n > 1e-12, v / np.where(n > 1e-12, n, 1.0), np.array([1.0, 0.0, 0.0]))
    pa = sa[..., :3] + sa[..., 3:4] * u
    pb = sb[..., :3] - sb[..., 3:4] * u
    if lead == ():
        return ClosestPair(float(dist), int(ia), int(ib), pa, pb)
    return ClosestPair(dist, ia, ib, pa, pb)


def min_clearance(a: ArrayLike, b: ArrayLike) -> float | np.ndarray:
    """Least signed distance (m) between the sets: a float, or (...,) for batched input."""
    A, B = _pair(a, b)
    d = _signed(A, B).min(axis=(-2, -1))
    return float(d) if np.ndim(d) == 0 else d


def spheres_collide(a: ArrayLike, b: ArrayLike, margin: float = 0.0) -> bool | np.ndarray:
    """True where any sphere pair is closer than ``margin`` (m): signed distance < margin.

    ``margin`` > 0 demands clearance; ``margin`` < 0 tolerates that much penetration.
    Returns a bool, or (...,) bool for batched input.
    """
    m = check_range("margin", margin)
    d = min_clearance(a, b)
    return bool(d < m) if np.ndim(d) == 0 else np.asarray(d) < m


def phase_collides(traj_a: ArrayLike, traj_b: ArrayLike, margin: float = 0.0) -> tuple[bool, int | None]:
    """Whether two sphere trajectories collide at any step, and the first such step.

    Args:
        traj_a: (T, Na, 4) spheres per step.
        traj_b: (T, Nb, 4) spheres per step (same T), or (Nb, 4) for a static set.
        margin: as in :func:`spheres_collide`.

    Returns:
        (collides, first colliding step or None).
    """
    A = check_spheres("traj_a", traj_a, min_ndim=3, max_ndim=3)
    B = check_spheres("traj_b", traj_b, min_ndim=2, max_ndim=3)
    if B.ndim == 3 and B.shape[0] != A.shape[0]:
        raise ShapeError("traj_b", f"expected {A.shape[0]} steps like traj_a, got shape {B.shape}")
    hit = np.atleast_1d(spheres_collide(A, B, margin))
    if not np.any(hit):
        return False, None
    return True, int(np.argmax(hit))

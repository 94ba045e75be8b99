"""Exact link-mesh distances through coal: the actuated robot against a second (ghost) robot,
sphere obstacles or a box (the static bar).

The actuated robot stands at the world origin. The second robot is placed by an affine map
of world points, :func:`apply_placement` — the **one** implementation of the ghost placement
in the library (``hybrid_planner.scenes`` imports it):

* ``"mirror_x"`` — the thesis: ``(x, y, z) -> (x_offset - x, y, z)``, a reflection. No rigid
  robot can stand there; each ghost link is a reflected copy of its mesh (vertices ``x -> -x``,
  face winding flipped) placed by the proper rigid transform ``A R S``, ``A t + b``
  (``S = diag(-1, 1, 1)``), so that ``A (R v + t) + b = (A R S)(S v) + (A t + b)``.
* ``"rotate_180"`` — ``(x, y, z) -> (x_offset - x, -y, z)``, a rotation about z by 180°
  (a real Panda can stand there).
* a (4, 4) array — any orthogonal affine map (reflections handled like ``mirror_x``).

Geometry (``geometry=``): ``"convex"`` (default) uses each link's convex hull — signed
distances, penetration depth when negative, and a sphere or box fully inside a link counts as
a collision; the Panda's collision meshes *are* convex except ``panda_link6`` (hull 7 % larger).
``"mesh"`` uses the triangle meshes as BVHs — exact surface distances, clamped at 0 on contact,
but an obstacle entirely inside a link is not detected.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .._validate import as_array, check_choice, check_range
from ..errors import InputError, OutOfRangeError, ShapeError, UnknownNameError
from .meshes import link_collision_meshes
from .model import RobotModel

__all__ = [
    "PLACEMENTS",
    "GEOMETRIES",
    "placement_matrix",
    "apply_placement",
    "apply_placement_spheres",
    "MeshDistanceResult",
    "MeshDistanceChecker",
]

#: Named placements of the second robot.
PLACEMENTS: tuple[str, ...] = ("mirror_x", "rotate_180")
#: Link geometry used by coal.
GEOMETRIES: tuple[str, ...] = ("convex", "mesh")

_S = np.diag([-1.0, 1.0, 1.0])  # the reflection used to build mirrored meshes


# ============================================================================ placement
def placement_matrix(placement: str | ArrayLike, x_offset: float = 1.0) -> np.ndarray:
    """The (4, 4) affine map ``[A b; 0 1]`` of world points for ``placement``.

    Args:
        placement: ``"mirror_x"`` (``(x_offset - x, y, z)``), ``"rotate_180"``
            (``(x_offset - x, -y, z)``) or a (4, 4) array with an orthogonal 3x3 block.
        x_offset: m, the x shift of the named placements (thesis: 1 m).
    """
    if isinstance(placement, str):
        check_choice("placement", placement, PLACEMENTS + ("generic (4, 4) array",))
        x0 = check_range("x_offset", x_offset)
        M = np.eye(4)
        M[0, 0] = -1.0
        if placement == "rotate_180":
            M[1, 1] = -1.0
        M[0, 3] = x0
        return M
    M = as_array("placement", placement)
    if M.shape != (4, 4):
        raise UnknownNameError("placement", f"expected one of {', '.join(map(repr, PLACEMENTS))} or a (4, 4) array, got shape {M.shape}")
    A = M[:3, :3]
    if not np.allclose(M[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9) or not np.allclose(A.T @ A, np.eye(3), atol=1e-6):
        raise OutOfRangeError("placement", "a (4, 4) placement needs an orthogonal 3x3 block (rotation or reflection) and last row (0, 0, 0, 1)")
    return M.copy()


def apply_placement(points: ArrayLike, placement: str | ArrayLike, x_offset: float = 1.0) -> np.ndarray:
    """Map world points ``(..., 3)`` m of the recorded second robot to where it stands.

    ``apply_placement(p, "mirror_x")`` is ``(1 - x, y, z)``; ``"rotate_180"`` is ``(1 - x, -y, z)``.
    """
    P = as_array("points", points)
    if P.ndim < 1 or P.shape[-1] != 3:
        raise ShapeError("points", f"expected shape (..., 3) m, got {P.shape}")
    M = placement_matrix(placement, x_offset)
    return P @ M[:3, :3].T + M[:3, 3]


def apply_placement_spheres(spheres: ArrayLike, placement: str | ArrayLike, x_offset: float = 1.0) -> np.ndarray:
    """Map sphere arrays ``(..., N, 4)`` (x, y, z, r): centres by :func:`apply_placement`, radii kept."""
    S = as_array("spheres", spheres)
    if S.ndim < 2 or S.shape[-1] != 4:
        raise ShapeError("spheres", f"expected shape (..., N, 4) (x, y, z, r), got {S.shape}")
    out = S.copy()
    out[..., :3] = apply_placement(S[..., :3], placement, x_offset)
    return out


# ============================================================================ results
@dataclass(frozen=True)
class MeshDistanceResult:
    """Least distance between the actuated robot and an obstacle set, at one configuration.

    Attributes:
        distance: m; signed (negative = penetration) with ``geometry="convex"``, >= 0 with ``"mesh"``.
        link_a: link of the actuated robot that is closest.
        link_b: link of the second robot, or ``"sphere[i]"`` / ``"box"``.
        point_a, point_b: (3,) m, closest points in the world frame.
        collides: ``distance <= 0``.
        pairs_checked: exact coal queries run (the rest were pruned by bounding spheres).
        seconds: wall time of the query.
    """

    distance: float
    link_a: str
    link_b: str
    point_a: np.ndarray
    point_b: np.ndarray
    collides: bool
    pairs_checked: int
    seconds: float


# ============================================================================ checker
def _coal_shape(vertices: np.ndarray, faces: np.ndarray, geometry: str):
    import coal

    bvh = coal.BVHModelOBBRSS()
    bvh.beginModel(len(faces), len(vertices))
    bvh.addVertices(np.ascontiguousarray(vertices, dtype=np.float64))
    bvh.addTriangles(np.ascontiguousarray(faces, dtype=np.int64))
    bvh.endModel()
    if geometry == "mesh":
        return bvh
    bvh.buildConvexHull(True, "Qt")
    return bvh.convex


@dataclass(frozen=True)
class _LinkSet:
    names: tuple[str, ...]
    shapes: tuple  # coal geometries in the (possibly reflected) link frame
    centers: np.ndarray  # (L, 3) bounding-sphere centres in that frame
    radii: np.ndarray  # (L,)


def _link_set(robot: RobotModel, geometry: str, reflect: bool, links=None) -> _LinkSet:
    meshes = link_collision_meshes(robot)
    names = tuple(meshes) if links is None else tuple(links)
    for n in names:
        if n not in meshes:
            raise UnknownNameError("links", f"link {n!r} has no collision geometry; links: {', '.join(meshes)}")
    shapes, cs, rs = [], [], []
    for n in names:
        V = np.asarray(meshes[n].vertices, dtype=float)
        F = np.asarray(meshes[n].faces, dtype=np.int64)
        if reflect:
            V, F = V @ _S.T, F[:, ::-1]
        shapes.append(_coal_shape(V, F, geometry))
        c = 0.5 * (V.min(axis=0) + V.max(axis=0))
        cs.append(c)
        rs.append(float(np.max(np.linalg.norm(V - c, axis=1))) + 1e-9)
    return _LinkSet(names, tuple(shapes), np.array(cs), np.array(rs))


class MeshDistanceChecker:
    """Exact (coal) distances between the actuated robot's link meshes and obstacles.

    Args:
        robot: the actuated robot (base at the world origin, identity rotation).
        second: the second robot's model (default: ``robot``); ``None`` placement disables it.
        placement: ``"mirror_x"`` (thesis), ``"rotate_180"``, a (4, 4) array, or ``None``.
        x_offset: m, shift of the named placements.
        geometry: ``"convex"`` (default, signed) or ``"mesh"`` (BVH); see the module docstring.
        links_a, links_b: restrict the links used (default: every link with collision geometry).
        check_limits: reject joint values outside the position limits.
    """

    def __init__(self, robot: RobotModel, second: RobotModel | None = None, *,
                 placement: str | ArrayLike | None = "mirror_x", x_offset: float = 1.0, geometry: str = "convex",
                 links_a: Sequence[str] | None = None, links_b: Sequence[str] | None = None,
                 check_limits: bool = True):
        import coal

        self._coal = coal
        self.robot = robot
        self.geometry = check_choice("geometry", geometry, GEOMETRIES)
        self.check_limits = bool(check_limits)
        self.links_a = _link_set(robot, self.geometry, False, links_a)
        self.second = None
        self.placement = None if placement is None else placement_matrix(placement, x_offset)
        self.placement_name = placement if isinstance(placement, str) or placement is None else "matrix"
        if self.placement is not None:
            self.second = robot if second is None else second
            self._reflect = bool(np.linalg.det(self.placement[:3, :3]) < 0)
            self.links_b = _link_set(self.second, self.geometry, self._reflect, links_b)
        self._request = coal.DistanceRequest()

    # ------------------------------------------------------------------ poses
    def _poses_a(self, q) -> np.ndarray:
        """(T, L, 4, 4) world transforms of the actuated robot's links."""
        return self.robot.frame_transforms(np.atleast_2d(q), list(self.links_a.names), check_limits=self.check_limits)

    @property
    def reflected(self) -> bool:
        """True when the placement is a reflection (the ghost's link shapes are mirrored copies)."""
        return bool(self.second is not None and self._reflect)

    def ghost_link_transforms(self, q_b: ArrayLike) -> np.ndarray:
        """Proper rigid world transforms (T, L, 4, 4) of the second robot's link shapes.

        ``q_b``: (7,) or (T, 7) rad, its recorded joints. The shapes are the link meshes,
        reflected by ``S = diag(-1, 1, 1)`` when :attr:`reflected`; each transform has a
        rotation block of determinant +1. Link order: ``self.links_b.names``.
        """
        qb = self.second.check_q(q_b, "q_b", check_limits=self.check_limits) if self.second is not None else None
        return self._poses_b(qb)

    def _poses_b(self, q) -> np.ndarray:
        """(T, L, 4, 4) placed transforms of the second robot's (possibly reflected) link shapes."""
        if self.second is None:
            raise InputError("placement", "this checker has no second robot (placement=None)")
        T = self.second.frame_transforms(np.atleast_2d(q), list(self.links_b.names), check_limits=self.check_limits)
        M = self.placement
        assert M is not None  # set with the second robot
        out = np.empty_like(T)
        A = M[:3, :3] @ T[..., :3, :3]
        out[..., :3, :3] = A @ _S if self._reflect else A
        out[..., :3, 3] = T[..., :3, 3] @ M[:3, :3].T + M[:3, 3]
        out[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
        return out

    def _tf(self, T: np.ndarray):
        return self._coal.Transform3s(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))

    # ------------------------------------------------------------------ core
    def _min_pair(self, Ta: np.ndarray, shapes_b, Tb: list, centers_b: np.ndarray, radii_b: np.ndarray):
        """Least distance between links A (poses ``Ta (La, 4, 4)``) and shapes B with world transforms
        ``Tb`` and world bounding spheres; pairs are visited by increasing bounding-sphere bound."""
        coal = self._coal
        ca = np.einsum("lij,lj->li", Ta[:, :3, :3], self.links_a.centers) + Ta[:, :3, 3]
        lb = (np.linalg.norm(ca[:, None] - centers_b[None], axis=-1)
              - self.links_a.radii[:, None] - radii_b[None])
        order = np.argsort(lb, axis=None)
        nb = lb.shape[1]
        best: tuple[float, int, int, np.ndarray | None, np.ndarray | None] = (np.inf, -1, -1, None, None)
        tfa: list = [None] * len(Ta)
        checked = 0
        for flat in order:
            i, j = divmod(int(flat), nb)
            if lb[i, j] >= best[0]:
                break
            if tfa[i] is None:
                tfa[i] = self._tf(Ta[i])
            res = coal.DistanceResult()
            d = coal.distance(self.links_a.shapes[i], tfa[i], shapes_b[j], Tb[j], self._request, res)
            checked += 1
            if d < best[0]:
                best = (float(d), i, j, np.array(res.getNearestPoint1()), np.array(res.getNearestPoint2()))
        return best, checked

    def distance_to_robot(self, q_a: ArrayLike, q_b: ArrayLike) -> MeshDistanceResult:
        """Least link-link distance between the actuated robot at ``q_a (7,)`` rad and the placed
        second robot at ``q_b (7,)`` rad (its recorded joints, before placement)."""
        t0 = time.perf_counter()
        qa = self.robot.check_q(q_a, "q_a", check_limits=self.check_limits)
        if qa.ndim != 1:
            raise ShapeError("q_a", f"expected one configuration ({self.robot.nq},); use phase_min_distances for (T, 7)")
        if self.second is None:
            raise InputError("placement", "this checker has no second robot (placement=None)")
        qb = self.second.check_q(q_b, "q_b", check_limits=self.check_limits)
        if qb.ndim != 1:
            raise ShapeError("q_b", f"expected one configuration ({self.second.nq},)")
        return self._robot_step(self._poses_a(qa)[0], self._poses_b(qb)[0], t0)

    def _robot_step(self, Ta: np.ndarray, Tb: np.ndarray, t0: float) -> MeshDistanceResult:
        cb = np.einsum("lij,lj->li", Tb[:, :3, :3], self.links_b.centers) + Tb[:, :3, 3]
        (d, i, j, pa, pb), n = self._min_pair(Ta, self.links_b.shapes, [self._tf(T) for T in Tb], cb, self.links_b.radii)
        return MeshDistanceResult(d, self.links_a.names[i], self.links_b.names[j], pa, pb, bool(d <= 0.0), n,
                                  time.perf_counter() - t0)

    def phase_results(self, q_a: ArrayLike, q_b: ArrayLike) -> list[MeshDistanceResult]:
        """:meth:`distance_to_robot` for every step of trajectories ``q_a, q_b: (T, 7)`` rad."""
        qa = self.robot.check_q(q_a, "q_a", check_limits=self.check_limits)
        if self.second is None:
            raise InputError("placement", "this checker has no second robot (placement=None)")
        qb = self.second.check_q(q_b, "q_b", check_limits=self.check_limits)
        qa, qb = np.atleast_2d(qa), np.atleast_2d(qb)
        if qa.shape[0] != qb.shape[0]:
            raise ShapeError("q_b", f"expected {qa.shape[0]} steps like q_a, got {qb.shape[0]}")
        TA, TB = self._poses_a(qa), self._poses_b(qb)
        out = []
        for t in range(qa.shape[0]):
            out.append(self._robot_step(TA[t], TB[t], time.perf_counter()))
        return out

    def phase_min_distances(self, q_a: ArrayLike, q_b: ArrayLike) -> np.ndarray:
        """Least link-link distance (T,) m per step of trajectories ``q_a, q_b: (T, 7)`` rad."""
        return np.array([r.distance for r in self.phase_results(q_a, q_b)])

    def phase_collides(self, q_a: ArrayLike, q_b: ArrayLike, margin: float = 0.0) -> tuple[bool, int | None]:
        """(any step with distance < ``margin`` (or contact at 0), first such step or None)."""
        m = check_range("margin", margin)
        d = self.phase_min_distances(q_a, q_b)
        hit = (d < m) | (d <= 0.0)
        return (True, int(np.argmax(hit))) if np.any(hit) else (False, None)

    # ------------------------------------------------------------------ static obstacles
    def _single_q(self, q_a) -> np.ndarray:
        qa = self.robot.check_q(q_a, "q_a", check_limits=self.check_limits)
        if qa.ndim != 1:
            raise ShapeError("q_a", f"expected one configuration ({self.robot.nq},)")
        return self._poses_a(qa)[0]

    def distance_to_spheres(self, q_a: ArrayLike, spheres: ArrayLike) -> MeshDistanceResult:
        """Least distance between the robot at ``q_a (7,)`` rad and sphere obstacles ``(N, 4)``
        (x, y, z, r) m in the world frame; ``link_b`` is ``"sphere[i]"``."""
        t0 = time.perf_counter()
        S = as_array("spheres", spheres)
        if S.ndim == 1 and S.shape == (4,):
            S = S[None]
        if S.ndim != 2 or S.shape[1] != 4 or len(S) == 0:
            raise ShapeError("spheres", f"expected shape (N, 4) (x, y, z, r) m, got {S.shape}")
        if np.any(S[:, 3] <= 0):
            raise OutOfRangeError("spheres", "radii (column 3) must be > 0 m")
        Ta = self._single_q(q_a)
        coal = self._coal
        shapes = [coal.Sphere(float(r)) for r in S[:, 3]]
        tfs = [coal.Transform3s(np.eye(3), np.ascontiguousarray(c)) for c in S[:, :3]]
        (d, i, j, pa, pb), n = self._min_pair(Ta, shapes, tfs, S[:, :3].copy(), S[:, 3].copy())
        return MeshDistanceResult(d, self.links_a.names[i], f"sphere[{j}]", pa, pb, bool(d <= 0.0), n,
                                  time.perf_counter() - t0)

    def distance_to_box(self, q_a: ArrayLike, center: ArrayLike, half_extents: ArrayLike,
                        rotation: ArrayLike | None = None) -> MeshDistanceResult:
        """Least distance between the robot at ``q_a (7,)`` rad and a box (e.g. the static bar).

        Args:
            center: (3,) m, world frame.
            half_extents: (3,) m, each > 0, along the box axes.
            rotation: (3, 3) world rotation of the box axes (default identity).
        """
        t0 = time.perf_counter()
        c = as_array("center", center, (3,))
        h = as_array("half_extents", half_extents, (3,))
        if np.any(h <= 0):
            raise OutOfRangeError("half_extents", f"must all be > 0 m, got {h.tolist()}")
        R = np.eye(3) if rotation is None else as_array("rotation", rotation, (3, 3))
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise OutOfRangeError("rotation", "must be a proper rotation matrix")
        Ta = self._single_q(q_a)
        coal = self._coal
        box = coal.Box(*(2.0 * h))
        tf = coal.Transform3s(np.ascontiguousarray(R), np.ascontiguousarray(c))
        (d, i, _j, pa, pb), n = self._min_pair(Ta, [box], [tf], c[None].copy(), np.array([np.linalg.norm(h)]))
        return MeshDistanceResult(d, self.links_a.names[i], "box", pa, pb, bool(d <= 0.0), n, time.perf_counter() - t0)

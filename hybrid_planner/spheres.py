"""Collision spheres: a sphere model per robot, its fit to the URDF's collision meshes, and
fast batched forward kinematics of the sphere centres.

A :class:`SphereModel` holds ``S`` spheres, each fixed in one link frame: ``links[s]`` names
the frame, ``centers_link[s]`` (m) is the centre in that frame and ``radii[s]`` (m) the radius.
The shipped Panda set (``hybrid_planner/data/panda_spheres.json``, 61 spheres, counts of
:data:`PANDA_SPHERE_COUNTS`) is fitted by :func:`fit_spheres` to pybullet_data's collision
meshes; ``tests/test_spheres.py`` proves every mesh vertex and a dense surface sample lie
inside the spheres of their own link (within 5 mm; in practice under 1 mm).

World sphere arrays are ``(..., S, 4)``: ``(x, y, z, r)`` in the world frame, metres — the
layout of the thesis's dataset columns and of :mod:`hybrid_planner.collision`.

Refit (deterministic for a seed)::

    python -m hybrid_planner.spheres --out hybrid_planner/data/panda_spheres.json
    python -m hybrid_planner.spheres --urdf my.urdf --package-dir meshes/.. --counts link_a=4,link_b=6 --out my.json
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib.resources
import json
import os
import time
import weakref
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import pinocchio as pin

from ._validate import as_array, check_positive_int, check_range, rng_from
from .errors import InputError, OutOfRangeError, ShapeError, UnknownNameError
from .robot import RobotModel

__all__ = [
    "SphereModel",
    "FitConfig",
    "PANDA_SPHERE_COUNTS",
    "SPHERE_MODELS",
    "load_sphere_model",
    "link_collision_meshes",
    "fit_spheres",
    "fit_report",
    "report_table",
    "sphere_positions",
    "sphere_jacobians",
    "sphere_point_jacobians",
    "outside_distances",
    "outside_mesh",
    "winding_numbers",
    "sample_surface",
    "main_fit",
]

#: Spheres per Panda link (cuRobo's distribution; 61 in all), keyed by link frame name.
PANDA_SPHERE_COUNTS: dict[str, int] = {
    "panda_link0": 2,
    "panda_link1": 4,
    "panda_link2": 4,
    "panda_link3": 4,
    "panda_link4": 4,
    "panda_link5": 13,
    "panda_link6": 3,
    "panda_link7": 5,
    "panda_hand": 18,
    "panda_leftfinger": 2,
    "panda_rightfinger": 2,
}

#: Sphere model name -> data file shipped in ``hybrid_planner/data``.
SPHERE_MODELS: dict[str, str] = {"panda": "panda_spheres.json"}

_FORMAT = "hybrid_planner.spheres/1"


# ============================================================================ the model
@dataclass(frozen=True, eq=False)
class SphereModel:
    """Spheres fixed in link frames.

    Attributes:
        links: (S,) link / frame name of each sphere, in order.
        centers_link: (S, 3) m, each centre in its link's frame.
        radii: (S,) m, each > 0.
        name: a label (e.g. ``"panda"``).
        metadata: free-form provenance (fit parameters, coverage); not compared.
    """

    links: tuple[str, ...]
    centers_link: np.ndarray
    radii: np.ndarray
    name: str = "spheres"
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        if isinstance(self.links, str) or not all(isinstance(n, str) and n for n in self.links):
            raise InputError("links", "expected a sequence of non-empty link names, one per sphere")
        links = tuple(self.links)
        if len(links) == 0:
            raise ShapeError("links", "a sphere model needs at least one sphere")
        c = as_array("centers_link", self.centers_link, (len(links), 3)).copy()
        r = as_array("radii", self.radii, (len(links),)).copy()
        if np.any(r <= 0):
            raise OutOfRangeError("radii", f"every radius must be > 0 m, got min {r.min():.6g}")
        if not isinstance(self.name, str):
            raise InputError("name", f"expected a string, got {type(self.name).__name__}")
        c.setflags(write=False)
        r.setflags(write=False)
        object.__setattr__(self, "links", links)
        object.__setattr__(self, "centers_link", c)
        object.__setattr__(self, "radii", r)
        object.__setattr__(self, "metadata", dict(self.metadata or {}))
        object.__setattr__(self, "_hash", hash((links, self.name, c.tobytes(), r.tobytes())))

    # ------------------------------------------------------------------ identity
    def __eq__(self, other) -> bool:
        if not isinstance(other, SphereModel):
            return NotImplemented
        return (self.links == other.links and self.name == other.name
                and np.array_equal(self.centers_link, other.centers_link) and np.array_equal(self.radii, other.radii))

    def __hash__(self) -> int:
        return self._hash

    # ------------------------------------------------------------------ views
    @property
    def n_spheres(self) -> int:
        """Number of spheres ``S``."""
        return len(self.links)

    @property
    def link_names(self) -> tuple[str, ...]:
        """Unique link names in order of first appearance."""
        return tuple(dict.fromkeys(self.links))

    def indices_of(self, link: str) -> np.ndarray:
        """Indices (int array) of the spheres of ``link``; unknown links raise :class:`UnknownNameError`."""
        if link not in self.link_names:
            raise UnknownNameError("link", f"no spheres on {link!r}; links: {', '.join(self.link_names)}")
        return np.flatnonzero(np.array(self.links) == link)

    def counts(self) -> dict[str, int]:
        """Spheres per link, in link order."""
        return {n: int(np.sum(np.array(self.links) == n)) for n in self.link_names}

    def subset(self, links: Sequence[str]) -> "SphereModel":
        """The spheres of the given links only (same order as in this model)."""
        idx = np.concatenate([self.indices_of(n) for n in links])
        idx.sort()
        return SphereModel(tuple(self.links[i] for i in idx), self.centers_link[idx], self.radii[idx],
                           self.name, dict(self.metadata))

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict:
        """A JSON-ready dict (format ``hybrid_planner.spheres/1``)."""
        return {
            "format": _FORMAT,
            "name": self.name,
            "n_spheres": self.n_spheres,
            "spheres": [
                {"link": l, "center": [float(x) for x in c], "radius": float(r)}
                for l, c, r in zip(self.links, self.centers_link, self.radii)
            ],
            "metadata": self.metadata,
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> "SphereModel":
        """Inverse of :meth:`to_dict`; malformed input raises :class:`InputError`."""
        if not isinstance(d, Mapping) or "spheres" not in d:
            raise InputError("spheres", "expected a dict with a 'spheres' list")
        fmt = d.get("format", _FORMAT)
        if fmt != _FORMAT:
            raise InputError("format", f"unsupported sphere file format {fmt!r}; expected {_FORMAT!r}")
        try:
            links = tuple(str(s["link"]) for s in d["spheres"])
            centers = [s["center"] for s in d["spheres"]]
            radii = [s["radius"] for s in d["spheres"]]
        except (KeyError, TypeError) as exc:
            raise InputError("spheres", f"each sphere needs 'link', 'center' and 'radius' ({exc!r})") from None
        return cls(links, np.asarray(centers, dtype=float).reshape(len(links), 3), radii,
                   str(d.get("name", "spheres")), dict(d.get("metadata", {})))

    def save_json(self, path: str | os.PathLike) -> None:
        """Write :meth:`to_dict` as JSON, atomically (temporary file + rename)."""
        from ._atomic import atomic_open

        with atomic_open(path, "w") as f:
            json.dump(self.to_dict(), f, indent=1)
            f.write("\n")

    @classmethod
    def load_json(cls, path: str | os.PathLike) -> "SphereModel":
        """Read a file written by :meth:`save_json`."""
        with open(path) as f:
            return cls.from_dict(json.load(f))

    def check_robot(self, robot: RobotModel) -> None:
        """Raise :class:`UnknownNameError` if a sphere's link is not a frame of ``robot``."""
        for n in self.link_names:
            robot.frame_id(n)


@functools.lru_cache(maxsize=None)
def load_sphere_model(name: str = "panda") -> SphereModel:
    """The shipped sphere model ``name`` (cached); unknown names list the valid ones."""
    if name not in SPHERE_MODELS:
        raise UnknownNameError("name", f"unknown sphere model {name!r}; valid names: {', '.join(SPHERE_MODELS)}")
    res = importlib.resources.files("hybrid_planner").joinpath("data", SPHERE_MODELS[name])
    with res.open("r") as f:
        return SphereModel.from_dict(json.load(f))


# ============================================================================ meshes
def _geometry_mesh(geom_obj):
    """A trimesh of one Pinocchio GeometryObject in its own (geometry) frame, scaled."""
    import coal
    import trimesh

    g = geom_obj.geometry
    path = getattr(geom_obj, "meshPath", "")
    scale = np.asarray(getattr(geom_obj, "meshScale", np.ones(3)), dtype=float)
    if isinstance(g, coal.Box):
        return trimesh.creation.box(extents=2.0 * np.asarray(g.halfSide))
    if isinstance(g, coal.Sphere):
        return trimesh.creation.icosphere(subdivisions=2, radius=g.radius)
    if isinstance(g, coal.Capsule):
        return trimesh.creation.capsule(height=2.0 * g.halfLength, radius=g.radius, count=[32, 16])
    if isinstance(g, coal.Cylinder):
        return trimesh.creation.cylinder(radius=g.radius, height=2.0 * g.halfLength, sections=32)
    if path and os.path.isfile(path):
        m = trimesh.load(path, force="mesh")
        m.merge_vertices()
        m.apply_scale(scale) if np.allclose(scale, scale[0]) else m.apply_transform(np.diag([*scale, 1.0]))
        return m
    if isinstance(g, coal.BVHModelBase):  # already scaled by Pinocchio's loader
        V = np.array([g.vertex(i) for i in range(g.num_vertices)], dtype=float)
        tris = (g.tri_indices(i) for i in range(g.num_tris))
        F = np.array([[t[0], t[1], t[2]] for t in tris], dtype=np.int64)
        return trimesh.Trimesh(V, F, process=True)
    raise InputError("collision_model", f"geometry {geom_obj.name!r} of type {type(g).__name__} is not supported")


def link_collision_meshes(robot: RobotModel) -> dict:
    """Collision meshes of ``robot`` expressed in their link frames.

    Each ``GeometryObject`` is attached to a frame (``parentFrame``) with a placement relative
    to its parent joint; the mesh is moved into the frame by ``frame.placement^-1 * placement``.
    Several geometries on one link are concatenated.

    Returns:
        link frame name -> ``trimesh.Trimesh`` (vertices in m, link frame), in kinematic order.
    """
    import trimesh

    parts: dict[str, list] = {}
    model = robot.model
    for go in robot.collision_model.geometryObjects:
        frame = model.frames[go.parentFrame]
        if frame.parentJoint != go.parentJoint:  # frame on another joint: fall back to joint-relative
            frame = None
        m = _geometry_mesh(go).copy()
        M = go.placement if frame is None else frame.placement.inverse() * go.placement
        m.apply_transform(M.homogeneous)
        name = model.frames[go.parentFrame].name if frame is not None else model.names[go.parentJoint]
        parts.setdefault(name, []).append(m)
    out = {}
    for name, ms in parts.items():
        out[name] = ms[0] if len(ms) == 1 else trimesh.util.concatenate(ms)
    return out


def sample_surface(mesh, n: int, seed=0) -> np.ndarray:
    """``n`` points (n, 3) uniformly on the surface of a trimesh (area-weighted, seeded)."""
    n = check_positive_int("n", n)
    rng = rng_from(seed)
    tri = mesh.vertices[mesh.faces]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    face = rng.choice(len(area), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    t = tri[face]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def outside_distances(points: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Distance (P,) m of each point outside the union of spheres (<= 0 inside).

    ``min_k ||p - c_k|| - r_k`` for points (P, 3), centres (K, 3), radii (K,), one frame.
    """
    d = np.linalg.norm(points[:, None, :] - centers[None, :, :], axis=-1) - radii[None, :]
    return d.min(axis=1)


# ============================================================================ fitting
@dataclass(frozen=True)
class FitConfig:
    """Parameters of :func:`fit_spheres`.

    Attributes:
        surface_samples: surface points per link used by the optimisation (plus every vertex).
        cover_samples: extra surface points per link that the final exact cover includes.
        restarts: independent seeded initialisations per link; the least outside volume wins.
        objective: ``"outside_volume"`` (minimise the sphere volume outside the mesh, after a
            ``sum r^3`` warm start) or ``"sum_r3"`` (minimise ``sum r^3`` only; faster).
        volume_points: Monte-Carlo points per link for the outside-volume objective.
        penalty_rounds: weights of the coverage penalty in successive L-BFGS rounds.
        max_iter: L-BFGS iterations per round.
        eval_samples: surface points per link for the coverage check of the report (fresh seed).
        volume_samples: Monte-Carlo points per link for the sphere-union volume of the report.
    """

    surface_samples: int = 4000
    cover_samples: int = 40000
    restarts: int = 3
    objective: str = "outside_volume"
    volume_points: int = 30000
    penalty_rounds: tuple[float, ...] = (1e4, 1e6)
    max_iter: int = 300
    eval_samples: int = 20000
    volume_samples: int = 200000

    def __post_init__(self):
        for f in ("surface_samples", "cover_samples", "restarts", "volume_points", "max_iter", "eval_samples", "volume_samples"):
            check_positive_int(f, getattr(self, f))
        if self.objective not in ("outside_volume", "sum_r3"):
            raise UnknownNameError("objective", f"unknown value {self.objective!r}; valid choices: 'outside_volume', 'sum_r3'")
        rounds = tuple(float(check_range("penalty_rounds", w, 0.0, lo_open=True)) for w in self.penalty_rounds)
        if not rounds:
            raise OutOfRangeError("penalty_rounds", "needs at least one weight")
        object.__setattr__(self, "penalty_rounds", rounds)

    def to_dict(self) -> dict:
        return {f: (list(v) if isinstance(v, tuple) else v) for f, v in self.__dict__.items()}


def winding_numbers(mesh, points: np.ndarray, chunk: int = 2000) -> np.ndarray:
    """Generalised winding numbers (P,) of ``points (P, 3)`` w.r.t. a triangle mesh (same frame).

    About 1 inside a closed, outward-oriented mesh and 0 outside (robust to small holes;
    Van Oosterom-Strackee solid angles).
    """
    tri = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]  # (F, 3, 3)
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        x = points[s:s + chunk, None, None, :]
        v = tri[None] - x  # (n, F, 3, 3)
        a, b, c = v[:, :, 0], v[:, :, 1], v[:, :, 2]
        la, lb, lc = (np.linalg.norm(w, axis=-1) for w in (a, b, c))
        det = np.einsum("...i,...i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("...i,...i", a, b) * lc + np.einsum("...i,...i", b, c) * la
               + np.einsum("...i,...i", c, a) * lb)
        out[s:s + chunk] = np.arctan2(det, den).sum(axis=1) / (2.0 * np.pi)
    return out


def outside_mesh(mesh, points: np.ndarray) -> np.ndarray:
    """Bool (P,): points (P, 3) outside a link mesh (face half-spaces when the mesh is convex,
    else generalised winding number < 1/2)."""
    if mesh.is_watertight and mesh.is_convex:
        n = np.asarray(mesh.face_normals)
        d = np.einsum("fi,fi->f", n, np.asarray(mesh.vertices)[np.asarray(mesh.faces)[:, 0]])
        out = np.zeros(len(points), dtype=bool)
        for s in range(0, len(points), 20000):
            out[s:s + 20000] = np.any(points[s:s + 20000] @ n.T - d > 0.0, axis=1)
        return out
    return winding_numbers(mesh, points) < 0.5


def _kmeans(points: np.ndarray, k: int, rng: np.random.Generator, iters: int = 30) -> np.ndarray:
    """Seeded k-means++ + Lloyd: (k, 3) centres."""
    n = len(points)
    centers = np.empty((k, 3))
    centers[0] = points[rng.integers(n)]
    d2 = np.sum((points - centers[0]) ** 2, axis=1)
    for i in range(1, k):
        p = d2 / d2.sum() if d2.sum() > 0 else None
        centers[i] = points[rng.choice(n, p=p)]
        d2 = np.minimum(d2, np.sum((points - centers[i]) ** 2, axis=1))
    for _ in range(iters):
        lab = np.argmin(np.sum((points[:, None] - centers[None]) ** 2, axis=2), axis=1)
        for i in range(k):
            sel = points[lab == i]
            if len(sel):
                centers[i] = sel.mean(axis=0)
    return centers


def _tight_radii(points: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Assign each point to the sphere whose surface is nearest (``||p-c|| - r`` least) and set every
    radius to the farthest assigned point: every point is then covered exactly.

    Returns (radii (K,), labels (P,)); spheres without points get radius 0.
    """
    r = np.zeros(len(centers))
    lab = np.empty(len(points), dtype=np.int64)
    for s in range(0, len(points), 20000):  # chunked: (P, K) distances
        D = np.linalg.norm(points[s:s + 20000, None, :] - centers[None, :, :], axis=-1)
        l = np.argmin(D - radii[None, :], axis=1)
        np.maximum.at(r, l, D[np.arange(len(l)), l])
        lab[s:s + 20000] = l
    return r, lab


def _coverage_penalty(P, c, r, w):
    """Quadratic penalty on points (P, 3) outside every sphere, and its gradient (g_c (K, 3), g_r (K,))."""
    diff = P[:, None, :] - c[None, :, :]
    dist = np.sqrt(np.sum(diff * diff, axis=2)) + 1e-12
    viol = dist - r[None, :]
    j = np.argmin(viol, axis=1)
    v = viol[np.arange(len(P)), j]
    act = v > 0
    g_r = np.zeros(len(c))
    g_c = np.zeros_like(c)
    if not np.any(act):
        return 0.0, g_c, g_r
    ja, va = j[act], v[act]
    coef = 2.0 * w * va / len(P)
    np.add.at(g_r, ja, -coef)
    np.add.at(g_c, ja, -coef[:, None] * diff[act, ja] / dist[act, ja][:, None])
    return w * float(np.sum(va * va)) / len(P), g_c, g_r


def _outside_volume(X, c, r, tau):
    """Smooth Monte-Carlo measure of the sphere union over points ``X`` (fraction covered), and gradient."""
    diff = X[:, None, :] - c[None, :, :]
    dist = np.sqrt(np.sum(diff * diff, axis=2)) + 1e-12
    s = r[None, :] - dist
    j = np.argmax(s, axis=1)
    n = len(X)
    z = np.clip(s[np.arange(n), j] / tau, -40.0, 40.0)
    sig = 1.0 / (1.0 + np.exp(-z))
    gs = sig * (1.0 - sig) / (tau * n)
    g_r = np.zeros(len(c))
    g_c = np.zeros_like(c)
    np.add.at(g_r, j, gs)
    np.add.at(g_c, j, gs[:, None] * diff[np.arange(n), j] / dist[np.arange(n), j][:, None])
    return float(sig.sum()) / n, g_c, g_r


@contextlib.contextmanager
def _single_blas_thread():
    """Run scipy's bundled OpenBLAS on one thread inside the block (restored after).

    scipy's L-BFGS-B calls BLAS on tiny vectors; with several OpenBLAS threads on a busy
    machine each iteration costs milliseconds of thread hand-off (10x slower fits). No-op
    when the library or its symbols are not found.
    """
    lib = _scipy_openblas()
    if lib is None:
        yield
        return
    old = int(lib.scipy_openblas_get_num_threads())
    lib.scipy_openblas_set_num_threads(1)
    try:
        yield
    finally:
        lib.scipy_openblas_set_num_threads(old)


@functools.lru_cache(maxsize=1)
def _scipy_openblas():
    import ctypes
    import glob

    import scipy

    folder = os.path.join(os.path.dirname(os.path.dirname(scipy.__file__)), "scipy.libs")
    for path in sorted(glob.glob(os.path.join(folder, "*openblas*.so*"))):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        if hasattr(lib, "scipy_openblas_set_num_threads") and hasattr(lib, "scipy_openblas_get_num_threads"):
            return lib
    return None


def _minimise(P, c, r, cfg: FitConfig, volume_term=None, bounds=None):
    """L-BFGS over (centres, radii) in normalised units: volume term + coverage penalty rounds."""
    from scipy.optimize import minimize

    k = len(c)
    x = np.concatenate([c.ravel(), r])

    def fun(x, w):
        cc, rr = x[: 3 * k].reshape(k, 3), x[3 * k:]
        if volume_term is None:
            f, gc, gr = float(np.sum(np.abs(rr) ** 3)), np.zeros((k, 3)), 3.0 * rr * np.abs(rr)
        else:
            f, gc, gr = volume_term(cc, rr)
        fp, gcp, grp = _coverage_penalty(P, cc, rr, w)
        return f + fp, np.concatenate([(gc + gcp).ravel(), gr + grp])

    with _single_blas_thread():
        for w in cfg.penalty_rounds:
            x = minimize(fun, x, args=(w,), jac=True, method="L-BFGS-B", bounds=bounds,
                         options={"maxiter": cfg.max_iter}).x
    return x[: 3 * k].reshape(k, 3).copy(), np.abs(x[3 * k:])


def _repair(P, c, r, rng, cfg, scale_free_r, volume_term=None, bounds=None):
    """Exact cover of ``P``; a sphere left without points takes over half of the points of the
    largest sphere (2-means split of its points) and the same objective is minimised again."""
    for _ in range(3):
        r, lab = _tight_radii(P, c, r)
        empty = np.flatnonzero(r <= 0)
        if len(empty) == 0:
            return c, r
        for e in empty:
            big = int(np.argmax(r))
            pts = P[lab == big]
            two = _kmeans(pts, 2, rng, iters=10)
            c[big], c[e] = two[0], two[1]
            sub = np.argmin(np.sum((pts[:, None] - two[None]) ** 2, axis=2), axis=1)
            for i, k in ((0, big), (1, e)):
                sel = pts[sub == i]
                r[k] = float(np.max(np.linalg.norm(sel - c[k], axis=1))) if len(sel) else scale_free_r
            lab[lab == big] = np.where(sub == 0, big, e)
        if bounds is not None:  # keep the split inside the optimiser's box
            lo = np.array([b[0] for b in bounds[: 3 * len(c)]]).reshape(-1, 3)
            hi = np.array([b[1] for b in bounds[: 3 * len(c)]]).reshape(-1, 3)
            c = np.clip(c, lo, hi)
            r = np.minimum(r, bounds[-1][1])
        c, r = _minimise(P, c, r, cfg, volume_term, bounds)
    r, _ = _tight_radii(P, c, r)
    for e in np.flatnonzero(r <= 0):  # still unused: park it on a point with a tiny radius
        c[e], r[e] = P[rng.integers(len(P))], scale_free_r
    return c, r


def _fit_link(mesh, k: int, rng: np.random.Generator, cfg: FitConfig) -> tuple[np.ndarray, np.ndarray]:
    """Fit ``k`` spheres (centres (k, 3), radii (k,), link frame) covering a link's mesh."""
    V = np.asarray(mesh.vertices, dtype=float)
    pts = np.vstack([V, sample_surface(mesh, cfg.surface_samples, rng)])
    cover = np.vstack([pts, sample_surface(mesh, cfg.cover_samples, rng)])
    lo, hi = V.min(axis=0), V.max(axis=0)
    scale = float(np.max(hi - lo)) or 1.0
    o = 0.5 * (lo + hi)
    P = (pts - o) / scale  # normalised units: the optimisation is scale-free
    best = None
    for _ in range(cfg.restarts):
        c = _kmeans(P, k, rng)
        r, _ = _tight_radii(P, c, np.zeros(k))
        c, r = _minimise(P, c, r, cfg)
        c, r = _repair(P, c, r, rng, cfg, 1e-3)
        score = float(np.sum(r ** 3))
        if cfg.objective == "outside_volume":
            rmax = 1.25 * float(r.max())
            blo, bhi = (lo - o) / scale, (hi - o) / scale
            X = blo - rmax + rng.random((cfg.volume_points, 3)) * (bhi - blo + 2 * rmax)
            X = X[outside_mesh(mesh, X * scale + o)]  # outside the mesh only
            tau = 0.002 / scale
            bounds = [(blo[i % 3], bhi[i % 3]) for i in range(3 * k)] + [(0.0, rmax)] * k
            vol = lambda cc, rr: _outside_volume(X, cc, rr, tau)  # noqa: E731
            c, r = _minimise(P, c, r, cfg, vol, bounds)
            c, r = _repair(P, c, r, rng, cfg, 1e-3, vol, bounds)
            score = float(np.mean(outside_distances(X, c, r) <= 0.0))
        if best is None or score < best[0]:
            best = (score, c.copy(), r.copy())
    c = best[1] * scale + o
    r, _ = _tight_radii(cover, c, best[2] * scale)  # exact cover of vertices + dense samples
    for e in np.flatnonzero(r <= 0):
        r[e] = 1e-4 * scale
    return c, r


_METHOD = {
    "sum_r3": "seeded k-means++ init; L-BFGS min sum r^3 s.t. covering surface samples (quadratic penalty); "
              "exact cover of vertices + dense samples",
    "outside_volume": "seeded k-means++ init; L-BFGS min sum r^3 s.t. cover, then min Monte-Carlo sphere volume "
                      "outside the mesh s.t. cover (quadratic penalty); exact cover of vertices + dense samples",
}


def fit_spheres(robot: RobotModel, counts: Mapping[str, int], *, seed=0, surface_samples: int = 4000,
                restarts: int = 3, objective: str = "outside_volume", config: FitConfig | None = None,
                name: str = "fitted", report: bool = True) -> SphereModel:
    """Fit spheres to each link's collision mesh of ``robot``.

    For each link (meshes in link frames, normalised to unit size): the mesh vertices plus
    ``surface_samples`` area-weighted surface points are clustered (seeded k-means++); centres
    and radii are optimised (L-BFGS-B) to minimise ``sum r^3`` subject to covering every point
    (quadratic penalty), then — ``objective="outside_volume"`` — to minimise a smoothed
    Monte-Carlo estimate of the sphere volume *outside* the mesh, still subject to covering.
    The best of ``restarts`` initialisations wins. Finally every vertex and a dense sample
    (``cover_samples``) are assigned to the sphere whose surface is nearest and the radii grow
    to cover their points exactly, so coverage never depends on the penalty.

    Args:
        robot: any :class:`~hybrid_planner.robot.RobotModel` (meshes from ``robot.collision_model``).
        counts: link frame name -> number of spheres (links with collision geometry only).
        seed: int or Generator; the same seed gives the same spheres.
        surface_samples, restarts, objective: shortcuts for :class:`FitConfig` fields (ignored if ``config``).
        name: name of the returned model.
        report: attach :func:`fit_report` to ``metadata["report"]``.

    Returns:
        A :class:`SphereModel`, spheres in the order of ``counts``; ``metadata`` records the URDF,
        counts, fit parameters and (with ``report``) per-link coverage and volume ratios.
    """
    cfg = config or FitConfig(surface_samples=surface_samples, restarts=restarts, objective=objective)
    if not isinstance(counts, Mapping) or not counts:
        raise InputError("counts", "expected a non-empty dict link name -> number of spheres")
    meshes = link_collision_meshes(robot)
    for link, n in counts.items():
        if link not in meshes:
            raise UnknownNameError("counts", f"link {link!r} has no collision geometry; links with meshes: {', '.join(meshes)}")
        check_positive_int(f"counts[{link!r}]", n)
    rng = rng_from(seed)
    t0 = time.perf_counter()
    links, centers, radii = [], [], []
    for link, n in counts.items():
        c, r = _fit_link(meshes[link], int(n), rng, cfg)
        order = np.lexsort((c[:, 1], c[:, 0], c[:, 2]))  # stable, readable order (by z, x, y)
        links += [link] * int(n)
        centers.append(c[order])
        radii.append(r[order])
    meta = {
        "urdf": os.path.basename(robot.urdf_path),
        "urdf_name": robot.model.name,
        "counts": {k: int(v) for k, v in counts.items()},
        "seed": seed if isinstance(seed, (int, np.integer)) else None,
        "fit": {"method": _METHOD[cfg.objective], **cfg.to_dict()},
        "fit_seconds": round(time.perf_counter() - t0, 2),
    }
    model = SphereModel(tuple(links), np.vstack(centers), np.concatenate(radii), name, meta)
    if report:
        meta = dict(meta, report=fit_report(robot, model, config=cfg, seed=1))
        model = SphereModel(model.links, model.centers_link, model.radii, name, meta)
    return model


def _union_volume(centers: np.ndarray, radii: np.ndarray, n: int, rng: np.random.Generator) -> float:
    """Monte-Carlo volume (m^3) of a union of spheres (seeded)."""
    lo = (centers - radii[:, None]).min(axis=0)
    hi = (centers + radii[:, None]).max(axis=0)
    box = float(np.prod(hi - lo))
    inside = 0
    for chunk in np.array_split(np.arange(n), max(1, n // 50000)):
        x = lo + rng.random((len(chunk), 3)) * (hi - lo)
        inside += int(np.sum(outside_distances(x, centers, radii) <= 0.0))
    return box * inside / n


def fit_report(robot: RobotModel, spheres: SphereModel, *, config: FitConfig | None = None, seed=1) -> dict:
    """Coverage and tightness of ``spheres`` on ``robot``'s collision meshes, per link.

    For each link with spheres: the largest distance (m) of a mesh vertex and of a dense
    surface sample (``config.eval_samples``, seeded) outside the union of that link's spheres
    (<= 0: all inside), and the sphere-union volume (Monte Carlo, ``config.volume_samples``)
    divided by the mesh volume (the convex hull's when the mesh is not watertight —
    ``volume_source`` says which).

    Returns:
        link -> {n_spheres, max_outside_vertices_m, max_outside_samples_m, sphere_volume_m3,
        mesh_volume_m3, volume_source, volume_ratio}.
    """
    cfg = config or FitConfig()
    rng = rng_from(seed)
    meshes = link_collision_meshes(robot)
    out = {}
    for link in spheres.link_names:
        if link not in meshes:
            raise UnknownNameError("spheres", f"link {link!r} has no collision mesh; links with meshes: {', '.join(meshes)}")
        idx = spheres.indices_of(link)
        c, r = spheres.centers_link[idx], spheres.radii[idx]
        mesh = meshes[link]
        dv = outside_distances(np.asarray(mesh.vertices), c, r)
        ds = outside_distances(sample_surface(mesh, cfg.eval_samples, rng), c, r)
        watertight = bool(mesh.is_watertight)
        mvol = float(abs(mesh.volume) if watertight else mesh.convex_hull.volume)
        svol = _union_volume(c, r, cfg.volume_samples, rng)
        out[link] = {
            "n_spheres": int(len(idx)),
            "max_outside_vertices_m": float(dv.max()),
            "max_outside_samples_m": float(ds.max()),
            "sphere_volume_m3": svol,
            "mesh_volume_m3": mvol,
            "volume_source": "mesh" if watertight else "convex hull",
            "volume_ratio": svol / mvol if mvol > 0 else float("inf"),
        }
    return out


def report_table(report: Mapping[str, Mapping]) -> str:
    """A Markdown table of a :func:`fit_report` (mm and volume ratios)."""
    rows = ["| link | spheres | max outside, vertices (mm) | max outside, samples (mm) | sphere vol / mesh vol | mesh volume from |",
            "|---|---:|---:|---:|---:|---|"]
    for link, r in report.items():
        rows.append(f"| {link} | {r['n_spheres']} | {1e3 * max(r['max_outside_vertices_m'], 0.0):.2f} | "
                    f"{1e3 * max(r['max_outside_samples_m'], 0.0):.2f} | {r['volume_ratio']:.2f} | {r['volume_source']} |")
    n = sum(r["n_spheres"] for r in report.values())
    sv = sum(r["sphere_volume_m3"] for r in report.values())
    mv = sum(r["mesh_volume_m3"] for r in report.values())
    rows.append(f"| **all** | {n} | | | {sv / mv:.2f} | |")
    return "\n".join(rows)


# ============================================================================ kinematics
_PLANS: "weakref.WeakKeyDictionary[RobotModel, dict]" = weakref.WeakKeyDictionary()

_AXES = {"X": np.array([1.0, 0.0, 0.0]), "Y": np.array([0.0, 1.0, 0.0]), "Z": np.array([0.0, 0.0, 1.0])}


@dataclass(frozen=True, eq=False)
class _Plan:
    """Precomputed per (robot, spheres): each sphere's parent joint and centre in that joint's frame."""

    joint_of_sphere: np.ndarray  # (S,) Pinocchio joint id
    centers_joint: np.ndarray  # (S, 3) m in the joint frame
    radii: np.ndarray  # (S,)
    joints: np.ndarray  # unique joint ids used
    # numpy chain FK (None when a joint type is unsupported)
    chain: tuple | None
    ancestor_mask: np.ndarray | None  # (S, nv) True where velocity index affects the sphere
    # (4 * nj, S): column s holds (c_s, 1) in the rows of its joint, so that the world centres of
    # all spheres are one matrix product with the stacked [R_j | p_j] of the joint frames
    homogeneous_centres: np.ndarray | None = None


def _chain_description(model) -> tuple | None:
    """Per joint 1..nj-1: (parent, placement (4,4), kind 'R'|'P', axis (3,), idx_q, idx_v); None if unsupported."""
    out = []
    for j in range(1, model.njoints):
        jm = model.joints[j]
        sn = jm.shortname()
        if jm.nq != 1 or jm.nv != 1:
            return None
        if sn in ("JointModelRX", "JointModelRY", "JointModelRZ"):
            kind, axis = "R", _AXES[sn[-1]]
        elif sn in ("JointModelPX", "JointModelPY", "JointModelPZ"):
            kind, axis = "P", _AXES[sn[-1]]
        elif sn == "JointModelRevoluteUnaligned":
            kind, axis = "R", np.asarray(jm.extract().axis, dtype=float)
        elif sn == "JointModelPrismaticUnaligned":
            kind, axis = "P", np.asarray(jm.extract().axis, dtype=float)
        else:
            return None
        out.append((int(model.parents[j]), model.jointPlacements[j].homogeneous.copy(), kind,
                    axis / np.linalg.norm(axis), int(jm.idx_q), int(jm.idx_v)))
    return tuple(out)


def _plan(robot: RobotModel, spheres: SphereModel) -> _Plan:
    if not isinstance(spheres, SphereModel):
        raise InputError("spheres", f"expected a SphereModel, got {type(spheres).__name__}")
    per_robot = _PLANS.setdefault(robot, {})
    plan = per_robot.get(spheres)
    if plan is not None:
        return plan
    model = robot.model
    jos, cj = [], []
    for link, c in zip(spheres.links, spheres.centers_link):
        fr = model.frames[robot.frame_id(link)]
        jos.append(int(fr.parentJoint))
        cj.append(fr.placement.act(np.asarray(c, dtype=float)))
    jos = np.array(jos)
    chain = _chain_description(model)
    mask = None
    if chain is not None:
        mask = np.zeros((len(jos), model.nv), dtype=bool)
        for s, j in enumerate(jos):
            while j > 0:
                mask[s, chain[j - 1][5]] = True
                j = chain[j - 1][0]
    cj = np.array(cj).reshape(-1, 3)
    H = np.zeros((4 * model.njoints, len(jos)))
    for s_, (j, c) in enumerate(zip(jos, cj)):
        H[4 * j:4 * j + 3, s_] = c
        H[4 * j + 3, s_] = 1.0
    plan = _Plan(jos, cj, spheres.radii.copy(), np.unique(jos), chain, mask, H)
    if len(per_robot) > 16:
        per_robot.clear()
    per_robot[spheres] = plan
    return plan


def _rotations(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: (T, 3, 3) rotations about a unit ``axis`` (3,) by ``angle`` (T,) rad."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3)[None] + s * K[None] + (1.0 - c) * (K @ K)[None]


def _joint_frames_numpy(plan: _Plan, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (T, nj, 3, 3) and origins (T, nj, 3) of every joint frame, vectorised over T."""
    T = Q.shape[0]
    nj = len(plan.chain) + 1
    R = np.empty((T, nj, 3, 3))
    p = np.empty((T, nj, 3))
    R[:, 0], p[:, 0] = np.eye(3), 0.0
    for j, (parent, M, kind, axis, iq, _iv) in enumerate(plan.chain, start=1):
        Rp, pp = R[:, parent], p[:, parent]
        RM = Rp @ M[:3, :3]
        pM = pp + Rp @ M[:3, 3]
        if kind == "R":
            if axis[2] == 1.0:
                c, s = np.cos(Q[:, iq]), np.sin(Q[:, iq])
                Rj = np.zeros((T, 3, 3))
                Rj[:, 0, 0], Rj[:, 0, 1], Rj[:, 1, 0], Rj[:, 1, 1], Rj[:, 2, 2] = c, -s, s, c, 1.0
            else:
                Rj = _rotations(axis, Q[:, iq])
            R[:, j] = RM @ Rj
            p[:, j] = pM
        else:
            R[:, j] = RM
            p[:, j] = pM + (RM @ axis) * Q[:, iq][:, None]
    return R, p


def _joint_frames_pinocchio(robot: RobotModel, plan: _Plan, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Same as :func:`_joint_frames_numpy` through Pinocchio, one forwardKinematics per step."""
    nj = robot.model.njoints
    T = Q.shape[0]
    R = np.tile(np.eye(3), (T, nj, 1, 1))
    p = np.zeros((T, nj, 3))
    model, data = robot.model, robot.data
    for t in range(T):
        pin.forwardKinematics(model, data, Q[t])
        for j in plan.joints:
            M = data.oMi[int(j)]
            R[t, j], p[t, j] = M.rotation, M.translation
    return R, p


def _check_backend(backend: str) -> str:
    if backend not in ("auto", "numpy", "pinocchio"):
        raise UnknownNameError("backend", f"unknown value {backend!r}; valid choices: 'auto', 'numpy', 'pinocchio'")
    return backend


def _frames(robot, plan, Q, backend):
    if backend == "pinocchio" or plan.chain is None:
        if backend == "numpy":
            raise InputError("backend", "the numpy backend needs 1-DoF revolute/prismatic joints; use 'auto' or 'pinocchio'")
        return _joint_frames_pinocchio(robot, plan, Q)
    return _joint_frames_numpy(plan, Q)


def sphere_positions(robot: RobotModel, spheres: SphereModel, q, *, check_limits: bool = True,
                     backend: str = "auto") -> np.ndarray:
    """World spheres ``(x, y, z, r)`` for configurations ``q``.

    Args:
        robot: the robot the spheres belong to (every sphere link must be one of its frames).
        spheres: the sphere model.
        q: (7,) or (T, 7) rad, validated by ``robot.check_q``.
        check_limits: reject joints outside the position limits.
        backend: ``"auto"`` (vectorised numpy chain FK when the joints allow, else Pinocchio),
            ``"numpy"`` or ``"pinocchio"`` (one ``forwardKinematics`` per step).

    Returns:
        (S, 4) or (T, S, 4): centre in the world frame (m) and radius (m).
    """
    arr = robot.check_q(q, check_limits=check_limits)
    plan = _plan(robot, spheres)
    Q = np.atleast_2d(arr)
    R, p = _frames(robot, plan, Q, _check_backend(backend))
    T, nj = R.shape[:2]
    Mj = np.concatenate([R, p[..., None]], axis=-1)  # (T, nj, 3, 4) = [R_j | p_j]
    Mj = Mj.transpose(0, 2, 1, 3).reshape(T * 3, nj * 4)
    out = np.empty((T, len(plan.joint_of_sphere), 4))
    out[..., :3] = (Mj @ plan.homogeneous_centres).reshape(T, 3, -1).transpose(0, 2, 1)
    out[..., 3] = plan.radii
    return out[0] if arr.ndim == 1 else out


def _joint_axes(plan: _Plan, R: np.ndarray, p: np.ndarray, nv: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World joint axes (T, nv, 3), axis origins (T, nv, 3) and which joints are revolute (nv,),
    from the joint frames ``R (T, nj, 3, 3)``, ``p (T, nj, 3)`` of :func:`_joint_frames_numpy`."""
    axes = np.empty((R.shape[0], nv, 3))
    origins = np.zeros((R.shape[0], nv, 3))
    revolute = np.zeros(nv, dtype=bool)
    for j, (_parent, _M, kind, axis, _iq, iv) in enumerate(plan.chain, start=1):
        axes[:, iv] = R[:, j] @ axis
        origins[:, iv] = p[:, j]
        revolute[iv] = kind == "R"
    return axes, origins, revolute


def sphere_jacobians(robot: RobotModel, spheres: SphereModel, q, *, check_limits: bool = True,
                     backend: str = "auto") -> np.ndarray:
    """World Jacobians ``d c_world / d q`` of the sphere centres.

    Args:
        q: (7,) or (T, 7) rad.
        backend: as in :func:`sphere_positions`; ``"pinocchio"`` runs one
            ``computeJointJacobians`` per step.

    Returns:
        (S, 3, 7) or (T, S, 3, 7), m/rad, world axes.
    """
    arr = robot.check_q(q, check_limits=check_limits)
    plan = _plan(robot, spheres)
    Q = np.atleast_2d(arr)
    backend = _check_backend(backend)
    js = plan.joint_of_sphere
    nv = robot.model.nv
    if backend != "pinocchio" and plan.chain is not None:
        R, p = _joint_frames_numpy(plan, Q)
        c = np.einsum("tsij,sj->tsi", R[:, js], plan.centers_joint) + p[:, js]  # (T, S, 3)
        axes, origins, revolute = _joint_axes(plan, R, p, nv)
        lever = c[:, :, None, :] - origins[:, None, :, :]  # (T, S, nv, 3)
        cols = np.where(revolute[None, None, :, None], np.cross(axes[:, None], lever), axes[:, None])
        cols = cols * plan.ancestor_mask[None, :, :, None]
        out = np.ascontiguousarray(cols.transpose(0, 1, 3, 2))
    else:
        if backend == "numpy":
            raise InputError("backend", "the numpy backend needs 1-DoF revolute/prismatic joints; use 'auto' or 'pinocchio'")
        model, data = robot.model, robot.data
        out = np.empty((Q.shape[0], len(js), 3, nv))
        for t in range(Q.shape[0]):
            pin.computeJointJacobians(model, data, Q[t])
            for j in plan.joints:
                sel = np.flatnonzero(js == j)
                J = pin.getJointJacobian(model, data, int(j), pin.LOCAL_WORLD_ALIGNED)
                M = data.oMi[int(j)]
                r = plan.centers_joint[sel] @ M.rotation.T  # lever arms, world axes
                w = J[3:]  # v_p = v_o + w x r = Jv qd - [r]x Jw qd
                out[t, sel, 0] = J[0] - (r[:, 1, None] * w[2] - r[:, 2, None] * w[1])
                out[t, sel, 1] = J[1] - (r[:, 2, None] * w[0] - r[:, 0, None] * w[2])
                out[t, sel, 2] = J[2] - (r[:, 0, None] * w[1] - r[:, 1, None] * w[0])
    return out[0] if arr.ndim == 1 else out



def sphere_point_jacobians(robot: RobotModel, spheres: SphereModel, q, sample, sphere, *,
                           check_limits: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Centres and Jacobians of chosen (configuration, sphere) pairs only.

    The same values as ``sphere_positions(...)[sample, sphere, :3]`` and
    ``sphere_jacobians(...)[sample, sphere]``, without computing every sphere at every
    configuration (the refinement needs a few rows per step).

    Args:
        q: (U, 7) rad.
        sample: (R,) int, a row of ``q`` per pair.
        sphere: (R,) int, a sphere index per pair.

    Returns:
        ``(c, J)``: (R, 3) m world centres and (R, 3, 7) m/rad world Jacobians.
    """
    arr = robot.check_q(q, check_limits=check_limits)
    Q = np.atleast_2d(arr)
    sample = np.asarray(sample, dtype=np.int64)
    sphere = np.asarray(sphere, dtype=np.int64)
    if sample.shape != sphere.shape or sample.ndim != 1:
        raise ShapeError("sample/sphere", f"expected two (R,) index arrays, got {sample.shape} and {sphere.shape}")
    if sample.size and (sample.min() < 0 or sample.max() >= Q.shape[0]):
        raise OutOfRangeError("sample", f"indices must lie in [0, {Q.shape[0] - 1}]")
    if sphere.size and (sphere.min() < 0 or sphere.max() >= spheres.n_spheres):
        raise OutOfRangeError("sphere", f"indices must lie in [0, {spheres.n_spheres - 1}]")
    plan = _plan(robot, spheres)
    nv = robot.model.nv
    if plan.chain is None:  # no numpy chain: every sphere through Pinocchio, then gather
        P = sphere_positions(robot, spheres, Q, check_limits=False)
        J = sphere_jacobians(robot, spheres, Q, check_limits=False)
        return P[sample, sphere, :3], J[sample, sphere]
    R, p = _joint_frames_numpy(plan, Q)
    js = plan.joint_of_sphere[sphere]
    c = np.einsum("rij,rj->ri", R[sample, js], plan.centers_joint[sphere]) + p[sample, js]  # (R, 3)
    axes, origins, revolute = _joint_axes(plan, R, p, nv)
    ax = axes[sample]  # (R, nv, 3)
    cols = np.where(revolute[None, :, None], np.cross(ax, c[:, None, :] - origins[sample]), ax)
    cols *= plan.ancestor_mask[sphere][:, :, None]
    return c, np.ascontiguousarray(cols.transpose(0, 2, 1))

# ============================================================================ CLI entry point
def _parse_counts(text: str) -> dict[str, int]:
    out = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        if "=" not in item:
            raise InputError("counts", f"expected link=N pairs separated by commas, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = int(v)
        except ValueError:
            raise InputError("counts", f"count of {k!r} is not an integer: {v!r}") from None
    return out


def main_fit(argv: Sequence[str] | None = None) -> SphereModel:
    """Command-line refit: ``python -m hybrid_planner.spheres [--urdf U --package-dir D] --out F``.

    Without ``--urdf`` the Panda of :func:`~hybrid_planner.robot.load_panda` is fitted with
    :data:`PANDA_SPHERE_COUNTS`. Prints the report table and returns the model.
    """
    ap = argparse.ArgumentParser(prog="python -m hybrid_planner.spheres", description="Fit collision spheres to a URDF's collision meshes.")
    ap.add_argument("--urdf", help="URDF file (default: the Panda of pybullet_data)")
    ap.add_argument("--package-dir", help="folder that package:// paths resolve against (default: the URDF's folder)")
    ap.add_argument("--counts", help="link=N,link=N (default for the Panda: PANDA_SPHERE_COUNTS; otherwise 4 per link with geometry)")
    ap.add_argument("--out", required=True, help="output JSON file")
    ap.add_argument("--name", default=None, help="model name stored in the file")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--surface-samples", type=int, default=FitConfig.surface_samples)
    ap.add_argument("--restarts", type=int, default=FitConfig.restarts)
    ap.add_argument("--objective", choices=("outside_volume", "sum_r3"), default=FitConfig.objective)
    args = ap.parse_args(argv)
    if args.urdf is None:
        from .robot import load_panda

        robot = load_panda()
        counts = PANDA_SPHERE_COUNTS if args.counts is None else _parse_counts(args.counts)
        name = args.name or "panda"
    else:
        robot = RobotModel(args.urdf, args.package_dir or os.path.dirname(os.path.abspath(args.urdf)),
                           ee_frame=_last_frame(args.urdf))
        counts = _parse_counts(args.counts) if args.counts else {k: 4 for k in link_collision_meshes(robot)}
        name = args.name or os.path.splitext(os.path.basename(args.urdf))[0]
    model = fit_spheres(robot, counts, seed=args.seed, surface_samples=args.surface_samples,
                        restarts=args.restarts, objective=args.objective, name=name)
    model.save_json(args.out)
    print(report_table(model.metadata["report"]))
    print(f"wrote {model.n_spheres} spheres to {args.out}")
    return model


def _last_frame(urdf_path: str) -> str:
    """Name of the last frame of a URDF's Pinocchio model (a default end effector for the CLI)."""
    return pin.buildModelFromUrdf(urdf_path).frames[-1].name


if __name__ == "__main__":  # pragma: no cover
    main_fit()

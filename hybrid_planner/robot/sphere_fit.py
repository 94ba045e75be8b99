"""Fitting collision spheres to a robot's collision meshes (offline), its report and command line.

:func:`fit_spheres` fits a :class:`~hybrid_planner.robot.spheres.SphereModel` to the link meshes of
:func:`~hybrid_planner.robot.meshes.link_collision_meshes`; :func:`fit_report` measures coverage and
tightness. The shipped Panda set (``hybrid_planner/data/panda_spheres.json``) is data: nothing at
planning time imports this module.

Refit (deterministic for a seed)::

    python -m hybrid_planner.robot.sphere_fit --out hybrid_planner/data/panda_spheres.json
    python -m hybrid_planner.robot.sphere_fit --urdf my.urdf --package-dir meshes/.. --counts link_a=4,link_b=6 --out my.json
"""

from __future__ import annotations

import argparse
import functools
import os
import time
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import pinocchio as pin

from .._validate import SeedLike, check_positive_int, check_range, rng_from
from ..errors import InputError, OutOfRangeError, UnknownNameError
from .meshes import link_collision_meshes, outside_mesh, sample_surface
from .model import RobotModel
from .spheres import PANDA_SPHERE_COUNTS, SphereModel, outside_distances

__all__ = ["FitConfig", "fit_spheres", "fit_report", "report_table", "main_fit"]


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


def _kmeans_pp(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Seeded k-means++ seeding: (k, 3) initial centres drawn from ``points`` (P, 3)."""
    n = len(points)
    centers = np.empty((k, 3))
    centers[0] = points[rng.integers(n)]
    d2 = np.sum((points - centers[0]) ** 2, axis=1)
    for i in range(1, k):
        p = d2 / d2.sum() if d2.sum() > 0 else None
        centers[i] = points[rng.choice(n, p=p)]
        d2 = np.minimum(d2, np.sum((points - centers[i]) ** 2, axis=1))
    return centers


def _kmeans(points: np.ndarray, k: int, rng: np.random.Generator, iters: int = 30) -> np.ndarray:
    """Seeded k-means++ + Lloyd: (k, 3) centres.

    The Lloyd iterations are scipy's :func:`~scipy.cluster.vq.kmeans2` (``minit="matrix"``: exactly
    ``iters`` rounds, an empty cluster keeps its centre), which gives bit for bit the centres of the
    hand-written loop it replaced (tests/test_spheres.py). The seeding stays :func:`_kmeans_pp`:
    ``kmeans2(minit="++")`` draws its random numbers differently from the generator, which would
    change every fitted model for the same seed.
    """
    import warnings

    from scipy.cluster.vq import kmeans2

    with warnings.catch_warnings():  # "One of the clusters is empty": kept, as before
        warnings.simplefilter("ignore", UserWarning)
        centers, _ = kmeans2(points, _kmeans_pp(points, k, rng), iter=iters, minit="matrix", missing="warn")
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


def _minimise(P, c, r, cfg: FitConfig, volume_term=None, bounds=None):
    """L-BFGS over (centres, radii) in normalised units: volume term + coverage penalty rounds."""
    from scipy.optimize import minimize
    from threadpoolctl import threadpool_limits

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

    # L-BFGS-B calls BLAS on tiny vectors: with several BLAS threads on a busy machine each
    # iteration costs milliseconds of thread hand-off (10x slower fits); one thread, restored after.
    with threadpool_limits(limits=1, user_api="blas"):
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
            vol = functools.partial(_outside_volume, X, tau=tau)  # (c, r) -> value, gradients
            c, r = _minimise(P, c, r, cfg, vol, bounds)
            c, r = _repair(P, c, r, rng, cfg, 1e-3, vol, bounds)
            score = float(np.mean(outside_distances(X, c, r) <= 0.0))
        if best is None or score < best[0]:
            best = (score, c.copy(), r.copy())
    assert best is not None  # cfg.restarts >= 1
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


def fit_spheres(robot: RobotModel, counts: Mapping[str, int], *, seed: SeedLike = 0,
                surface_samples: int = 4000, restarts: int = 3, objective: str = "outside_volume",
                config: FitConfig | None = None, name: str = "fitted", report: bool = True) -> SphereModel:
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
        robot: any :class:`~hybrid_planner.robot.model.RobotModel` (meshes from ``robot.collision_model``).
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


def fit_report(robot: RobotModel, spheres: SphereModel, *, config: FitConfig | None = None,
               seed: SeedLike = 1) -> dict:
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
    """Command-line refit: ``python -m hybrid_planner.robot.sphere_fit [--urdf U --package-dir D] --out F``.

    Without ``--urdf`` the Panda of :func:`~hybrid_planner.robot.model.load_panda` is fitted with
    :data:`PANDA_SPHERE_COUNTS`. Prints the report table and returns the model.
    """
    ap = argparse.ArgumentParser(prog="python -m hybrid_planner.robot.sphere_fit", description="Fit collision spheres to a URDF's collision meshes.")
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
        from .model import load_panda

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

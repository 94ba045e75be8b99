"""Compiled narrowphase of the sphere geometry (optional: ``pip install 'hybrid-planner[fast]'``).

:func:`near_scan` is the loop form of :meth:`SphereGeometry._near_scan
<hybrid_planner.refinement.geometry.SphereGeometry._near_scan>`: the same culling by group bounding
spheres, the same exact scan of every close robot group against every obstacle sphere, the same
tie rule (the lowest obstacle index) and the same pair order — compiled with numba, it does not
build the large temporary arrays, and the path evaluation takes about half the time. The results
agree with the numpy form to rounding (1e-14 m; tested). numba compiles it on first use and caches
the machine code next to this file.
"""

from __future__ import annotations

import numpy as np

from ..errors import OptionalDependencyError

__all__ = ["HAVE_NUMBA", "require_numba", "near_scan"]

try:  # pragma: no cover - depends on the environment
    import numba as _numba
except ImportError:  # pragma: no cover
    _numba = None

#: Whether numba is importable (then ``geometry_backend="auto"`` uses :func:`near_scan`).
HAVE_NUMBA = _numba is not None


def require_numba():
    """The ``numba`` module, or :class:`~hybrid_planner.errors.OptionalDependencyError` naming the extra."""
    if _numba is None:
        raise OptionalDependencyError("numba", "fast")
    return _numba


def _near_scan_loops(rob, rbound, groups, obst, obound, threshold):
    n, S = rob.shape[0], rob.shape[1]
    Gr, Go, N = rbound.shape[1], obound.shape[1], obst.shape[1]
    k = groups.shape[1]
    lb = np.full(n, np.inf)
    ps = np.empty(n * S, np.int64)
    pr = np.empty(n * S, np.int64)
    po = np.empty(n * S, np.int64)
    pd = np.empty(n * S)
    cnt = 0
    for m in range(n):
        for g in range(Gr):
            bx, by, bz, br = rbound[m, g, 0], rbound[m, g, 1], rbound[m, g, 2], rbound[m, g, 3]
            gmin = np.inf
            for h in range(Go):  # group bounds: a lower bound on every member pair (1e-9 m kept as in numpy)
                dx = bx - obound[m, h, 0]
                dy = by - obound[m, h, 1]
                dz = bz - obound[m, h, 2]
                d = np.sqrt(dx * dx + dy * dy + dz * dz) - br - obound[m, h, 3] - 1e-9
                if d < gmin:
                    gmin = d
            if gmin >= threshold:
                if gmin < lb[m]:
                    lb[m] = gmin
                continue
            for a in range(k):
                i = groups[g, a]
                if i < 0:
                    continue
                cx, cy, cz, cr = rob[m, i, 0], rob[m, i, 1], rob[m, i, 2], rob[m, i, 3]
                best = np.inf
                bj = -1
                for j in range(N):
                    dx = cx - obst[m, j, 0]
                    dy = cy - obst[m, j, 1]
                    dz = cz - obst[m, j, 2]
                    d = np.sqrt(dx * dx + dy * dy + dz * dz) - cr - obst[m, j, 3]
                    if d < best:  # strict: ties keep the lowest obstacle index
                        best = d
                        bj = j
                if best < lb[m]:
                    lb[m] = best
                if best < threshold:
                    ps[cnt] = m
                    pr[cnt] = i
                    po[cnt] = bj
                    pd[cnt] = best
                    cnt += 1
    return lb, ps[:cnt], pr[:cnt], po[:cnt], pd[:cnt]


_COMPILED = None


def near_scan(rob: np.ndarray, rbound: np.ndarray, groups: np.ndarray, obst: np.ndarray, obound: np.ndarray,
              threshold: float):
    """Per-sample lower bounds (n,) and the nearest pairs below ``threshold``.

    Args:
        rob: (n, S, 4) robot spheres per sample.  rbound: (n, Gr, 4) their group bounding spheres.
        groups: (Gr, k) int, sphere indices of each robot group (-1 = pad).
        obst: (n, N, 4) obstacle spheres.  obound: (n, Go, 4) their group bounding spheres.
        threshold: m.

    Returns:
        ``lb, (sample, robot, obstacle, clearance)`` as :meth:`SphereGeometry._near_scan` returns them.
    """
    global _COMPILED
    if _COMPILED is None:
        _COMPILED = require_numba().njit(cache=True)(_near_scan_loops)
    c = np.ascontiguousarray
    lb, ps, pr, po, pd = _COMPILED(c(rob, dtype=np.float64), c(rbound, dtype=np.float64), c(groups, dtype=np.int64),
                                   c(obst, dtype=np.float64), c(obound, dtype=np.float64), float(threshold))
    return lb, (ps, pr, po, pd)

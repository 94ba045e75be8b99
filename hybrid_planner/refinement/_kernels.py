"""Compiled narrowphase of the sphere geometry (optional: ``pip install 'hybrid-planner[fast]'``).

Two kernels, one per numpy form of :class:`SphereGeometry <hybrid_planner.refinement.geometry.SphereGeometry>`:

* :func:`near_scan` is the loop form of ``SphereGeometry._near_scan`` (up to ``SCAN_ALL_MAX``
  obstacle spheres): the same culling of (sample, robot group) by group bounding spheres, the same
  exact nearest obstacle sphere of every member of a close robot group over *all* obstacle spheres,
  the same tie rule (the lowest obstacle index) and the same pair order. Inside the scan it skips
  the obstacle groups whose bound already lies at or beyond a member's best distance (every sphere
  of such a group is strictly farther, so the result is the same to the bit), visiting the nearest
  obstacle group first: the scan costs about the close obstacle groups' spheres, not ``N``.
* :func:`near_groups` is the loop form of ``SphereGeometry._near_groups`` (above ``SCAN_ALL_MAX``):
  (sample, robot group, obstacle group) triples culled by their bounds, every close triple measured
  exactly; the same lower bounds (the bounds of the culled triples count), the same pairs in the
  same order, the same tie rule.

Compiled with numba they do not build the large temporary arrays of the numpy forms. The results
agree with the numpy forms to rounding (the group bounds are computed directly here and through a
matrix product there: 1e-14 m; tested). numba compiles them on first use and caches the machine
code next to this file.
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType
from typing import Any, TypeVar

import numpy as np

from ..errors import OptionalDependencyError

__all__ = ["HAVE_NUMBA", "require_numba", "near_scan", "near_groups", "least_clearance"]

_numba: ModuleType | None
try:  # pragma: no cover - depends on the environment
    import numba as _numba
except ImportError:  # pragma: no cover
    _numba = None

#: Whether numba is importable (then ``geometry_backend="auto"`` uses :func:`near_scan`).
HAVE_NUMBA = _numba is not None


def require_numba() -> ModuleType:
    """The ``numba`` module, or :class:`~hybrid_planner.errors.OptionalDependencyError` naming the extra."""
    if _numba is None:
        raise OptionalDependencyError("numba", "fast")
    return _numba


_F = TypeVar("_F", bound=Callable[..., Any])

#: what a narrowphase kernel returns: per-sample lower bounds (n,) m and the pairs below the
#: threshold, ``(sample, robot, obstacle) (P,)`` int64 and ``clearance (P,)`` m
_NearResult = tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


def _inline(fn: _F) -> _F:
    """``numba.njit(inline="always")`` when numba is installed, else ``fn`` itself.

    numba inlines such a helper into the compiled caller at its IR level, before LLVM sees it: the
    kernel that calls it is compiled as one loop nest, exactly as if the helper's lines stood in it.
    """
    return fn if _numba is None else _numba.njit(inline="always")(fn)


@_inline
def _clearance_to(cx, cy, cz, cr, spheres, m, j):
    """The clearance (m) of the sphere ``(cx, cy, cz, cr)`` to sphere ``j`` of ``spheres (n, N, 4)`` at
    sample ``m``: ``sqrt(dx*dx + dy*dy + dz*dz) - cr - r_j``, in this order (the numpy forms' bits)."""
    dx = cx - spheres[m, j, 0]
    dy = cy - spheres[m, j, 1]
    dz = cz - spheres[m, j, 2]
    return np.sqrt(dx * dx + dy * dy + dz * dz) - cr - spheres[m, j, 3]


@_inline
def _pair_buffers(n, S):
    """The outputs of a kernel over ``n`` samples of ``S`` robot spheres: the per-sample lower bounds
    ``lb (n,)`` (+inf) and room for one pair per (sample, robot sphere), ``sample, robot, obstacle``
    (int64) and ``clearance``, filled by :func:`_keep_pair`."""
    lb = np.full(n, np.inf)
    ps = np.empty(n * S, np.int64)
    pr = np.empty(n * S, np.int64)
    po = np.empty(n * S, np.int64)
    pd = np.empty(n * S)
    return lb, ps, pr, po, pd


@_inline
def _keep_pair(ps, pr, po, pd, cnt, m, i, j, d):
    """Write the pair (sample ``m``, robot sphere ``i``, obstacle sphere ``j``, clearance ``d``) at
    position ``cnt`` of the pair arrays; returns the next position."""
    ps[cnt] = m
    pr[cnt] = i
    po[cnt] = j
    pd[cnt] = d
    return cnt + 1


@_inline
def _group_bound_clearances(rbound, obound, m, g, gdist):
    """Fill ``gdist (Go,)`` with the clearances (m) of robot group ``g``'s bounding sphere to every
    obstacle group's at sample ``m`` (``rbound (n, Gr, 4)``, ``obound (n, Go, 4)``), less 1e-9 m as in
    numpy (a lower bound on every member pair); returns the least and its obstacle group."""
    bx, by, bz, br = rbound[m, g, 0], rbound[m, g, 1], rbound[m, g, 2], rbound[m, g, 3]
    gmin = np.inf
    hmin = 0
    for h in range(obound.shape[1]):
        d = _clearance_to(bx, by, bz, br, obound, m, h) - 1e-9
        gdist[h] = d
        if d < gmin:
            gmin = d
            hmin = h
    return gmin, hmin


@_inline
def _nearest_obstacle(rob, m, i, obst, ogroups, gdist, hmin):
    """The exact nearest obstacle sphere of robot sphere ``i`` at sample ``m`` (``rob (n, S, 4)``,
    ``obst (n, N, 4)``, ``ogroups (Go, ko)``): its clearance (m) and index.

    The nearest obstacle group ``hmin`` first, then the others in index order, each skipped when its
    bound ``gdist[h]`` is at or beyond the best so far (its spheres are then strictly farther: the
    bound is 1e-9 m below the true one). Ties keep the lowest obstacle index.
    """
    cx, cy, cz, cr = rob[m, i, 0], rob[m, i, 1], rob[m, i, 2], rob[m, i, 3]
    best = np.inf
    bj = -1
    for t in range(gdist.shape[0] + 1):
        h = hmin if t == 0 else t - 1
        if t > 0 and (h == hmin or gdist[h] >= best):
            continue
        for b in range(ogroups.shape[1]):
            j = ogroups[h, b]
            if j < 0:
                continue
            d = _clearance_to(cx, cy, cz, cr, obst, m, j)
            if d < best or (d == best and j < bj):
                best = d
                bj = j
    return best, bj


def _near_scan_loops(rob, rbound, groups, obst, obound, ogroups, threshold):
    """Loop form of :func:`near_scan` (arguments and results as there, the pairs as five arrays);
    compiled by :func:`_compiled`, its helpers inlined."""
    n, S = rob.shape[0], rob.shape[1]
    Gr, Go = rbound.shape[1], obound.shape[1]
    k = groups.shape[1]
    lb, ps, pr, po, pd = _pair_buffers(n, S)
    gdist = np.empty(Go)
    cnt = 0
    for m in range(n):
        for g in range(Gr):
            gmin, hmin = _group_bound_clearances(rbound, obound, m, g, gdist)
            if gmin >= threshold:
                if gmin < lb[m]:
                    lb[m] = gmin
                continue
            for a in range(k):
                i = groups[g, a]
                if i < 0:
                    continue
                best, bj = _nearest_obstacle(rob, m, i, obst, ogroups, gdist, hmin)
                if best < lb[m]:
                    lb[m] = best
                if best < threshold:
                    cnt = _keep_pair(ps, pr, po, pd, cnt, m, i, bj, best)
    return lb, ps[:cnt], pr[:cnt], po[:cnt], pd[:cnt]


def _near_groups_loops(rob, rbound, groups, obst, obound, ogroups, threshold):
    """Loop form of :func:`near_groups` (arguments and results as there, the pairs as five arrays);
    compiled by :func:`_compiled`, its helpers inlined."""
    n, S = rob.shape[0], rob.shape[1]
    Gr, Go = rbound.shape[1], obound.shape[1]
    k, ko = groups.shape[1], ogroups.shape[1]
    lb, ps, pr, po, pd = _pair_buffers(n, S)
    close = np.empty(Go, np.int64)
    cnt = 0
    for m in range(n):
        lbm = np.inf
        for g in range(Gr):
            bx, by, bz, br = rbound[m, g, 0], rbound[m, g, 1], rbound[m, g, 2], rbound[m, g, 3]
            nc = 0
            for h in range(Go):  # culled triples count with their bound; close ones are listed in order
                d = _clearance_to(bx, by, bz, br, obound, m, h) - 1e-9
                if d < threshold:
                    close[nc] = h
                    nc += 1
                elif d < lbm:
                    lbm = d
            if nc == 0:
                continue
            for a in range(k):
                i = groups[g, a]
                if i < 0:
                    continue
                cx, cy, cz, cr = rob[m, i, 0], rob[m, i, 1], rob[m, i, 2], rob[m, i, 3]
                best = np.inf
                bj = -1
                for c in range(nc):  # close obstacle groups in index order: strict < keeps the lowest index
                    h = close[c]
                    for b in range(ko):
                        j = ogroups[h, b]
                        if j < 0:
                            continue
                        d = _clearance_to(cx, cy, cz, cr, obst, m, j)
                        if d < best:
                            best = d
                            bj = j
                if best < lbm:
                    lbm = best
                if best < threshold:
                    cnt = _keep_pair(ps, pr, po, pd, cnt, m, i, bj, best)
        lb[m] = lbm
    return lb, ps[:cnt], pr[:cnt], po[:cnt], pd[:cnt]


def _least_clearance_loops(a, b):
    """The least of ``sqrt(dx*dx + dy*dy + dz*dz) - ra - rb`` over all pairs of ``a (Na, 4)`` and
    ``b (Nb, 4)``, with the operations of ``geometry._pairwise`` in its order (the same bits)."""
    best = np.inf
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            dx = a[i, 0] - b[j, 0]
            dy = a[i, 1] - b[j, 1]
            dz = a[i, 2] - b[j, 2]
            d = np.sqrt(dx * dx + dy * dy + dz * dz) - a[i, 3] - b[j, 3]
            if d < best:
                best = d
    return best


_COMPILED: dict[str, Callable[..., Any]] = {}


def _compiled(name: str) -> Callable[..., Any]:
    fn = _COMPILED.get(name)
    if fn is None:
        loops = {"scan": _near_scan_loops, "groups": _near_groups_loops, "least": _least_clearance_loops}[name]
        fn = _COMPILED[name] = require_numba().njit(cache=True)(loops)
    return fn


def _call(name: str, rob: np.ndarray, rbound: np.ndarray, groups: np.ndarray, obst: np.ndarray,
          obound: np.ndarray, ogroups: np.ndarray, threshold: float) -> _NearResult:
    c = np.ascontiguousarray
    lb, ps, pr, po, pd = _compiled(name)(
        c(rob, dtype=np.float64), c(rbound, dtype=np.float64), c(groups, dtype=np.int64),
        c(obst, dtype=np.float64), c(obound, dtype=np.float64), c(ogroups, dtype=np.int64), float(threshold))
    return lb, (ps, pr, po, pd)


def warm_kernels() -> None:
    """Compile (or load from numba's on-disk cache) every narrowphase kernel now, on a tiny input of
    the types the geometry always passes (float64, int64), so that no ``plan()`` call pays for it;
    which kernel a call needs depends on its obstacle count. A no-op without numba."""
    if not HAVE_NUMBA:
        return
    rob = np.zeros((1, 2, 4))
    rob[..., 3] = 0.01
    obst = rob + np.array([1.0, 0.0, 0.0, 0.0])
    groups = np.array([[0, 1]])
    for name in ("scan", "groups"):
        _call(name, rob, rob[:, :1], groups, obst, obst[:, :1], groups, 0.1)
    least_clearance(rob[0], obst[0])


def near_scan(rob: np.ndarray, rbound: np.ndarray, groups: np.ndarray, obst: np.ndarray, obound: np.ndarray,
              ogroups: np.ndarray, threshold: float) -> _NearResult:
    """Per-sample lower bounds (n,) and the nearest pairs below ``threshold`` (``SphereGeometry._near_scan``).

    Args:
        rob: (n, S, 4) robot spheres per sample.  rbound: (n, Gr, 4) their group bounding spheres.
        groups: (Gr, k) int, sphere indices of each robot group (-1 = pad).
        obst: (n, N, 4) obstacle spheres.  obound: (n, Go, 4) their group bounding spheres.
        ogroups: (Go, ko) int, obstacle indices of each obstacle group, increasing (-1 = pad).
        threshold: m.

    Returns:
        ``lb (n,), (sample, robot, obstacle, clearance) (P,)`` as ``SphereGeometry._near_scan`` returns
        them: the lower bound of a sample is the least exact clearance of its close robot groups'
        spheres and the least bound of its other robot groups.
    """
    return _call("scan", rob, rbound, groups, obst, obound, ogroups, threshold)


def near_groups(rob: np.ndarray, rbound: np.ndarray, groups: np.ndarray, obst: np.ndarray, obound: np.ndarray,
                ogroups: np.ndarray, threshold: float) -> _NearResult:
    """Per-sample lower bounds (n,) and the nearest pairs below ``threshold`` (``SphereGeometry._near_groups``).

    Arguments as :func:`near_scan`. A (sample, robot group, obstacle group) triple whose bound is
    below ``threshold`` is measured exactly, the others count with their bound: ``lb`` is the least
    of those, and each member of a robot group with a close triple gets its nearest obstacle sphere
    among the close triples' (ties: the lowest index), listed when below ``threshold``, in the order
    (sample, robot group, member).
    """
    return _call("groups", rob, rbound, groups, obst, obound, ogroups, threshold)


def least_clearance(a: np.ndarray, b: np.ndarray) -> float:
    """The least clearance (m) between the spheres ``a (Na, 4)`` and ``b (Nb, 4)`` (x, y, z, r): the
    minimum of ``geometry._pairwise(a, b)``, bit for bit, without its (Na, Nb) temporaries (numba
    required; see :data:`HAVE_NUMBA`). +inf when either set is empty."""
    c = np.ascontiguousarray
    return float(_compiled("least")(c(a, dtype=np.float64), c(b, dtype=np.float64)))

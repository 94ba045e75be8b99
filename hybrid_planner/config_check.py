"""Compiled configuration checks: is the arm at ``q`` clear of a set of obstacle spheres?

:class:`ConfigurationChecker` fuses the sphere forward kinematics of
:mod:`hybrid_planner.robot.fast_kinematics` with a bounding-sphere hierarchy on both sides, in one
compiled loop per batch of configurations (numba, the optional extra ``fast``):

* robot: per link, one bounding sphere rigid in its joint frame; within a link, chunks of up to
  ``robot_group`` spheres with their own bounds; then the spheres;
* obstacles: one bound of them all; chunks of ``obstacle_group`` consecutive spheres (order them
  spatially — the dataset's and the refinement's sphere arrays are ordered by link — for the
  culling to bite; the results never depend on the order); then the spheres.

A bound is only placed where the joint frames put it, and a sphere centre is only computed when its
chunk's bound comes close to an obstacle chunk. For ``clear`` of a large batch against one obstacle
set (``grid_min_batch``, 256) a distance grid of the obstacles is built first (cells of
``grid_cell_m`` = 5 cm, each holding the least clearance of its centre to the obstacle spheres,
capped; about 0.1-0.3 ms for a 61-sphere ghost): a link, chunk or sphere whose look-up, less its
distance to the cell centre (the scalar kernel: the cell's half diagonal), clears its radius plus
the margin is done; only spheres the grid cannot clear are measured against the obstacle chunks
near them.

Two kernels (``ConfigurationChecker(kernel=...)``), the same answers:

* ``"blocked"`` (the default): blocks of configurations; their joint frames in vectorised loops
  (:mod:`hybrid_planner.robot.fast_kinematics`), then on the grid path every link bound of the block
  looked up in three branch-free passes, the grid capped above the largest bound radius so that a
  link far from the obstacles is cleared there; per configuration only the links left open are
  taken down to chunks, spheres and pairs, the first pair below the margin ending it. About 3x
  the scalar kernel's ``clear`` against one ghost (``benchmarks/bench_checks.py``).
* ``"scalar"``: one configuration at a time, the grid capped at the sphere radii (the original).

:meth:`~ConfigurationChecker.clear` stops at the first pair below the margin;
:meth:`~ConfigurationChecker.min_clearance` is branch and bound (a bound at or beyond the least
clearance found so far is skipped). Both are exact for the sphere model: ``clear`` is True exactly
when every robot/obstacle pair's clearance ``|c - o| - r_c - r_o`` is at least the margin, and
``min_clearance`` is the least clearance over all pairs — the same numbers as
:func:`hybrid_planner.robot.sphere_kinematics.sphere_positions` followed by all pairwise distances, to rounding
(1e-12 m; ``tests/test_fast_geometry.py`` and ``tests/test_fk_blocked.py`` check both kernels
against that brute force). Bounds cull only when they clear by 1e-9 m more than needed, so
rounding in a bound never hides a pair.

Without numba the same answers come from the brute force itself (numpy, chunked); ``compiled``
says which runs. Speed: ``python benchmarks/bench_checks.py``.

Example::

    from hybrid_planner.config_check import ConfigurationChecker
    chk = ConfigurationChecker()                      # the Panda and its 61 spheres
    ok = chk.clear(q, ghost_spheres, margin_m=0.01)   # q (M, 7) rad, ghost (61, 4) or (M, 61, 4) m -> (M,) bool
    d = chk.min_clearance(q, ghost_spheres)           # (M,) m (+inf without obstacles)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ._validate import as_array, check_positive_int, check_range
from .errors import InputError, OutOfRangeError, ShapeError
from .refinement._kernels import _inline
from .robot import RobotModel
from .robot.fast_kinematics import SphereKinematics, _block_scratch, _frames_block_into, _jit, _joint_frames_into
from .robot.spheres import SphereModel

__all__ = ["ConfigurationChecker"]

_SLACK = 1e-9  # m: a bound culls only when it clears by this much more (rounding never hides a pair)


# ---------------------------------------------------------------------------- compiled loops
@_jit
def _bound_of(ob, idx, out):
    """``out (4,)``: the bound (mean centre, largest reach) of the spheres ``ob[idx]`` (-1 = skip): obstacle
    spheres, or bounding spheres, whose bound then bounds their contents."""
    gx = gy = gz = 0.0
    n = 0
    for b in range(idx.shape[0]):
        j = idx[b]
        if j >= 0:
            gx += ob[j, 0]
            gy += ob[j, 1]
            gz += ob[j, 2]
            n += 1
    gx, gy, gz = gx / n, gy / n, gz / n
    reach = 0.0
    for b in range(idx.shape[0]):
        j = idx[b]
        if j >= 0:
            dx, dy, dz = ob[j, 0] - gx, ob[j, 1] - gy, ob[j, 2] - gz
            r = np.sqrt(dx * dx + dy * dy + dz * dz) + ob[j, 3]
            if r > reach:
                reach = r
    out[0], out[1], out[2], out[3] = gx, gy, gz, reach


@_jit
def _obstacle_bounds_into(ob, ogroups, osuper, osuper_sph, tight, obound, osbound, whole):
    """Bounds of the obstacle chunks ``obound (Go, 4)``, super-chunks ``osbound (Gs, 4)`` and of all
    obstacles ``whole (1, 4)`` for ``ob (N, 4)``: with ``tight`` each from the spheres themselves,
    else (cheaper, per configuration) the upper levels from the bounds below them."""
    for h in range(ogroups.shape[0]):
        _bound_of(ob, ogroups[h], obound[h])
    if tight:
        for u in range(osuper_sph.shape[0]):
            _bound_of(ob, osuper_sph[u], osbound[u])
        _bound_of(ob, np.arange(ob.shape[0]), whole[0])
    else:
        for u in range(osuper.shape[0]):
            _bound_of(obound, osuper[u], osbound[u])
        _bound_of(osbound, np.arange(osuper.shape[0]), whole[0])


@_jit
def _apart(x0, x1, x2, r, B, h, need):
    """True when the sphere ``(x, r)`` clears the sphere ``B[h] (4,)`` by at least ``need`` (+ the 1e-9 m slack)."""
    s = r + B[h, 3] + need + 1e-9  # > 0: radii and margin are >= 0
    dx, dy, dz = x0 - B[h, 0], x1 - B[h, 1], x2 - B[h, 2]
    return dx * dx + dy * dy + dz * dz >= s * s


@_jit
def _gap(x0, x1, x2, r, B, h):
    """A lower bound (1e-9 m below the computed value) on the clearance of ``(x, r)`` and ``B[h]``."""
    dx, dy, dz = x0 - B[h, 0], x1 - B[h, 1], x2 - B[h, 2]
    return np.sqrt(dx * dx + dy * dy + dz * dz) - r - B[h, 3] - 1e-9


@_jit
def _beyond(x0, x1, x2, r, B, h, best):
    """``_gap(x, r, B, h) >= best`` without a square root (``best`` may be negative or +inf)."""
    s = r + B[h, 3] + best + 1e-9
    if s <= 0.0:
        return True
    dx, dy, dz = x0 - B[h, 0], x1 - B[h, 1], x2 - B[h, 2]
    return dx * dx + dy * dy + dz * dz >= s * s


@_inline
def _frame_point(R, p, j, c0, c1, c2):
    """``R_j c + p_j`` (m): the point ``c`` of joint ``j``'s frame in the world (frames ``R (nj, 3, 3)``,
    ``p (nj, 3)``; the blocked kernels' form is :func:`_block_point`)."""
    return (R[j, 0, 0] * c0 + R[j, 0, 1] * c1 + R[j, 0, 2] * c2 + p[j, 0],
            R[j, 1, 0] * c0 + R[j, 1, 1] * c1 + R[j, 1, 2] * c2 + p[j, 1],
            R[j, 2, 0] * c0 + R[j, 2, 1] * c1 + R[j, 2, 2] * c2 + p[j, 2])


@_inline
def _below_margin(z0, z1, z2, ri, ob, ogroups, obound, margin):
    """Whether the robot sphere ``(z, ri)`` comes closer than ``margin`` to an obstacle sphere: the pairs
    with the spheres of every obstacle chunk whose bound ``obound`` it does not clear (the grid kernels'
    last step, for a sphere the grid could not clear; the first pair below ``margin`` ends it)."""
    for g in range(ogroups.shape[0]):
        if _apart(z0, z1, z2, ri, obound, g, margin):
            continue
        for b in range(ogroups.shape[1]):
            o = ogroups[g, b]
            if o < 0:
                continue
            dx, dy, dz = z0 - ob[o, 0], z1 - ob[o, 1], z2 - ob[o, 2]
            if np.sqrt(dx * dx + dy * dy + dz * dz) - ri - ob[o, 3] < margin:
                return True
    return False


@_jit
def _scan(R, p, links, chunks, sph, ob, ogroups, osuper, obound, osbound, whole, margin, want_min, cent, near):
    """One configuration, its joint frames ``R (nj, 3, 3)``, ``p (nj, 3)`` given: ``clear`` (1.0 / 0.0,
    the first pair below ``margin`` ends it) or, with ``want_min``, the least clearance by branch and
    bound (a bound at or beyond the best so far is skipped)."""
    link_joint, link_c, link_r, link_chunk = links
    chunk_c, chunk_r, chunk_sph, chunk_joint = chunks
    sph_c, sph_r = sph
    Gs, ks, ko = osuper.shape[0], osuper.shape[1], ogroups.shape[1]
    best = np.inf
    if want_min:  # a first upper bound, greedily: the robot chunk nearest to the obstacles, its nearest obstacle chunk
        cb, gb = 0, np.inf
        for c in range(chunk_r.shape[0]):
            j = chunk_joint[c]
            y0, y1, y2 = _frame_point(R, p, j, chunk_c[c, 0], chunk_c[c, 1], chunk_c[c, 2])
            g = _gap(y0, y1, y2, chunk_r[c], whole, 0)
            if g < gb:
                cb, gb, b0, b1, b2 = c, g, y0, y1, y2
        hb, gb = 0, np.inf
        for h in range(ogroups.shape[0]):
            g = _gap(b0, b1, b2, chunk_r[cb], obound, h)
            if g < gb:
                hb, gb = h, g
        j = chunk_joint[cb]
        for i in range(chunk_sph[cb], chunk_sph[cb + 1]):
            z0, z1, z2 = _frame_point(R, p, j, sph_c[i, 0], sph_c[i, 1], sph_c[i, 2])
            for b in range(ko):
                o = ogroups[hb, b]
                if o >= 0:
                    dx, dy, dz = z0 - ob[o, 0], z1 - ob[o, 1], z2 - ob[o, 2]
                    d = np.sqrt(dx * dx + dy * dy + dz * dz) - sph_r[i] - ob[o, 3]
                    if d < best:
                        best = d
    for l in range(link_joint.shape[0]):  # distal links first (they meet the other robot most)
        j = link_joint[l]
        x0, x1, x2 = _frame_point(R, p, j, link_c[l, 0], link_c[l, 1], link_c[l, 2])
        rl = link_r[l]
        if _beyond(x0, x1, x2, rl, whole, 0, best) if want_min else _apart(x0, x1, x2, rl, whole, 0, margin):
            continue
        nn = 0
        for u in range(Gs):  # the obstacle super-chunks this link comes close to
            if not (_beyond(x0, x1, x2, rl, osbound, u, best) if want_min else _apart(x0, x1, x2, rl, osbound, u, margin)):
                near[nn] = u
                nn += 1
        for c in range(link_chunk[l], link_chunk[l + 1]):
            y0, y1, y2 = _frame_point(R, p, j, chunk_c[c, 0], chunk_c[c, 1], chunk_c[c, 2])
            rc = chunk_r[c]
            i0, i1 = chunk_sph[c], chunk_sph[c + 1]
            placed = False
            single = link_chunk[l + 1] - link_chunk[l] == 1  # the chunk's bound is the link's: tested already
            for t in range(nn):
                u = near[t]
                if not single and (_beyond(y0, y1, y2, rc, osbound, u, best) if want_min
                                   else _apart(y0, y1, y2, rc, osbound, u, margin)):
                    continue
                for e in range(ks):
                    h = osuper[u, e]
                    if h < 0:
                        continue
                    if _beyond(y0, y1, y2, rc, obound, h, best) if want_min else _apart(y0, y1, y2, rc, obound, h, margin):
                        continue
                    if not placed:  # this chunk's sphere centres, once
                        for i in range(i0, i1):
                            s0, s1, s2 = sph_c[i, 0], sph_c[i, 1], sph_c[i, 2]
                            for a in range(3):
                                cent[i - i0, a] = R[j, a, 0] * s0 + R[j, a, 1] * s1 + R[j, a, 2] * s2 + p[j, a]
                        placed = True
                    for i in range(i0, i1):
                        z0, z1, z2, ri = cent[i - i0, 0], cent[i - i0, 1], cent[i - i0, 2], sph_r[i]
                        for b in range(ko):
                            o = ogroups[h, b]
                            if o < 0:
                                continue
                            dx, dy, dz = z0 - ob[o, 0], z1 - ob[o, 1], z2 - ob[o, 2]
                            d = np.sqrt(dx * dx + dy * dy + dz * dz) - ri - ob[o, 3]
                            if want_min:
                                if d < best:
                                    best = d
                            elif d < margin:
                                return 0.0
    return best if want_min else 1.0


@_inline
def _cell_range(o, reach, lo, h, n):
    """Cells ``[i0, i1)`` along one axis (low corner ``lo``, cell size ``h``, ``n`` cells) within ``reach``
    of ``o`` (m), one cell more on either side."""
    return max(0, int(np.floor((o - reach - lo) / h)) - 1), min(n, int(np.ceil((o + reach - lo) / h)) + 1)


@_jit
def _grid_extent(ob, cap, h):
    """The grid of cell size ``h`` (m) over the spheres ``ob (N, 4)`` grown by ``cap``: its low corner
    ``lo (3,)`` m and cell counts ``n (3,)``."""
    lo = np.empty(3)
    n = np.empty(3, np.int64)
    for a in range(3):
        mn, mx = np.inf, -np.inf
        for j in range(ob.shape[0]):
            v0, v1 = ob[j, a] - ob[j, 3] - cap, ob[j, a] + ob[j, 3] + cap
            mn, mx = min(mn, v0), max(mx, v1)
        lo[a] = mn
        n[a] = max(1, int(np.ceil((mx - mn) / h)))
    return lo, n


@_jit
def _grid_build(ob, h, cap):
    """A distance grid of the obstacles ``ob (N, 4)``: ``D[cell] = min(cap, min_j |g - o_j| - r_j)`` at the
    cell centres ``g = lo + (index + 0.5) h``, over the obstacles' box grown by ``r_j + cap``.

    Returns ``(D (nx, ny, nz), lo (3,))``. A point outside the box is more than ``cap`` from every sphere."""
    N = ob.shape[0]
    lo, n = _grid_extent(ob, cap, h)
    D = np.full((n[0], n[1], n[2]), cap)
    for j in range(N):
        ox, oy, oz, r = ob[j, 0], ob[j, 1], ob[j, 2], ob[j, 3]
        reach = r + cap
        i0, i1 = _cell_range(ox, reach, lo[0], h, n[0])
        j0, j1 = _cell_range(oy, reach, lo[1], h, n[1])
        k0, k1 = _cell_range(oz, reach, lo[2], h, n[2])
        for ix in range(i0, i1):
            dx = lo[0] + (ix + 0.5) * h - ox
            for iy in range(j0, j1):
                dy = lo[1] + (iy + 0.5) * h - oy
                for iz in range(k0, k1):
                    dz = lo[2] + (iz + 0.5) * h - oz
                    d2 = dx * dx + dy * dy + dz * dz
                    t = D[ix, iy, iz] + r
                    if t > 0.0 and d2 >= t * t:  # no nearer than the value held (no square root needed)
                        continue
                    d = np.sqrt(d2) - r
                    if d < D[ix, iy, iz]:
                        D[ix, iy, iz] = d
    return D, lo


@_jit
def _grid_free(x0, x1, x2, need, D, lo, h, hd, cap):
    """True when the grid proves every obstacle sphere at least ``need`` from the point ``x``.

    ``h``: the *inverse* cell size; ``hd``: the cell's half diagonal (the distance may fall by that much
    between the cell centre and x); ``cap``: the grid's cap (outside its box every sphere is farther)."""
    f0, f1, f2 = (x0 - lo[0]) * h, (x1 - lo[1]) * h, (x2 - lo[2]) * h
    if f0 < 0.0 or f1 < 0.0 or f2 < 0.0 or f0 >= D.shape[0] or f1 >= D.shape[1] or f2 >= D.shape[2]:
        return cap >= need
    return D[int(f0), int(f1), int(f2)] - hd - 1e-9 >= need


@_jit
def _scan_grid(q, chain, links, chunks, sph, ob, ogroups, obound, margin, D, lo, h, hd, cap, R, p):
    """``clear`` for one configuration with a distance grid of one obstacle set: links, chunks, then
    spheres are cleared by grid look-ups; a sphere the grid cannot clear is measured against the
    obstacle chunks its bound comes close to (1.0 / 0.0; the first pair below ``margin`` ends it)."""
    parent, rot, trans, kind, axis, iq, zaxis = chain
    link_joint, link_c, link_r, link_chunk = links
    chunk_c, chunk_r, chunk_sph, chunk_joint = chunks
    sph_c, sph_r = sph
    _joint_frames_into(q, parent, rot, trans, kind, axis, iq, zaxis, R, p)
    for l in range(link_joint.shape[0]):
        j = link_joint[l]
        x0, x1, x2 = _frame_point(R, p, j, link_c[l, 0], link_c[l, 1], link_c[l, 2])
        if _grid_free(x0, x1, x2, link_r[l] + margin, D, lo, h, hd, cap):
            continue
        single = link_chunk[l + 1] - link_chunk[l] == 1
        for c in range(link_chunk[l], link_chunk[l + 1]):
            if not single:
                y0, y1, y2 = _frame_point(R, p, j, chunk_c[c, 0], chunk_c[c, 1], chunk_c[c, 2])
                if _grid_free(y0, y1, y2, chunk_r[c] + margin, D, lo, h, hd, cap):
                    continue
            for i in range(chunk_sph[c], chunk_sph[c + 1]):
                z0, z1, z2 = _frame_point(R, p, j, sph_c[i, 0], sph_c[i, 1], sph_c[i, 2])
                ri = sph_r[i]
                if _grid_free(z0, z1, z2, ri + margin, D, lo, h, hd, cap):
                    continue
                if _below_margin(z0, z1, z2, ri, ob, ogroups, obound, margin):
                    return 0.0
    return 1.0


@_jit
def _clear_grid_loops(Q, chain, links, chunks, sph, ob, ogroups, margin, h, cap):
    """``clear`` (1.0 / 0.0) of every configuration ``Q (M, nq)`` against one obstacle set ``ob (N, 4)``, N >= 1."""
    M = Q.shape[0]
    nj = chain[0].shape[0]
    out = np.empty(M)
    R = np.empty((nj, 3, 3))
    p = np.empty((nj, 3))
    obound = np.empty((ogroups.shape[0], 4))
    for g in range(ogroups.shape[0]):
        _bound_of(ob, ogroups[g], obound[g])
    D, lo = _grid_build(ob, h, cap)
    hd = 0.5 * np.sqrt(3.0) * h
    for m in range(M):
        out[m] = _scan_grid(Q[m], chain, links, chunks, sph, ob, ogroups, obound, margin, D, lo, 1.0 / h, hd, cap, R, p)
    return out


@_inline
def _scan_scratch(nj, kmax, ogroups, osuper):
    """The scratch arrays of :func:`_scan` for ``nj`` joints, chunks of at most ``kmax`` robot spheres, the
    obstacle chunks ``ogroups`` and super-chunks ``osuper``: the frames ``R (nj, 3, 3)``, ``p (nj, 3)``, the
    chunk's sphere centres ``cent (kmax, 3)``, the bounds ``obound (Go, 4)``, ``osbound (Gs, 4)``, the
    super-chunks near a link ``near (Gs,)`` and the bound of all obstacles ``whole (1, 4)``."""
    return (np.empty((nj, 3, 3)), np.empty((nj, 3)), np.empty((kmax, 3)), np.empty((ogroups.shape[0], 4)),
            np.empty((osuper.shape[0], 4)), np.empty(osuper.shape[0], np.int64), np.empty((1, 4)))


@_jit
def _check_loops(Q, chain, links, chunks, sph, obst, ogroups, osuper, osuper_sph, margin, want_min, kmax):
    """Per configuration ``Q (M, nq)``: 1.0 / 0.0 (clear by ``margin``) or the least clearance (m).

    ``obst (K, N, 4)`` with K = 1 (one obstacle set for all) or K = M (one per configuration);
    ``ogroups (Go, ko)`` obstacle chunks, ``osuper (Gs, ks)`` chunks per super-chunk and
    ``osuper_sph (Gs, ko * ks)`` its spheres (-1 = pad)."""
    M, K, N = Q.shape[0], obst.shape[0], obst.shape[1]
    parent, rot, trans, kind, axis, iq, zaxis = chain
    nj = parent.shape[0]
    out = np.empty(M)
    R, p, cent, obound, osbound, near, whole = _scan_scratch(nj, kmax, ogroups, osuper)
    for m in range(M):
        if N == 0:
            out[m] = np.inf if want_min else 1.0
            continue
        k = m if K > 1 else 0
        if m == 0 or K > 1:
            _obstacle_bounds_into(obst[k], ogroups, osuper, osuper_sph, K == 1, obound, osbound, whole)
        _joint_frames_into(Q[m], parent, rot, trans, kind, axis, iq, zaxis, R, p)
        out[m] = _scan(R, p, links, chunks, sph, obst[k], ogroups, osuper, obound, osbound, whole, margin,
                       want_min, cent, near)
    return out


# ---------------------------------------------------------------------------- blocked kernels
# The "blocked" kernel (ConfigurationChecker(kernel="blocked"), the default): frames per block of
# configurations (fast_kinematics._frames_block_into), every link bound of the block tested against
# the distance grid in vectorisable passes, then per configuration only the links the grid left
# open, down to chunks, spheres and pairs (the first pair below the margin ends it). Its grid is
# capped above every bound radius (so a far link is cleared at once) and built row by row over each
# sphere's ball; its look-ups measure the distance to the cell centre instead of assuming the half
# diagonal. The results are those of the scalar kernels above (both are exact for the sphere model).
@_jit
def _grid_build_rows(ob, h, cap):
    """:func:`_grid_build`'s ``D``, ``lo`` (the same sums: bit for bit in the tests), faster: per
    obstacle sphere only the rows of cells within ``r + cap`` of its centre, a cell more either side
    (beyond, a cell's distance is at least ``cap``: no change), each row's minimum in one
    vectorisable loop."""
    N = ob.shape[0]
    lo, n = _grid_extent(ob, cap, h)
    D = np.full((n[0], n[1], n[2]), cap)
    zc = np.empty(n[2])  # cell centres along z, as _grid_build computes them
    for iz in range(n[2]):
        zc[iz] = lo[2] + (iz + 0.5) * h
    for j in range(N):
        ox, oy, oz, r = ob[j, 0], ob[j, 1], ob[j, 2], ob[j, 3]
        reach = r + cap
        i0, i1 = _cell_range(ox, reach, lo[0], h, n[0])
        j0, j1 = _cell_range(oy, reach, lo[1], h, n[1])
        for ix in range(i0, i1):
            dx = lo[0] + (ix + 0.5) * h - ox
            for iy in range(j0, j1):
                dy = lo[1] + (iy + 0.5) * h - oy
                dxy = dx * dx + dy * dy
                w2 = reach * reach - dxy
                if w2 < 0.0:  # the row misses the ball
                    continue
                w = np.sqrt(w2)  # the row's cells within the ball, one cell more either side
                k0 = max(0, int(np.floor((oz - w - lo[2]) / h)) - 1)
                k1 = min(n[2], int(np.ceil((oz + w - lo[2]) / h)) + 1)
                if k1 > k0:
                    _row_min(D[ix, iy, k0:k1], zc[k0:k1], oz, dxy, r)
    return D, lo


@_jit
def _row_min(row, zc, oz, dxy, r):
    """``row[t] = min(row[t], sqrt(dxy + (zc[t] - oz)**2) - r)``: one grid row against one sphere (m)."""
    for t in range(row.shape[0]):
        dz = zc[t] - oz
        d = np.sqrt(dxy + dz * dz) - r
        v = row[t]
        row[t] = d if d < v else v


@_jit
def _grid_free_at(x0, x1, x2, need, Df, n, lo, h, cap):
    """True when the grid ``Df`` (flat, shape ``n``) proves every obstacle sphere at least ``need`` (m)
    from the point ``x``: the distance held at a cell centre ``g``, less ``|x - g|`` (the distance to
    the obstacles changes no faster than the point moves), less the 1e-9 m slack, is ``need`` or more.
    Outside the grid's box every sphere is farther than ``cap``."""
    f0, f1, f2 = (x0 - lo[0]) / h, (x1 - lo[1]) / h, (x2 - lo[2]) / h
    if not (f0 >= 0.0 and f1 >= 0.0 and f2 >= 0.0 and f0 < n[0] and f1 < n[1] and f2 < n[2]):
        return cap >= need
    g0, g1, g2 = np.floor(f0), np.floor(f1), np.floor(f2)
    v = Df[int((g0 * n[1] + g1) * n[2] + g2)] - 1e-9 - need
    e0 = x0 - (lo[0] + (g0 + 0.5) * h)
    e1 = x1 - (lo[1] + (g1 + 0.5) * h)
    e2 = x2 - (lo[2] + (g2 + 0.5) * h)
    return v >= 0.0 and v * v >= e0 * e0 + e1 * e1 + e2 * e2


@_jit
def _grid_pass(Fj, c0, c1, c2, need, nb, Df, n, lo, h, cap, near, idx, e2, ins):
    """:func:`_grid_free_at` for the point ``R_j c + p_j`` of every configuration ``b < nb`` of a block
    (``Fj (12, B)``: one joint's frames): ``near[b]`` = not proven free. Three branch-free passes
    (cells and offsets; the look-ups; the tests) so that the first and last vectorise.
    Scratch: ``idx``, ``e2 (B,)`` float, ``ins (B,)`` bool."""
    lo0, lo1, lo2 = lo[0], lo[1], lo[2]
    fn0, fn1, fn2 = float(n[0]), float(n[1]), float(n[2])
    ih = 1.0 / h
    for b in range(nb):
        x0 = Fj[0, b] * c0 + Fj[1, b] * c1 + Fj[2, b] * c2 + Fj[9, b]
        x1 = Fj[3, b] * c0 + Fj[4, b] * c1 + Fj[5, b] * c2 + Fj[10, b]
        x2 = Fj[6, b] * c0 + Fj[7, b] * c1 + Fj[8, b] * c2 + Fj[11, b]
        f0, f1, f2 = (x0 - lo0) * ih, (x1 - lo1) * ih, (x2 - lo2) * ih
        ins[b] = (f0 >= 0.0) & (f1 >= 0.0) & (f2 >= 0.0) & (f0 < fn0) & (f1 < fn1) & (f2 < fn2)
        g0 = np.floor(min(max(f0, 0.0), fn0 - 1.0))  # a cell of the grid, the nearest when outside
        g1 = np.floor(min(max(f1, 0.0), fn1 - 1.0))
        g2 = np.floor(min(max(f2, 0.0), fn2 - 1.0))
        d0 = x0 - (lo0 + (g0 + 0.5) * h)
        d1 = x1 - (lo1 + (g1 + 0.5) * h)
        d2 = x2 - (lo2 + (g2 + 0.5) * h)
        e2[b] = d0 * d0 + d1 * d1 + d2 * d2
        idx[b] = (g0 * fn1 + g1) * fn2 + g2  # exact: an integer below 2**53
    for b in range(nb):
        idx[b] = Df[int(idx[b])]
    near_outside = not (cap >= need)  # outside the box every sphere is farther than cap
    for b in range(nb):
        v = idx[b] - 1e-9 - need  # idx now holds the looked-up distances
        near[b] = (not ((v >= 0.0) & (v * v >= e2[b]))) if ins[b] else near_outside


@_jit
def _block_point(F, j, b, c0, c1, c2):
    """``R_j c + p_j`` (m) of configuration ``b`` of a block of frames ``F (nj, 12, B)``."""
    return (F[j, 0, b] * c0 + F[j, 1, b] * c1 + F[j, 2, b] * c2 + F[j, 9, b],
            F[j, 3, b] * c0 + F[j, 4, b] * c1 + F[j, 5, b] * c2 + F[j, 10, b],
            F[j, 6, b] * c0 + F[j, 7, b] * c1 + F[j, 8, b] * c2 + F[j, 11, b])


@_jit
def _link_clear(F, b, l, links, chunks, sph, ob, ogroups, obound, margin, Df, n, lo, h, cap):
    """Link ``l`` of configuration ``b`` of the block ``F``, its bound not cleared by the grid: its
    chunks, then spheres by grid look-ups, then the spheres left against the obstacle chunks near
    them. False at the first pair below ``margin``."""
    link_joint, link_c, link_r, link_chunk = links
    chunk_c, chunk_r, chunk_sph, chunk_joint = chunks
    sph_c, sph_r = sph
    j = link_joint[l]
    single = link_chunk[l + 1] - link_chunk[l] == 1  # the chunk's bound is the link's: tested already
    for c in range(link_chunk[l], link_chunk[l + 1]):
        if not single:
            y0, y1, y2 = _block_point(F, j, b, chunk_c[c, 0], chunk_c[c, 1], chunk_c[c, 2])
            if _grid_free_at(y0, y1, y2, chunk_r[c] + margin, Df, n, lo, h, cap):
                continue
        for i in range(chunk_sph[c], chunk_sph[c + 1]):
            z0, z1, z2 = _block_point(F, j, b, sph_c[i, 0], sph_c[i, 1], sph_c[i, 2])
            ri = sph_r[i]
            if _grid_free_at(z0, z1, z2, ri + margin, Df, n, lo, h, cap):
                continue
            if _below_margin(z0, z1, z2, ri, ob, ogroups, obound, margin):
                return False
    return True


@_jit
def _clear_grid_blocked(Q, bchain, links, chunks, sph, ob, ogroups, margin, h, cap, B):
    """``clear`` (1.0 / 0.0) of every configuration ``Q (M, nq)`` against one obstacle set ``ob (N, 4)``,
    N >= 1, in blocks of ``B``; ``cap`` (m) at least the largest bound radius + margin + the cell's
    half diagonal, so that the grid decides every bound far from the obstacles."""
    parent, rows, coefs, nterms, kind, axis, iq, zaxis = bchain
    link_joint, link_c, link_r, link_chunk = links
    M, L = Q.shape[0], link_joint.shape[0]
    out = np.empty(M)
    B = min(B, max(M, 1))  # no larger scratch than the batch needs
    X, Sn, Cs, F = _block_scratch(Q.shape[1], parent.shape[0], B)
    near = np.empty((L, B), np.bool_)
    idx, e2, ins = np.empty(B), np.empty(B), np.empty(B, np.bool_)
    obound = np.empty((ogroups.shape[0], 4))
    for g in range(ogroups.shape[0]):
        _bound_of(ob, ogroups[g], obound[g])
    D, lo = _grid_build_rows(ob, h, cap)
    n = np.array(D.shape, dtype=np.int64)
    Df = D.reshape(D.size)
    for m0 in range(0, M, B):
        nb = min(B, M - m0)
        _frames_block_into(Q, m0, nb, parent, rows, coefs, nterms, kind, axis, iq, zaxis, X, Sn, Cs, F)
        for l in range(L):
            _grid_pass(F[link_joint[l]], link_c[l, 0], link_c[l, 1], link_c[l, 2], link_r[l] + margin, nb,
                       Df, n, lo, h, cap, near[l], idx, e2, ins)
        for b in range(nb):
            res = 1.0
            for l in range(L):  # distal links first
                if near[l, b] and not _link_clear(F, b, l, links, chunks, sph, ob, ogroups, obound, margin,
                                                  Df, n, lo, h, cap):
                    res = 0.0
                    break
            out[m0 + b] = res
    return out


@_jit
def _check_blocked(Q, bchain, links, chunks, sph, obst, ogroups, osuper, osuper_sph, margin, want_min, kmax, B):
    """:func:`_check_loops` with the frames computed per block of ``B`` configurations."""
    parent, rows, coefs, nterms, kind, axis, iq, zaxis = bchain
    M, K, N = Q.shape[0], obst.shape[0], obst.shape[1]
    nj = parent.shape[0]
    out = np.empty(M)
    B = min(B, max(M, 1))  # no larger scratch than the batch needs
    X, Sn, Cs, F = _block_scratch(Q.shape[1], nj, B)
    R, p, cent, obound, osbound, near, whole = _scan_scratch(nj, kmax, ogroups, osuper)
    if N == 0:
        out[:] = np.inf if want_min else 1.0
        return out
    for m0 in range(0, M, B):
        nb = min(B, M - m0)
        _frames_block_into(Q, m0, nb, parent, rows, coefs, nterms, kind, axis, iq, zaxis, X, Sn, Cs, F)
        for b in range(nb):
            m = m0 + b
            k = m if K > 1 else 0
            if m == 0 or K > 1:
                _obstacle_bounds_into(obst[k], ogroups, osuper, osuper_sph, K == 1, obound, osbound, whole)
            for j in range(nj):
                for a in range(3):
                    for c in range(3):
                        R[j, a, c] = F[j, 3 * a + c, b]
                    p[j, a] = F[j, 9 + a, b]
            out[m] = _scan(R, p, links, chunks, sph, obst[k], ogroups, osuper, obound, osbound, whole, margin,
                           want_min, cent, near)
    return out


def _bound(centres: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, float]:
    """A bounding sphere (centre (3,), radius) of spheres ``centres (k, 3)``, ``radii (k,)``: the mean centre."""
    c = centres.mean(axis=0)
    return c, float(np.max(np.linalg.norm(centres - c, axis=1) + radii))


def _chunks(n: int, size: int) -> np.ndarray:
    """(G, size) int index chunks of 0..n-1, consecutive, -1 padded."""
    G = -(-n // size)
    out = np.full((G, size), -1, dtype=np.int64)
    idx = np.arange(n)
    out.reshape(-1)[:n] = idx
    return out


def _kd_order(centres: np.ndarray, group: int) -> np.ndarray:
    """(N,) an order of the points ``centres (N, 3)`` in which consecutive runs of ``group`` (and of
    ``group**2``) are spatially compact: recursive splits at the median of the widest axis, the left
    part a multiple of ``group**2`` (above that size) or of ``group``, so the chunks nest."""
    return _kd_order_loops(np.ascontiguousarray(centres, dtype=np.float64), int(group))


@_jit
def _kd_order_loops(centres, group):
    """:func:`_kd_order` compiled (a Python recursion cost about 0.2 ms per call, a tenth of a 4096-
    configuration ``clear``): the splits in place on one permutation, depth first, left part first
    (so the leaves end up in the recursion's order), a stack of pending segments ``[a, b)``."""
    N = centres.shape[0]
    perm = np.arange(N)
    stack = np.empty((N + 2, 2), np.int64)
    stack[0, 0], stack[0, 1] = 0, N
    top = 1
    while top > 0:
        top -= 1
        a, b = stack[top, 0], stack[top, 1]
        n = b - a
        if n <= group:
            continue
        unit = group * group if n > group * group else group
        left = min(max(unit, int(round(n / 2 / unit)) * unit), n - 1)
        axis, widest = 0, -1.0
        for k in range(3):  # the widest axis (the first of equals, as np.argmax)
            lo_, hi_ = np.inf, -np.inf
            for t in range(a, b):
                v = centres[perm[t], k]
                lo_, hi_ = min(lo_, v), max(hi_, v)
            if hi_ - lo_ > widest:
                axis, widest = k, hi_ - lo_
        seg = perm[a:b].copy()
        key = np.empty(n)
        for t in range(n):
            key[t] = centres[seg[t], axis]
        srt = np.argsort(key, kind="mergesort")  # stable
        for t in range(n):
            perm[a + t] = seg[srt[t]]
        stack[top, 0], stack[top, 1] = a + left, b  # the right part after the left one
        stack[top + 1, 0], stack[top + 1, 1] = a, a + left
        top += 2
    return perm


def _brute_min(spheres: np.ndarray, obst: np.ndarray) -> np.ndarray:
    """(M,) least clearance of ``spheres (M, S, 4)`` against ``obst (K, N, 4)`` (K in {1, M}), all pairs."""
    d = np.sqrt(((spheres[:, :, None, :3] - obst[:, None, :, :3]) ** 2).sum(axis=-1))
    return (d - spheres[:, :, None, 3] - obst[:, None, :, 3]).min(axis=(1, 2))


class ConfigurationChecker:
    """Is the arm clear of obstacle spheres, for many configurations at once? (compiled; see the module)

    Args:
        robot: the robot (default :func:`hybrid_planner.robot.load_panda`).
        spheres: its sphere model (default ``load_sphere_model("panda")``, 61 spheres).
        robot_group: robot spheres per chunk within a link (>= 1).
        obstacle_group: consecutive obstacle spheres per chunk (>= 1).
        kernel: ``"blocked"`` (default: frames and the grid's link tests per block of
            ``kinematics.block_size`` configurations) or ``"scalar"`` (one configuration at a time,
            the original kernels); the same answers.

    Attributes:
        compiled: True when the numba kernel runs; False: the numpy brute force gives the same answers.
        kinematics: the :class:`~hybrid_planner.robot.fast_kinematics.SphereKinematics` in use.
        kernel: the kernel in use.
    """

    def __init__(self, robot: RobotModel | None = None, spheres: SphereModel | None = None, *,
                 robot_group: int = 4, obstacle_group: int = 4, kernel: str = "blocked"):
        self.kinematics = kin = SphereKinematics(robot, spheres, kernel=kernel)
        self.kernel = kin.kernel
        self.robot, self.spheres = kin.robot, kin.spheres
        self.robot_group = check_positive_int("robot_group", robot_group)
        self.obstacle_group = check_positive_int("obstacle_group", obstacle_group)
        self.compiled = kin.compiled
        sm = self.spheres
        links = list(sm.link_names)
        order, link_joint, link_c, link_r, link_chunk = [], [], [], [], [0]
        chunk_c, chunk_r, chunk_sph, chunk_joint = [], [], [0], []
        for name in links[::-1]:  # distal links first: a colliding configuration is found sooner
            idx = sm.indices_of(name)
            j = kin.joint_of_sphere[idx]
            if np.any(j != j[0]):  # cannot happen: a link frame has one parent joint
                raise InputError("spheres", f"the spheres of link {name!r} sit on different joints")
            c, r = kin.centers_joint[idx], kin.radii[idx]
            lc, lr = _bound(c, r)
            link_joint.append(int(j[0]))
            link_c.append(lc)
            link_r.append(lr)
            for a in range(0, idx.size, self.robot_group):
                sl = slice(a, a + self.robot_group)
                cc, cr = _bound(c[sl], r[sl])
                chunk_c.append(cc)
                chunk_r.append(cr)
                chunk_joint.append(int(j[0]))
                order.extend(idx[sl].tolist())
                chunk_sph.append(len(order))
            link_chunk.append(len(chunk_c))
        #: (S,) original sphere index of each position in the kernel's order (chunks contiguous)
        self.sphere_order = np.array(order, dtype=np.int64)
        f, i = np.float64, np.int64
        self._links = (np.array(link_joint, i), np.array(link_c, f), np.array(link_r, f), np.array(link_chunk, i))
        self._chunks = (np.array(chunk_c, f), np.array(chunk_r, f), np.array(chunk_sph, i), np.array(chunk_joint, i))
        self._sph = (np.ascontiguousarray(kin.centers_joint[self.sphere_order]),
                     np.ascontiguousarray(kin.radii[self.sphere_order]))
        self._kmax = int(np.diff(self._chunks[2]).max())
        #: (m) the largest bound radius (link, chunk or sphere): the blocked kernel's grid cap covers it
        self._max_bound_r = float(max(self._links[2].max(), self._chunks[1].max(), self._sph[1].max()))
        self._trees: dict = {}  # (n, obstacle_group) -> _obstacle_tree(n)

    #: ``clear`` of at least this many configurations against one obstacle set first builds a distance
    #: grid of the obstacles (cells of ``grid_cell_m``; about 0.3 ms for a 61-sphere ghost) and clears
    #: links, chunks and spheres by look-ups in it; smaller batches use the bounding-sphere hierarchy
    grid_min_batch = 256
    #: (m) the grid's cell. The blocked kernel's look-ups (distance to the cell centre) and its higher
    #: cap make 5 cm cells pay (a smaller grid, built faster; 5-10 cm time alike); the scalar kernel
    #: was tuned at 4 cm (``benchmarks/bench_checks.py`` runs it so)
    grid_cell_m = 0.05

    # ------------------------------------------------------------------ inputs
    def _inputs(self, q: ArrayLike, obstacles: ArrayLike, check_limits: bool) -> tuple[np.ndarray, np.ndarray]:
        Q = self.kinematics.check_q(q)
        if check_limits:
            self.robot.limits.check_positions(Q, "q")
        ob = as_array("obstacles", obstacles, ndim_options=(2, 3))
        if ob.shape[-1] != 4:
            raise ShapeError("obstacles", f"expected (N, 4) or (M, N, 4) spheres (x, y, z, r) m, got {ob.shape}")
        if ob.ndim == 3 and ob.shape[0] != Q.shape[0]:
            raise ShapeError("obstacles", f"expected one obstacle set per configuration, (M={Q.shape[0]}, N, 4), "
                                          f"or one for all, (N, 4); got {ob.shape}")
        if ob.size and np.any(ob[..., 3] < 0):
            raise OutOfRangeError("obstacles", f"radii (column 3) must be >= 0 m, got min {ob[..., 3].min():.6g}")
        ob = np.ascontiguousarray(ob[None] if ob.ndim == 2 else ob, dtype=np.float64)
        return Q, ob

    def _run(self, Q, ob, margin: float, want_min: bool) -> np.ndarray:
        if not self.compiled:
            return self._reference(Q, ob, margin, want_min)
        og, su, su_sph = self._obstacle_tree(ob.shape[1])
        if ob.shape[1] > self.obstacle_group:  # chunks of nearby spheres (from the first set): tighter bounds
            ob = np.ascontiguousarray(ob[:, _kd_order(ob[0, :, :3], self.obstacle_group)])
        kin = self.kinematics
        blocked = self.kernel == "blocked"
        B = check_positive_int("block_size", kin.block_size)
        if not want_min and ob.shape[0] == 1 and ob.shape[1] and Q.shape[0] >= self.grid_min_batch:
            h = float(self.grid_cell_m)
            hd = 0.5 * np.sqrt(3.0) * h
            if blocked:  # every bound test decidable: far links are cleared at once
                return _clear_grid_blocked(Q, kin.block_chain_arrays(), self._links, self._chunks, self._sph, ob[0],
                                           og, float(margin), h, self._max_bound_r + margin + hd + 1e-6, B)
            cap = float(self._sph[1].max()) + margin + hd  # every sphere test decidable
            return _clear_grid_loops(Q, kin.chain_arrays(), self._links, self._chunks, self._sph, ob[0], og,
                                     float(margin), h, cap)
        if blocked:
            return _check_blocked(Q, kin.block_chain_arrays(), self._links, self._chunks, self._sph, ob, og, su, su_sph,
                                  float(margin), bool(want_min), self._kmax, B)
        return _check_loops(Q, kin.chain_arrays(), self._links, self._chunks, self._sph, ob, og, su, su_sph,
                            float(margin), bool(want_min), self._kmax)

    def _obstacle_tree(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Chunks (Go, g) of ``n`` obstacles, super-chunks (Gs, g) of chunks and their spheres (Gs, g * g)
        (kept per ``(n, g)``: read-only, built once)."""
        g = self.obstacle_group
        key = (n, g)
        tree = self._trees.get(key)
        if tree is None:
            og = _chunks(n, g)
            su = _chunks(og.shape[0], g)
            su_sph = np.where(su[:, :, None] >= 0, og[np.maximum(su, 0)], -1).reshape(su.shape[0], g * g)
            su_sph = np.ascontiguousarray(su_sph)
            for arr in (og, su, su_sph):
                arr.setflags(write=False)
            if len(self._trees) > 32:
                self._trees.clear()
            tree = self._trees[key] = (og, su, su_sph)
        return tree

    def _reference(self, Q, ob, margin, want_min, chunk: int = 512) -> np.ndarray:
        """The numpy brute force (the fallback without numba): FK, then every pair."""
        from .robot.sphere_kinematics import sphere_positions

        out = np.empty(Q.shape[0])
        if ob.shape[1] == 0:
            out[:] = np.inf if want_min else 1.0
            return out
        for a in range(0, Q.shape[0], chunk):
            rob = sphere_positions(self.robot, self.spheres, Q[a:a + chunk], check_limits=False)
            o = ob if ob.shape[0] == 1 else ob[a:a + chunk]
            d = _brute_min(rob, o)
            out[a:a + chunk] = d if want_min else (d >= margin)
        return out

    # ------------------------------------------------------------------ API
    def clear(self, q: ArrayLike, obstacles: ArrayLike, margin_m: float = 0.0, *,
              check_limits: bool = True) -> np.ndarray | bool:
        """Whether each configuration keeps every robot sphere at least ``margin_m`` from every obstacle sphere.

        Args:
            q: (M, 7) or (7,) rad; finite; within the position limits unless ``check_limits=False``.
            obstacles: (N, 4) spheres (x, y, z, r) m, the same for every configuration, or (M, N, 4),
                one set per configuration; radii >= 0; N = 0 is clear.
            margin_m: required clearance, surface to surface, in [0, 1] m.

        Returns:
            (M,) bool (or a bool for (7,)): True when ``min clearance >= margin_m``.
        """
        Q, ob = self._inputs(q, obstacles, check_limits)
        margin = check_range("margin_m", margin_m, 0.0, 1.0)
        out = self._run(Q, ob, margin, False) > 0.5
        return bool(out[0]) if np.ndim(q) == 1 else out

    def min_clearance(self, q: ArrayLike, obstacles: ArrayLike, *, check_limits: bool = True) -> np.ndarray | float:
        """Least clearance ``|c - o| - r_c - r_o`` over all robot/obstacle sphere pairs, per configuration.

        Args:
            q: (M, 7) or (7,) rad.  obstacles: (N, 4) or (M, N, 4) m, as in :meth:`clear`.

        Returns:
            (M,) m (or a float for (7,)); negative = penetration; +inf when N = 0.
        """
        Q, ob = self._inputs(q, obstacles, check_limits)
        out = self._run(Q, ob, 0.0, True)
        return float(out[0]) if np.ndim(q) == 1 else out

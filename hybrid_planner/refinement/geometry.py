"""Sphere geometry for the refinement: path samples, near pairs (with group culling), Jacobians.

The path between two steps is joint-linear, ``q(α) = (1 - α) q_a + α q_b``, and the obstacles
move linearly between their per-step positions (radii too, so forecast inflation is continuous).

**Why samples prove a whole path clear.** The clearance of a sphere pair,
``d = |c - o| - r_c - r_o``, is 1-Lipschitz in the relative motion, so along a segment between two
samples ``d(τ) >= (d_a + d_b - Λ) / 2`` where ``Λ`` bounds the length of the relative motion:
the robot sphere's arc length is at most ``Σ_j |Δq_j| L_j(s)`` (``L_j(s)``: a kinematic-chain
bound on the distance of sphere ``s``'s centre from joint ``j``'s axis, see
:func:`arc_length_coefficients`), the obstacle's path is a straight line plus its radius change.
Each interval gets enough samples that ``Λ <= spacing`` on every segment, so clearance >=
``margin`` at the samples implies clearance >= ``margin - spacing / 2`` everywhere between.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import overload

import numpy as np

from .._validate import check_choice
from ..robot import RobotModel
from ..robot.sphere_kinematics import sphere_jacobians, sphere_point_jacobians, sphere_positions
from ..robot.spheres import SphereModel
from ._kernels import HAVE_NUMBA, least_clearance, near_groups, near_scan, require_numba

__all__ = ["PathEvaluation", "SphereGeometry", "arc_length_coefficients", "GEOMETRY_BACKENDS"]

#: Narrowphase implementations: ``auto`` (numba when installed, else numpy), ``numpy``, ``numba``
#: (``pip install 'hybrid-planner[fast]'``). They agree to rounding.
GEOMETRY_BACKENDS = ("auto", "numpy", "numba")

_GROUP = 4  # spheres per culling group (robot: within one link; obstacles: consecutive indices)


def arc_length_coefficients(robot: RobotModel, spheres: SphereModel) -> np.ndarray:
    """(S, nv) m/rad: ``L[s, j]`` bounds |c_s - o_j| for every configuration (0 if joint j does not move s).

    ``|c_s - o_j| <= Σ |t_k| + |c_s^J|`` over the joint placements ``t_k`` on the chain from joint j
    to the sphere's parent joint J, plus the centre's distance from J's origin (triangle inequality).
    So a sphere centre moving along a joint-linear path ``Δq`` travels at most ``Σ_j |Δq_j| L[s, j]``.
    """
    model = robot.model
    L = np.zeros((spheres.n_spheres, model.nv))
    for s, (link, c) in enumerate(zip(spheres.links, spheres.centers_link)):
        frame = model.frames[robot.frame_id(link)]
        J = frame.parentJoint
        cj = frame.placement.act(np.asarray(c, dtype=float))
        acc = float(np.linalg.norm(cj))
        k = J
        while k > 0:
            iv = model.joints[k].idx_v
            L[s, iv] = acc
            acc += float(np.linalg.norm(model.jointPlacements[k].translation))
            k = model.parents[k]
    return L


def _groups(labels: list, size: int) -> np.ndarray:
    """Padded index groups (G, size) (-1 = pad): consecutive runs of equal label, chunked."""
    out = []
    start = 0
    n = len(labels)
    while start < n:
        end = start
        while end < n and labels[end] == labels[start]:
            end += 1
        for a in range(start, end, size):
            idx = list(range(a, min(a + size, end)))
            out.append(idx + [-1] * (size - len(idx)))
        start = end
    return np.array(out, dtype=int).reshape(-1, size)


@functools.lru_cache(maxsize=16)
def _obstacle_groups(n: int) -> np.ndarray:
    return _groups([i // _GROUP for i in range(n)], _GROUP) if n else np.zeros((0, _GROUP), dtype=int)


def _pairwise_mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Like :func:`_pairwise` for batches (n, Na, 4) x (n, Nb, 4) via one batched matmul (fast).

    ``|a - b|^2 = |a|^2 + |b|^2 - 2 a.b`` loses ~1e-16 m^2 to cancellation; 1e-9 m is subtracted so
    the result stays a lower bound (it only culls and bounds; exact clearances come from elsewhere).
    """
    d2 = np.matmul(a[..., :3], b[..., :3].transpose(0, 2, 1))
    d2 *= -2.0
    d2 += np.einsum("nic,nic->ni", a[..., :3], a[..., :3])[:, :, None]
    d2 += np.einsum("njc,njc->nj", b[..., :3], b[..., :3])[:, None, :]
    np.maximum(d2, 0.0, out=d2)
    d = np.sqrt(d2, out=d2)
    d -= a[..., 3][:, :, None] + 1e-9
    d -= b[..., 3][:, None, :]
    return d


def _pairwise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Clearances (..., Na, Nb) between spheres ``a (..., Na, 4)`` and ``b (..., Nb, 4)`` (coordinate-wise: fast)."""
    d = a[..., :, None, 0] - b[..., None, :, 0]
    d2 = d * d
    for k in (1, 2):
        d = a[..., :, None, k] - b[..., None, :, k]
        d2 = d2 + d * d
    return np.sqrt(d2) - a[..., :, None, 3] - b[..., None, :, 3]



@dataclass(frozen=True)
class PathEvaluation:
    """Sphere clearances along the path after the fixed prefix, at adaptively placed samples.

    Interval ``k`` (0..nf-1) runs from step ``n_fixed - 1 + k`` to the next. Samples sit at every
    step from ``n_fixed - 1`` on, and between steps where a segment could hide a clearance below
    ``resolve_lb`` (bisection, down to ``2**-max_bisections`` of a step).

    Attributes:
        time: (M,) sample times in steps from the phase start, increasing.
        interval: (M,) interval of each sample (the last step belongs to the last interval, α = 1).
        alpha: (M,) position within the interval, [0, 1].
        q: (M, 7) rad.  robot: (M, S, 4) and obstacles: (M, N, 4) world spheres.
        seg_len: (M-1,) m, the bound Λ on relative sphere motion over each segment.
        sample_lb: (M,) lower bound on each sample's least clearance (exact where < ``threshold``).
        pair_sample, pair_robot, pair_obstacle: (P,) int: for every sample and robot sphere whose
            nearest obstacle sphere is closer than ``threshold``, that nearest pair.
        pair_clearance: (P,) m.
        min_clearance: least clearance over samples and pairs, exact (m; +inf without obstacles).
        min_time: where (steps; NaN without obstacles).
        path_lb: proven lower bound on the clearance along the whole joint-linear path (m).
        resolved: every segment either provably clears ``resolve_lb`` or is no longer than ``spacing``.
        threshold: the pair threshold (m).
        out_of_time: the ``deadline`` of :meth:`SphereGeometry.evaluate` cut the sampling short.
    """

    time: np.ndarray
    interval: np.ndarray
    alpha: np.ndarray
    q: np.ndarray
    robot: np.ndarray
    obstacles: np.ndarray
    seg_len: np.ndarray
    sample_lb: np.ndarray
    pair_sample: np.ndarray
    pair_robot: np.ndarray
    pair_obstacle: np.ndarray
    pair_clearance: np.ndarray
    min_clearance: float
    min_time: float
    path_lb: float
    resolved: bool
    threshold: float
    #: the evaluation's deadline stopped the bisection (or the least-clearance scan) early: the
    #: bounds are still valid lower bounds, ``resolved`` is False, nothing more is proven
    out_of_time: bool = False

    @property
    def n_samples(self) -> int:
        return int(self.time.size)


@functools.lru_cache(maxsize=8)
def _projection(n: int) -> np.ndarray:
    """A fixed random vector of length ``n`` (read-only), for hashing obstacle columns."""
    w = np.random.default_rng(0x5EED).standard_normal(n)
    w.setflags(write=False)
    return w


def _distinct_columns(rows: np.ndarray) -> np.ndarray:
    """Indices of the obstacle columns of ``rows (R, N, 4)`` that do not repeat an earlier column
    exactly on every row (sorted). Columns are hashed by a fixed random projection, and every
    candidate repeat is confirmed by exact comparison (a hash collision only keeps a column)."""
    N = rows.shape[1]
    flat = rows.transpose(1, 0, 2).reshape(N, -1)
    _, first, inverse = np.unique(flat @ _projection(flat.shape[1]), return_index=True, return_inverse=True)
    ref = first[inverse.ravel()]
    cand = np.flatnonzero(ref != np.arange(N))
    if cand.size == 0:
        return np.arange(N)
    same = np.all(flat[cand] == flat[ref[cand]], axis=1)
    keep = np.ones(N, dtype=bool)
    keep[cand[same]] = False
    return np.flatnonzero(keep)


def _bounding(spheres: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """Bounding spheres (..., G, 4) of index groups (G, k) (-1 = pad) of ``spheres (..., S, 4)``."""
    valid = groups >= 0
    g = np.where(valid, groups, 0)
    members = spheres[..., g, :]  # (..., G, k, 4)
    cnt = valid.sum(axis=1)
    centre = (members[..., :3] * valid[..., None]).sum(axis=-2) / cnt[:, None]
    reach = np.linalg.norm(members[..., :3] - centre[..., None, :], axis=-1) + members[..., 3]
    reach = np.where(valid, reach, 0.0).max(axis=-1)
    return np.concatenate([centre, reach[..., None]], axis=-1)


#: one measured chunk of samples: its times (n,) in steps and what ``SphereGeometry._eval`` returned
#: for them, ``(q (n, 7), robot (n, S, 4), obstacles (n, N, 4), lb (n,), (sample, robot, obstacle,
#: clearance) pairs)`` (pair samples index the chunk)
_Chunk = tuple[np.ndarray, tuple]


@dataclass(frozen=True)
class _Samples:
    """What the adaptive sampling of :meth:`SphereGeometry.evaluate` measured, in time order.

    Attributes:
        chunks: the measured chunks in measuring order (:data:`_Chunk`).
        order: (M,) int, the measuring position of each sample in time order (a stable argsort).
        ts: (M,) sample times in steps, increasing.  lbs: (M,) m, each sample's lower bound.
        length: (M-1,) m, the bound Λ on relative sphere motion over each segment.
        resolved: every segment provably clears ``resolve_lb`` or is no longer than ``spacing``
            (False when a sample fell below ``stop_below`` / the threshold, or the deadline cut in).
        cut: the deadline stopped the sampling during a bisection round.
    """

    chunks: list[_Chunk]
    order: np.ndarray
    ts: np.ndarray
    lbs: np.ndarray
    length: np.ndarray
    resolved: bool
    cut: bool


def _segment_bounds(ts: np.ndarray, lbs: np.ndarray, lam: np.ndarray, s0: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per segment between consecutive samples ``ts (M,)`` (steps): its duration ``dt (M-1,)`` (steps),
    its motion bound ``length = Λ_interval * dt (M-1,)`` (m; ``lam (nf,)`` m per interval after step
    ``s0``) and the proven clearance bound ``(lb_a + lb_b - length) / 2 (M-1,)`` (m) from the
    sample bounds ``lbs (M,)``."""
    dt = np.diff(ts)
    length = lam[np.clip(np.floor(ts[:-1]).astype(int) - s0, 0, lam.size - 1)] * dt
    seg_lb = 0.5 * (lbs[:-1] + lbs[1:] - length)
    return dt, length, seg_lb


def _split_times(ts: np.ndarray, lbs: np.ndarray, dt: np.ndarray, length: np.ndarray, idx: np.ndarray,
                 spacing: float, resolve_lb: float, min_dt: float) -> np.ndarray:
    """New sample times (steps) inside the segments ``idx`` (starting at ``ts[idx]``; arrays as
    :func:`_segment_bounds`).

    Each segment is split into as many pieces as its end clearances suggest (at least 2, none
    shorter than ``min_dt`` steps): pieces of length <= max(spacing, 2 (min lb - resolve_lb)) (m)
    would clear ``resolve_lb`` if the clearance does not dip in between; if it does, the next round
    splits again.
    """
    room = np.maximum(spacing, 2.0 * (np.minimum(lbs[idx], lbs[idx + 1]) - resolve_lb))
    pieces = np.clip(np.ceil(length[idx] / room - 1e-9), 2, np.floor(dt[idx] / min_dt + 1e-9)).astype(int)
    seg = np.repeat(np.arange(idx.size), pieces - 1)
    frac = (np.arange(seg.size) - np.repeat(np.cumsum(pieces - 1) - (pieces - 1), pieces - 1) + 1) / pieces[seg]
    return ts[idx][seg] + frac * dt[idx][seg]


def _samples_in_order(chunks: list[_Chunk], order: np.ndarray) -> tuple:
    """The chunks' samples and pairs concatenated in time order ``order (M,)``.

    Returns:
        ``q (M, 7)`` rad, ``robot (M, S, 4)`` and ``obstacles (M, N, 4)`` world spheres, and the pairs
        ``sample, robot, obstacle (P,)`` int (samples re-indexed to time order) and ``clearance (P,)`` m.
    """
    qs = np.concatenate([c[1][0] for c in chunks])[order]
    rob = np.concatenate([c[1][1] for c in chunks])[order]
    obst = np.concatenate([c[1][2] for c in chunks])[order]
    inv = np.empty_like(order)
    inv[order] = np.arange(order.size)
    offs = np.cumsum([0] + [c[0].size for c in chunks])
    ps = np.concatenate([inv[c[1][4][0] + offs[n]] for n, c in enumerate(chunks)])
    pr = np.concatenate([c[1][4][1] for c in chunks]).astype(int)
    po = np.concatenate([c[1][4][2] for c in chunks]).astype(int)
    pd = np.concatenate([c[1][4][3] for c in chunks])
    return qs, rob, obst, ps, pr, po, pd


def _least_clearance(lbs: np.ndarray, rob: np.ndarray, obst: np.ndarray, threshold: float,
                     deadline: float | None) -> tuple[np.ndarray, float, int, bool]:
    """The exact least sample clearance, from the sample bounds ``lbs (M,)`` (m; exact below ``threshold``).

    When every bound is at or above ``threshold``, the samples are measured exactly against all
    obstacle spheres (``rob (M, S, 4)``, ``obst (M, N, 4)``) in order of their bound until the next
    bound is no lower than the best so far; a ``deadline`` (``time.perf_counter()`` s, read before each
    sample) that passes stops the scan at the least unscanned bound (a valid bound, not exact).

    Returns:
        ``lbs`` (a copy, measured samples made exact), the least clearance (m), its sample (-1 when
        every bound is +inf) and whether the deadline stopped the scan.
    """
    lbs = lbs.copy()
    if lbs.min() < threshold:
        where = int(np.argmin(lbs))
        return lbs, float(lbs[where]), where, False
    best, where = np.inf, -1
    for m in np.argsort(lbs):
        if lbs[m] >= best:
            break
        if deadline is not None and time.perf_counter() >= deadline:
            return lbs, float(lbs[m]), m, True
        exact = least_clearance(rob[m], obst[m]) if HAVE_NUMBA else float(_pairwise(rob[m], obst[m]).min())
        lbs[m] = exact
        if exact < best:
            best, where = exact, m
    return lbs, best, where, False



class SphereGeometry:
    """Robot spheres along joint-linear paths, against (moving) obstacle spheres.

    Args:
        robot: the robot model.
        spheres: its sphere model.
        backend: one of :data:`GEOMETRY_BACKENDS` (the narrowphase; results agree to rounding).
    """

    def __init__(self, robot: RobotModel, spheres: SphereModel, backend: str = "auto") -> None:
        spheres.check_robot(robot)
        check_choice("backend", backend, GEOMETRY_BACKENDS)
        if backend == "numba":
            require_numba()
        #: the narrowphase in use: "numba" (compiled, :mod:`._kernels`) or "numpy"
        self.backend = "numba" if backend == "numba" or (backend == "auto" and HAVE_NUMBA) else "numpy"
        self.robot = robot
        self.spheres = spheres
        self.n_spheres = spheres.n_spheres
        self.arc = arc_length_coefficients(robot, spheres)  # (S, 7)
        self.groups = _groups(list(spheres.links), _GROUP)  # (G, k)
        names = list(spheres.link_names)
        self.link_of_sphere = np.array([names.index(n) for n in spheres.links], dtype=np.int64)
        self._groups_padded = np.where(self.groups >= 0, self.groups, self.n_spheres)
        # group bounding spheres are rigid in their link: one FK call gives spheres and bounds
        valid = self.groups >= 0
        g = np.where(valid, self.groups, 0)
        c = spheres.centers_link[g]
        centre = (c * valid[..., None]).sum(axis=1) / valid.sum(axis=1)[:, None]
        reach = np.where(valid, np.linalg.norm(c - centre[:, None], axis=-1) + spheres.radii[g], 0.0).max(axis=1)
        links = tuple(spheres.links) + tuple(spheres.links[int(i[0])] for i in self.groups)
        self._combined = SphereModel(links, np.vstack([spheres.centers_link, centre]),
                                     np.concatenate([spheres.radii, reach]), name=f"{spheres.name}+bounds")
        self.ee_rigid, self.ee_rigid_centers = self._ee_rigid_spheres()

    def _ee_rigid_spheres(self) -> tuple[np.ndarray, np.ndarray]:
        """(k,) indices of the spheres fixed in the end-effector frame, and their centres there (k, 3) m.

        Found numerically: a sphere is rigid with the end effector when its centre in the
        end-effector frame is the same (to 1e-9 m) at five configurations (the home and four
        fixed ones spread over the joint range).
        """
        from ..robot import HOME_Q
        from ..robot.pose import transform_from_pose

        lim = self.robot.limits
        frac = np.array([[0.2, 0.7, 0.4, 0.6, 0.3, 0.8, 0.5], [0.8, 0.3, 0.6, 0.2, 0.7, 0.4, 0.1],
                         [0.5, 0.5, 0.9, 0.4, 0.1, 0.6, 0.9], [0.3, 0.1, 0.2, 0.8, 0.5, 0.2, 0.3]])
        q = np.vstack([HOME_Q, lim.q_min + frac * (lim.q_max - lim.q_min)])
        P = self.positions(q)[..., :3]
        T = transform_from_pose(self.robot.ee_pose(q, check_limits=False))
        local = np.einsum("nji,nsj->nsi", T[:, :3, :3], P - T[:, None, :3, 3])  # R^T (p - t)
        rigid = np.flatnonzero(np.ptp(local, axis=0).max(axis=1) < 1e-9)
        return rigid, local[0, rigid]

    # ------------------------------------------------------------------ kinematics
    def positions(self, q: np.ndarray) -> np.ndarray:
        """(M, S, 4) world spheres of ``q (M, 7)`` (no limit check: certification must see any trajectory)."""
        return sphere_positions(self.robot, self.spheres, q, check_limits=False)

    def jacobians(self, q: np.ndarray) -> np.ndarray:
        """(M, S, 3, 7) sphere-centre Jacobians (m/rad)."""
        return sphere_jacobians(self.robot, self.spheres, q, check_limits=False)

    def point_jacobians(self, q: np.ndarray, sample: np.ndarray, sphere: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centres (R, 3) m and Jacobians (R, 3, 7) m/rad of the pairs (``q[sample[r]]``, ``sphere[r]``)."""
        return sphere_point_jacobians(self.robot, self.spheres, q, sample, sphere, check_limits=False)

    def interval_motion(self, q: np.ndarray, obstacles: np.ndarray, n_fixed: int) -> np.ndarray:
        """(nf,) m: bound Λ on any robot-obstacle relative motion over each interval after the prefix."""
        a = np.arange(n_fixed - 1, q.shape[0] - 1)
        rob = (np.abs(q[a + 1] - q[a]) @ self.arc.T).max(axis=1)
        if obstacles.shape[1]:
            do = obstacles[a + 1] - obstacles[a]
            rob = rob + (np.linalg.norm(do[..., :3], axis=-1) + np.abs(do[..., 3])).max(axis=1)
        return rob

    # ------------------------------------------------------------------ evaluation
    def _eval(self, q, obstacles, obs_bounds, t, threshold, s0, reduced=None):
        T = q.shape[0]
        step_a = np.clip(np.floor(t).astype(int), s0, T - 2)
        alpha = t - step_a
        w = alpha[:, None]
        qs = (1 - w) * q[step_a] + w * q[step_a + 1]
        allsph = sphere_positions(self.robot, self._combined, qs, check_limits=False)
        S = self.n_spheres
        rob, rbound = allsph[:, :S], allsph[:, S:]
        w3 = alpha[:, None, None]
        obst = (1 - w3) * obstacles[step_a] + w3 * obstacles[step_a + 1]
        n = t.size
        empty = np.zeros(0, dtype=int)
        if obstacles.shape[1] == 0:
            return qs, rob, obst, np.full(n, np.inf), (empty, empty, empty, np.zeros(0))
        if reduced is None:
            obound = (1 - w3) * obs_bounds[step_a] + w3 * obs_bounds[step_a + 1]
            lb, pairs = self._near(rob, rbound, obst, obound, threshold)
            return qs, rob, obst, lb, pairs
        # samples before the last interval see the obstacle columns in ``cols`` only: the others
        # repeat one of them on every row those samples interpolate (see ``evaluate``)
        cols, red_bounds = reduced
        early = step_a + 1 <= T - 2
        lb = np.empty(n)
        parts = []
        for sel, use_cols, bounds in ((np.flatnonzero(early), cols, red_bounds),
                                      (np.flatnonzero(~early), None, obs_bounds)):
            if sel.size == 0:
                continue
            sa, ww = step_a[sel], w3[sel]
            ob = (1 - ww) * bounds[sa] + ww * bounds[sa + 1]
            o = obst[sel] if use_cols is None else obst[sel][:, use_cols]
            lb_s, (ps, pr, po, pd) = self._near(rob[sel], rbound[sel], o, ob, threshold)
            lb[sel] = lb_s
            parts.append((sel[ps], pr, po if use_cols is None else use_cols[po], pd))
        pairs = tuple(np.concatenate([p[k] for p in parts]) for k in range(4))
        return qs, rob, obst, lb, (pairs[0].astype(int), pairs[1].astype(int), pairs[2].astype(int), pairs[3])

    #: with a deadline, :meth:`evaluate` measures about this many (sample x sphere) pairs between two
    #: reads of the clock (4 samples at 2,048 obstacle spheres: ~2 ms)
    CHUNK_UNITS = 8192

    #: up to this many obstacle spheres each close (sample, robot group) is measured against all of
    #: them (one matmul); above it, per obstacle group (many forecast members, terminal holds)
    SCAN_ALL_MAX = 128

    def _near(self, rob, rbound, obst, obound, threshold):
        """Per-sample lower bounds and the nearest pairs below ``threshold`` of robot spheres
        ``rob (n, S, 4)`` (group bounds ``rbound``) against ``obst (n, N, 4)`` (group bounds ``obound``)."""
        N = obst.shape[1]
        if self.backend == "numba":  # the same two forms, compiled (equal to rounding), for any N
            kernel = near_scan if N <= self.SCAN_ALL_MAX else near_groups
            return kernel(rob, rbound, self.groups, obst, obound, _obstacle_groups(N), threshold)
        if N <= self.SCAN_ALL_MAX:
            return self._near_scan(rob, rbound, obst, obound, threshold)
        return self._near_groups(rob, rbound, obst, obound, threshold)

    def _near_scan(self, rob, rbound, obst, obound, threshold):
        """:meth:`_near` culling (sample, robot group) pairs; each close one against every obstacle sphere."""
        n = rob.shape[0]
        empty = np.zeros(0, dtype=int)
        gd = _pairwise_mm(rbound, obound).min(axis=2)  # (n, Gr) lower bounds
        close = gd < threshold
        lb = np.where(close, np.inf, gd).min(axis=1)
        sel = np.argwhere(close)
        if sel.size == 0:
            return lb, (empty, empty, empty, np.zeros(0))
        far = np.array([1e6, 1e6, 1e6, 0.0])
        robp = np.concatenate([rob, np.broadcast_to(far, (n, 1, 4))], axis=1)
        members = self._groups_padded[sel[:, 1]]  # (s, k), pad -> far dummy sphere
        m = sel[:, 0]
        A = robp[m[:, None], members]  # (s, k, 4)
        # per-sample obstacle data once; |a - b|^2 = |a|^2 + |b|^2 - 2 a.b with one batched matmul
        BT = np.ascontiguousarray(obst[..., :3].transpose(0, 2, 1))  # (n, 3, N)
        bn = np.einsum("ncj,ncj->nj", BT, BT)  # (n, N)
        d2 = np.matmul(A[..., :3], BT[m])  # (s, k, N)
        d2 *= -2.0
        d2 += np.einsum("skc,skc->sk", A[..., :3], A[..., :3])[:, :, None]
        d2 += bn[m][:, None, :]
        np.maximum(d2, 0.0, out=d2)
        d = np.sqrt(d2, out=d2)
        d -= A[..., 3][:, :, None]
        d -= obst[..., 3][m][:, None, :]
        j = d.argmin(axis=2)  # (s, k)
        dmin = np.take_along_axis(d, j[..., None], axis=2)[..., 0]
        np.minimum.at(lb, sel[:, 0], dmin.min(axis=1))
        hit = np.argwhere(dmin < threshold)
        pairs = (sel[hit[:, 0], 0], members[hit[:, 0], hit[:, 1]], j[hit[:, 0], hit[:, 1]], dmin[hit[:, 0], hit[:, 1]])
        return lb, pairs

    def _near_groups(self, rob, rbound, obst, obound, threshold):
        """:meth:`_near` culling (sample, robot group, obstacle group) triples."""
        S = self.n_spheres
        n = rob.shape[0]
        empty = np.zeros(0, dtype=int)
        # robot-group bounds against obstacle-group bounds cull (sample, robot group, obstacle group)
        # triples; the spheres of each remaining triple are measured exactly. Spheres of a culled group
        # are at least the bound (>= threshold) away, so every pair below the threshold is found and
        # each robot sphere's nearest obstacle sphere among them is exact.
        gd = _pairwise_mm(rbound, obound)  # (n, Gr, Go) lower bounds
        close = gd < threshold
        lb = np.where(close, np.inf, gd).min(axis=(1, 2))
        trip = np.argwhere(close)  # (P, 3): sample, robot group, obstacle group
        if trip.size == 0:
            return lb, (empty, empty, empty, np.zeros(0))
        far = np.array([1e6, 1e6, 1e6, 0.0])
        N = obst.shape[1]
        robp = np.concatenate([rob, np.broadcast_to(far, (n, 1, 4))], axis=1)
        obsp = np.concatenate([obst, np.broadcast_to(far, (n, 1, 4))], axis=1)
        m = trip[:, 0]
        rmem = self._groups_padded[trip[:, 1]]  # (P, k), pad -> far dummy sphere S
        og = _obstacle_groups(N)
        omem = np.where(og >= 0, og, N)[trip[:, 2]]  # (P, k), pad -> far dummy sphere N
        A = robp[m[:, None], rmem]  # (P, k, 4)
        B = obsp[m[:, None], omem]  # (P, k, 4)
        d = _pairwise(A, B)  # (P, k, k) exact; coordinate-wise is faster than a batched matmul of 4 x 4 blocks
        j = d.argmin(axis=2)  # (P, k)
        dmin = np.take_along_axis(d, j[..., None], axis=2)[..., 0]
        oidx = np.take_along_axis(omem, j, axis=1)  # (P, k) obstacle sphere of each robot member
        dmin = np.where(rmem < S, dmin, np.inf)  # pads never count
        # argwhere lists triples sorted by (sample, robot group, obstacle group): each (sample, robot
        # group) is one contiguous run; reduce each run to every member's nearest obstacle sphere
        # (ties: the lowest obstacle index, as a scan over all obstacles would pick)
        P = trip.shape[0]
        new_run = np.ones(P, dtype=bool)
        new_run[1:] = (m[1:] != m[:-1]) | (trip[1:, 1] != trip[:-1, 1])
        starts = np.flatnonzero(new_run)
        run_of = np.cumsum(new_run) - 1
        dbest = np.minimum.reduceat(dmin, starts, axis=0)  # (Q, k)
        row = np.where(dmin == dbest[run_of], np.arange(P)[:, None], P)
        first = np.minimum.reduceat(row, starts, axis=0)  # (Q, k) the run's row holding the minimum
        np.minimum.at(lb, m[starts], dbest.min(axis=1))
        q_idx, i_idx = np.nonzero(dbest < threshold)
        if q_idx.size == 0:
            return lb, (empty, empty, empty, np.zeros(0))
        r0 = starts[q_idx]
        pairs = (m[r0], rmem[r0, i_idx], oidx[first[q_idx, i_idx], i_idx], dbest[q_idx, i_idx])
        return lb, pairs

    @overload
    def evaluate(self, q: np.ndarray, obstacles: np.ndarray, n_fixed: int, *, threshold: float, resolve_lb: float,
                 spacing: float, min_substeps: int = ..., max_bisections: int = ...,
                 stop_below: float = ..., deadline: None = ...) -> PathEvaluation: ...

    @overload
    def evaluate(self, q: np.ndarray, obstacles: np.ndarray, n_fixed: int, *, threshold: float, resolve_lb: float,
                 spacing: float, min_substeps: int = ..., max_bisections: int = ...,
                 stop_below: float = ..., deadline: float | None = ...) -> PathEvaluation | None: ...

    def evaluate(self, q: np.ndarray, obstacles: np.ndarray, n_fixed: int, *, threshold: float, resolve_lb: float,
                 spacing: float, min_substeps: int = 1, max_bisections: int = 5,
                 stop_below: float = -np.inf, deadline: float | None = None) -> PathEvaluation | None:
        """Adaptive samples of ``q (T, 7)`` from step ``n_fixed - 1`` on, against ``obstacles (T, N, 4)``.

        Args:
            threshold: pairs with clearance below this are listed (m).
            resolve_lb: a segment is bisected while its proven clearance bound is below this ...
            spacing: ... and its motion bound Λ exceeds this (m).
            min_substeps: uniform samples per interval to start from.
            max_bisections: a segment is halved at most this many times.
            stop_below: stop refining as soon as a sample's clearance is below this (the path then
                fails a certificate anyway; the samples so far still serve the QP). ``resolved`` is False.
            deadline: ``time.perf_counter()`` seconds, or None (no bound: the default, and then nothing
                below changes). With a deadline the samples are measured in chunks of about
                ``CHUNK_UNITS / (N + S)`` with the clock read before each: when it passes the deadline
                before every step has been measured, None is returned (nothing is proven); when it passes
                during the bisection, the evaluation ends there with ``resolved=False`` and
                ``out_of_time=True`` — every bound in it is still a valid lower bound, so a path cut short
                is never proven clear.
        """
        s0 = n_fixed - 1
        lam = self.interval_motion(q, obstacles, n_fixed)
        bounds = self._broadphase_bounds(obstacles, s0)
        samples = self._sample_adaptively(q, obstacles, bounds, lam, s0, threshold=threshold, resolve_lb=resolve_lb,
                                          spacing=spacing, min_substeps=min_substeps, max_bisections=max_bisections,
                                          stop_below=stop_below, deadline=deadline)
        if samples is None:
            return None  # not every step was measured: nothing to prove from
        return self._path_evaluation(samples, q.shape[0], s0, obstacles.shape[1], threshold, deadline)

    def _broadphase_bounds(self, obstacles: np.ndarray, s0: int) -> tuple[np.ndarray | None, tuple | None]:
        """Obstacle group bounding spheres for the culling of :meth:`_eval`.

        Returns:
            ``obs_bounds (T, Go, 4)`` of all ``obstacles (T, N, 4)`` (None without obstacles), and
            ``reduced``: ``(cols, bounds (T, Gc, 4))`` when some obstacle columns repeat an earlier
            column on rows ``s0 .. T-2`` (a terminal hold's copies, see ``forecast.with_terminal_hold``):
            they add nothing before the last interval, so samples there see the columns ``cols`` only;
            else None.
        """
        T, N = obstacles.shape[0], obstacles.shape[1]
        obs_bounds = _bounding(obstacles, _obstacle_groups(N)) if N else None
        if N and T - 1 - s0 >= 2:
            cols = _distinct_columns(obstacles[s0:T - 1])
            if cols.size < N:
                return obs_bounds, (cols, _bounding(obstacles[:, cols], _obstacle_groups(cols.size)))
        return obs_bounds, None

    def _measure(self, q: np.ndarray, obstacles: np.ndarray, bounds: tuple, t_new: np.ndarray, threshold: float,
                 s0: int, deadline: float | None) -> tuple[list, bool]:
        """Measure the samples at times ``t_new (n,)`` (steps) of ``q (T, 7)`` against ``obstacles (T, N, 4)``.

        Without a deadline all at once; with one (``time.perf_counter()`` s) in chunks of about
        ``CHUNK_UNITS / (N + S)`` samples, the clock read before each. ``bounds``: from
        :meth:`_broadphase_bounds`.

        Returns:
            the measured chunks (:data:`_Chunk`, in order) and whether the deadline stopped the
            measuring before every sample was measured.
        """
        obs_bounds, reduced = bounds
        if deadline is None:
            return [(t_new, self._eval(q, obstacles, obs_bounds, t_new, threshold, s0, reduced))], False
        size = max(1, int(self.CHUNK_UNITS // (obstacles.shape[1] + self.n_spheres)))
        chunks: list[_Chunk] = []
        for a in range(0, t_new.size, size):
            if time.perf_counter() >= deadline:
                return chunks, True
            tc = t_new[a:a + size]
            chunks.append((tc, self._eval(q, obstacles, obs_bounds, tc, threshold, s0, reduced)))
        return chunks, False

    def _sample_adaptively(self, q: np.ndarray, obstacles: np.ndarray, bounds: tuple, lam: np.ndarray, s0: int, *,
                           threshold: float, resolve_lb: float, spacing: float, min_substeps: int,
                           max_bisections: int, stop_below: float, deadline: float | None) -> _Samples | None:
        """The sampling rounds of :meth:`evaluate` (arguments as there; ``lam (nf,)`` m from
        :meth:`interval_motion`, ``bounds`` from :meth:`_broadphase_bounds`).

        The first round measures ``min_substeps`` uniform samples per interval; each next round
        splits (:func:`_split_times`) the segments whose proven bound is below ``resolve_lb`` while
        longer than ``spacing`` and than ``2 * min_dt`` (``min_dt = 2**-max_bisections`` of a substep).
        It stops when no segment needs it, when a sample falls below ``min(stop_below, threshold)``
        or when the deadline passed during a round. None when the deadline passed in the first round.
        """
        t_new = s0 + np.arange((q.shape[0] - 1 - s0) * min_substeps + 1) / min_substeps
        min_dt = 1.0 / (min_substeps * 2 ** max_bisections)
        chunks: list[_Chunk] = []
        t_all, lb_all = np.zeros(0), np.zeros(0)
        first_round = True
        while True:
            new, cut = self._measure(q, obstacles, bounds, t_new, threshold, s0, deadline)
            if cut and first_round:
                return None
            first_round = False
            chunks += new
            t_all = np.concatenate([t_all, *(c[0] for c in new)])
            lb_all = np.concatenate([lb_all, *(c[1][3] for c in new)])
            order = np.argsort(t_all, kind="stable")
            ts, lbs = t_all[order], lb_all[order]
            dt, length, seg_lb = _segment_bounds(ts, lbs, lam, s0)
            need = (seg_lb < resolve_lb) & (length > spacing)
            # below the stop level the path fails anyway; a cut round leaves what was measured, unresolved
            stop = bool(lbs.min() < min(stop_below, threshold)) or cut
            resolved = not stop and not np.any(need)
            if not stop:
                need &= dt > 2 * min_dt - 1e-12
            if stop or not np.any(need):
                return _Samples(chunks, order, ts, lbs, length, resolved, cut)
            t_new = _split_times(ts, lbs, dt, length, np.flatnonzero(need), spacing, resolve_lb, min_dt)

    def _path_evaluation(self, samples: _Samples, T: int, s0: int, N: int, threshold: float,
                         deadline: float | None) -> PathEvaluation:
        """The :class:`PathEvaluation` of the samples of a path of ``T`` steps after step ``s0``
        against ``N`` obstacle spheres: the samples in time order, the exact least clearance
        (:func:`_least_clearance`, under ``deadline``) and the proven path bound (m)."""
        ts, length = samples.ts, samples.length
        qs, rob, obst, ps, pr, po, pd = _samples_in_order(samples.chunks, samples.order)
        interval = np.clip(np.floor(ts).astype(int) - s0, 0, T - 2 - s0)
        alpha = ts - (s0 + interval)
        if N == 0:
            return PathEvaluation(ts, interval, alpha, qs, rob, obst, length, samples.lbs, ps, pr, po, pd,
                                  float("inf"), float("nan"), float("inf"), True, float(threshold), samples.cut)
        lbs, best, where, scan_cut = _least_clearance(samples.lbs, rob, obst, threshold, deadline)
        seg_lb = 0.5 * (lbs[:-1] + lbs[1:] - length)
        path_lb = float(min(seg_lb.min() if seg_lb.size else np.inf, best))
        resolved = samples.resolved and not scan_cut
        return PathEvaluation(ts, interval, alpha, qs, rob, obst, length, lbs, ps, pr, po, pd, float(best),
                              float(ts[where]), path_lb, bool(resolved), float(threshold), samples.cut or scan_cut)

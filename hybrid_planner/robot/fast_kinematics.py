"""Compiled batched sphere forward kinematics (optional: ``pip install 'hybrid-planner[fast]'``).

:func:`compiled_sphere_positions` computes the world collision spheres of many configurations in
compiled loops: the joint frames down the kinematic chain (joint placements, kinds and axes read
from the Pinocchio model — the same chain description that
:func:`hybrid_planner.robot.sphere_kinematics.sphere_positions` uses, nothing hard-coded), then every sphere centre
``R_j c_s + p_j`` in its parent joint's frame. It equals :func:`~hybrid_planner.robot.sphere_kinematics.sphere_positions`
(``check_limits=False``) to rounding (1e-12 m; tested) and runs many times faster on large batches
(``python benchmarks/bench_checks.py``).

Two kernels compute the frames (``SphereKinematics(kernel=...)``):

* ``"blocked"`` (the default): blocks of :data:`BLOCK_SIZE` configurations in structure-of-arrays
  form, frames ``F (nj, 12, B)`` (rotation row-major in rows 0-8, origin in rows 9-11), every
  innermost loop over the block so that LLVM vectorises it: the sines and cosines of the block by
  :func:`_sincos_into` (a vectorisable polynomial; numba would call the scalar libm per element),
  each joint placement applied with the exact zeros of its rotation and translation skipped (read
  from the model when the kinematics is built: for the Panda about half of the 36 products per
  joint). The Panda's placements are +-90 deg about x only to 5e-12 (``rot`` holds 4.9e-12 where a
  right angle has 0), so they are not replaced by permutations: that would move spheres by ~1e-11 m;
* ``"scalar"``: one configuration at a time, 3 x 3 frames down the chain (the original kernel, kept
  as the reference of the blocked one and for ``benchmarks/bench_checks.py``'s ratio).

Both evaluate every sum in the same order, so their frames differ only by the sines and cosines
(:func:`_sincos_into` is within 1.2e-16 of libm; the frames within 1e-15).

Without numba (or for a model whose joints are not all 1-DoF revolute/prismatic) it falls back to
:func:`~hybrid_planner.robot.sphere_kinematics.sphere_positions` itself — the same numbers, at numpy speed;
:attr:`SphereKinematics.compiled` says which runs. numba compiles the kernels on the first call
(a few seconds) and caches the machine code on disk.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .._validate import as_array, check_choice, check_positive_int
from ..errors import InputError, ShapeError
from ..refinement._kernels import HAVE_NUMBA, _inline, require_numba
from .model import RobotModel
from .sphere_kinematics import _plan, sphere_positions
from .spheres import SphereModel, load_sphere_model

__all__ = ["SphereKinematics", "compiled_sphere_positions", "BLOCK_SIZE", "KERNELS"]

#: Configurations per block of the ``"blocked"`` kernels: frames of 8 joints x 12 x 64 float64
#: (48 KiB) stay in L1/L2; 32-128 time alike (``benchmarks/bench_checks.py``).
BLOCK_SIZE = 64
#: The frame kernels (see the module docstring).
KERNELS = ("blocked", "scalar")


# ---------------------------------------------------------------------------- compiled loops
def _jit(fn):
    """numba.njit (lazy: compiled on the first call, cached on disk) when numba is installed."""
    return require_numba().njit(cache=True)(fn) if HAVE_NUMBA else fn


@_jit
def _joint_frames_into(q, parent, rot, trans, kind, axis, iq, zaxis, R, p):
    """Joint frames of one configuration ``q (nq,)`` into ``R (nj, 3, 3)``, ``p (nj, 3)`` (row 0: world)."""
    nj = parent.shape[0]
    for a in range(3):
        p[0, a] = 0.0
        for b in range(3):
            R[0, a, b] = 1.0 if a == b else 0.0
    for j in range(1, nj):
        pa = parent[j]
        # RM = R_parent @ M_rot, pM = p_parent + R_parent @ M_trans
        for a in range(3):
            s = p[pa, a]
            for b in range(3):
                s += R[pa, a, b] * trans[j, b]
            p[j, a] = s
            for b in range(3):
                R[j, a, b] = R[pa, a, 0] * rot[j, 0, b] + R[pa, a, 1] * rot[j, 1, b] + R[pa, a, 2] * rot[j, 2, b]
        x = q[iq[j]]
        if kind[j] == 0:  # revolute: R_j = RM @ Rot(axis, x)
            c, s_ = np.cos(x), np.sin(x)
            if zaxis[j]:
                for a in range(3):
                    r0, r1 = R[j, a, 0], R[j, a, 1]
                    R[j, a, 0] = r0 * c + r1 * s_
                    R[j, a, 1] = r1 * c - r0 * s_
            else:  # Rodrigues: I + s K + (1 - c) K K
                ux, uy, uz = axis[j, 0], axis[j, 1], axis[j, 2]
                C = 1.0 - c
                m00, m01, m02 = 1.0 + C * (ux * ux - 1.0), -s_ * uz + C * ux * uy, s_ * uy + C * ux * uz
                m10, m11, m12 = s_ * uz + C * ux * uy, 1.0 + C * (uy * uy - 1.0), -s_ * ux + C * uy * uz
                m20, m21, m22 = -s_ * uy + C * ux * uz, s_ * ux + C * uy * uz, 1.0 + C * (uz * uz - 1.0)
                for a in range(3):
                    r0, r1, r2 = R[j, a, 0], R[j, a, 1], R[j, a, 2]
                    R[j, a, 0] = r0 * m00 + r1 * m10 + r2 * m20
                    R[j, a, 1] = r0 * m01 + r1 * m11 + r2 * m21
                    R[j, a, 2] = r0 * m02 + r1 * m12 + r2 * m22
        else:  # prismatic: p_j = pM + (RM @ axis) x
            for a in range(3):
                p[j, a] += (R[j, a, 0] * axis[j, 0] + R[j, a, 1] * axis[j, 1] + R[j, a, 2] * axis[j, 2]) * x


@_jit
def _sphere_positions_loops(Q, parent, rot, trans, kind, axis, iq, zaxis, joint_of, centres, radii):
    M, S, nj = Q.shape[0], joint_of.shape[0], parent.shape[0]
    out = np.empty((M, S, 4))
    R = np.empty((nj, 3, 3))
    p = np.empty((nj, 3))
    for m in range(M):
        _joint_frames_into(Q[m], parent, rot, trans, kind, axis, iq, zaxis, R, p)
        for s in range(S):
            j = joint_of[s]
            cx, cy, cz = centres[s, 0], centres[s, 1], centres[s, 2]
            for a in range(3):
                out[m, s, a] = R[j, a, 0] * cx + R[j, a, 1] * cy + R[j, a, 2] * cz + p[j, a]
            out[m, s, 3] = radii[s]
    return out


# ---------------------------------------------------------------------------- blocked kernels
# sin/cos by Cody-Waite reduction modulo pi/2 and fdlibm's minimax polynomials on [-pi/4, pi/4]
# (__kernel_sin / __kernel_cos, error < 1 ulp there). Hand-written because numba lowers np.sin /
# np.cos to one scalar libm call per element (no SVML here), about a third of the frames' time; this
# branch-free form vectorises (4 lanes with AVX2) and is within 1.2e-16 of libm for |x| <= 2**19
# (tests/test_fk_blocked.py); larger arguments, where the 3-part reduction would lose accuracy,
# take libm.
_SINCOS_MAX = 524288.0  # 2**19 rad: round(x * 2/pi) < 2**19, so n * _PIO2_1 (33 bits) is exact
_TWO_OVER_PI = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e+00  # pi/2: first 33 bits
_PIO2_2 = 6.07710050630396597660e-11  # next 33 bits
_PIO2_2T = 2.02226624879595063154e-21  # pi/2 - _PIO2_1 - _PIO2_2
_ROUND = 6755399441055744.0  # 1.5 * 2**52: (t + _ROUND) - _ROUND rounds t to the nearest integer
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


@_jit
def _sincos_into(x, s, c):
    """``s[i], c[i] = sin(x[i]), cos(x[i])`` for ``x (n,)`` rad (any finite values), vectorised."""
    big = False
    for i in range(x.shape[0]):
        big |= abs(x[i]) > _SINCOS_MAX
    if big:
        for i in range(x.shape[0]):
            s[i], c[i] = np.sin(x[i]), np.cos(x[i])
        return
    for i in range(x.shape[0]):
        xi = x[i]
        n = (xi * _TWO_OVER_PI + _ROUND) - _ROUND  # nearest multiple of pi/2 (exact integer)
        r = ((xi - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_2T  # |r| <= pi/4 (+ rounding)
        z = r * r
        ps = r + z * r * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
        hz = 0.5 * z
        w = 1.0 - hz
        pc = w + (((1.0 - w) - hz) + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6))))))
        quad = n - 4.0 * np.floor(n * 0.25)  # n mod 4 in {0, 1, 2, 3}
        odd = (quad == 1.0) | (quad == 3.0)
        sv = pc if odd else ps
        cv = ps if odd else pc
        s[i] = -sv if quad >= 2.0 else sv
        c[i] = -cv if (quad == 1.0) | (quad == 2.0) else cv


@_inline
def _block_sincos_into(Q, m0, nb, X, Sn, Cs):
    """The block's joint positions ``X[k, :nb] = Q[m0:m0 + nb, k]`` (rad) and their sines ``Sn`` and
    cosines ``Cs`` (:func:`_sincos_into`), for every joint coordinate ``k``."""
    for k in range(Q.shape[1]):
        xk = X[k]
        for b in range(nb):
            xk[b] = Q[m0 + b, k]
        _sincos_into(xk[:nb], Sn[k, :nb], Cs[k, :nb])


@_inline
def _world_frame_into(F0, nb):
    """``F0 (12, B)``: the identity rotation and zero origin in the first ``nb`` columns."""
    for e in range(12):
        v = 1.0 if e == 0 or e == 4 or e == 8 else 0.0
        for b in range(nb):
            F0[e, b] = v


@_inline
def _placement_into(Fp, Fj, rows, coefs, nterms, j, nb):
    """``Fj (12, B)`` = the parent frame ``Fp`` times joint ``j``'s placement: row ``e`` is the sum of
    the ``nterms[j, e]`` terms ``Fp[rows[j, e, t]] * coefs[j, e, t]`` (before the joint's motion)."""
    for e in range(12):
        n = nterms[j, e]
        r0, r1, r2, r3 = rows[j, e, 0], rows[j, e, 1], rows[j, e, 2], rows[j, e, 3]
        c0, c1, c2, c3 = coefs[j, e, 0], coefs[j, e, 1], coefs[j, e, 2], coefs[j, e, 3]
        y = Fj[e]
        if n == 1:
            for b in range(nb):
                y[b] = Fp[r0, b] * c0
        elif n == 2:
            for b in range(nb):
                y[b] = Fp[r0, b] * c0 + Fp[r1, b] * c1
        elif n == 3:
            for b in range(nb):
                y[b] = Fp[r0, b] * c0 + Fp[r1, b] * c1 + Fp[r2, b] * c2
        elif n == 4:
            for b in range(nb):
                y[b] = Fp[r0, b] * c0 + Fp[r1, b] * c1 + Fp[r2, b] * c2 + Fp[r3, b] * c3
        else:
            for b in range(nb):
                y[b] = 0.0


@_inline
def _rotate_z_into(Fj, s_, c_, nb):
    """Revolute joint about +z: ``R_j = RM @ Rot_z(x)`` in the rotation rows of ``Fj (12, B)``, from the
    sines ``s_`` and cosines ``c_ (B,)`` of the joint positions."""
    for a in range(3):
        r0, r1 = Fj[3 * a], Fj[3 * a + 1]
        for b in range(nb):
            u, w = r0[b], r1[b]
            r0[b] = u * c_[b] + w * s_[b]
            r1[b] = w * c_[b] - u * s_[b]


@_inline
def _rotate_axis_into(Fj, ux, uy, uz, s_, c_, nb):
    """Revolute joint about the unit axis ``(ux, uy, uz)``: ``R_j = RM @ (I + s K + (1 - c) K K)``
    (Rodrigues, as in :func:`_joint_frames_into`) in the rotation rows of ``Fj (12, B)``."""
    for b in range(nb):
        sb, C = s_[b], 1.0 - c_[b]
        m00, m01, m02 = 1.0 + C * (ux * ux - 1.0), -sb * uz + C * ux * uy, sb * uy + C * ux * uz
        m10, m11, m12 = sb * uz + C * ux * uy, 1.0 + C * (uy * uy - 1.0), -sb * ux + C * uy * uz
        m20, m21, m22 = -sb * uy + C * ux * uz, sb * ux + C * uy * uz, 1.0 + C * (uz * uz - 1.0)
        for a in range(3):
            r0, r1, r2 = Fj[3 * a, b], Fj[3 * a + 1, b], Fj[3 * a + 2, b]
            Fj[3 * a, b] = r0 * m00 + r1 * m10 + r2 * m20
            Fj[3 * a + 1, b] = r0 * m01 + r1 * m11 + r2 * m21
            Fj[3 * a + 2, b] = r0 * m02 + r1 * m12 + r2 * m22


@_inline
def _translate_axis_into(Fj, ax0, ax1, ax2, xk, nb):
    """Prismatic joint along the axis ``(ax0, ax1, ax2)``: ``p_j = pM + (RM @ axis) x`` in the origin
    rows of ``Fj (12, B)``, ``xk (B,)`` the joint positions (m)."""
    for a in range(3):
        r0, r1, r2, pa = Fj[3 * a], Fj[3 * a + 1], Fj[3 * a + 2], Fj[9 + a]
        for b in range(nb):
            pa[b] += (r0[b] * ax0 + r1[b] * ax1 + r2[b] * ax2) * xk[b]


@_jit
def _frames_block_into(Q, m0, nb, parent, rows, coefs, nterms, kind, axis, iq, zaxis, X, Sn, Cs, F):
    """Joint frames of the configurations ``Q[m0:m0 + nb]`` (rad) into ``F (nj, 12, B)``, ``nb <= B``.

    Column ``b`` of ``F[j]`` holds configuration ``m0 + b``: rows 0-8 the rotation (row-major),
    rows 9-11 the origin (m); ``F[0]`` is the world. The placement of joint ``j`` in its parent
    frame is the ``nterms[j, e]`` terms ``F[parent, rows[j, e, t]] * coefs[j, e, t]`` per row
    ``e`` (:meth:`SphereKinematics.block_chain_arrays`); then the joint's motion. Scratch:
    ``X``, ``Sn``, ``Cs (nq, B)``: the block's joint positions, sines and cosines. The steps are
    ``inline="always"`` helpers: this compiles to the one loop nest they spell out."""
    _block_sincos_into(Q, m0, nb, X, Sn, Cs)
    _world_frame_into(F[0], nb)
    for j in range(1, parent.shape[0]):
        Fj = F[j]
        _placement_into(F[parent[j]], Fj, rows, coefs, nterms, j, nb)
        k = iq[j]
        if kind[j] == 0:
            if zaxis[j]:
                _rotate_z_into(Fj, Sn[k], Cs[k], nb)
            else:
                _rotate_axis_into(Fj, axis[j, 0], axis[j, 1], axis[j, 2], Sn[k], Cs[k], nb)
        else:
            _translate_axis_into(Fj, axis[j, 0], axis[j, 1], axis[j, 2], X[k], nb)


@_jit
def _block_scratch(nq, nj, B):
    """Scratch of :func:`_frames_block_into`: ``X``, ``Sn``, ``Cs (nq, B)`` and ``F (nj, 12, B)``."""
    return np.empty((nq, B)), np.empty((nq, B)), np.empty((nq, B)), np.empty((nj, 12, B))


@_jit
def _sphere_positions_blocked(Q, bchain, by_joint, joint_start, centres, radii, B):
    """(M, S, 4) world spheres of ``Q (M, nq)``: frames per block of ``B``, then per configuration and
    joint the centres of that joint's spheres ``by_joint[joint_start[j]:joint_start[j + 1]]`` (the
    frame read once per joint)."""
    parent, rows, coefs, nterms, kind, axis, iq, zaxis = bchain
    M, S, nj = Q.shape[0], by_joint.shape[0], parent.shape[0]
    out = np.empty((M, S, 4))
    B = min(B, max(M, 1))  # no larger scratch than the batch needs
    X, Sn, Cs, F = _block_scratch(Q.shape[1], nj, B)
    for m0 in range(0, M, B):
        nb = min(B, M - m0)
        _frames_block_into(Q, m0, nb, parent, rows, coefs, nterms, kind, axis, iq, zaxis, X, Sn, Cs, F)
        for b in range(nb):
            o = out[m0 + b]
            for j in range(nj):
                if joint_start[j + 1] == joint_start[j]:
                    continue
                r00, r01, r02, r10, r11, r12 = F[j, 0, b], F[j, 1, b], F[j, 2, b], F[j, 3, b], F[j, 4, b], F[j, 5, b]
                r20, r21, r22, p0, p1, p2 = F[j, 6, b], F[j, 7, b], F[j, 8, b], F[j, 9, b], F[j, 10, b], F[j, 11, b]
                for t in range(joint_start[j], joint_start[j + 1]):
                    s = by_joint[t]
                    cx, cy, cz = centres[s, 0], centres[s, 1], centres[s, 2]
                    o[s, 0] = r00 * cx + r01 * cy + r02 * cz + p0
                    o[s, 1] = r10 * cx + r11 * cy + r12 * cz + p1
                    o[s, 2] = r20 * cx + r21 * cy + r22 * cz + p2
                    o[s, 3] = radii[s]
    return out


def _placement_terms(rot: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The joint placements as the sparse terms of :func:`_frames_block_into`.

    Args:
        rot: (nj, 3, 3) and trans: (nj, 3) m, each joint's placement in its parent joint frame.

    Returns:
        ``rows (nj, 12, 4)`` int, ``coefs (nj, 12, 4)`` and ``nterms (nj, 12)`` int: row ``e`` of a
        joint's 12 frame rows (before its motion) is the sum of ``nterms`` parent rows times
        coefficients — ``R[a, c] = sum_k R_p[a, k] rot[k, c]``, ``p[a] = p_p[a] + sum_k R_p[a, k] trans[k]``
        — in the order of :func:`_joint_frames_into`, with the terms whose coefficient is exactly
        zero left out (their products are exact zeros: the sums are the same).
    """
    nj = rot.shape[0]
    rows = np.zeros((nj, 12, 4), dtype=np.int64)
    coefs = np.zeros((nj, 12, 4))
    nterms = np.zeros((nj, 12), dtype=np.int64)
    for j in range(nj):
        for a in range(3):
            for c in range(3):
                terms = [(3 * a + k, rot[j, k, c]) for k in range(3) if rot[j, k, c] != 0.0]
                _store_terms(rows, coefs, nterms, j, 3 * a + c, terms)
            terms = [(9 + a, 1.0)] + [(3 * a + k, trans[j, k]) for k in range(3) if trans[j, k] != 0.0]
            _store_terms(rows, coefs, nterms, j, 9 + a, terms)
    return rows, coefs, nterms


def _store_terms(rows, coefs, nterms, j: int, e: int, terms: list) -> None:
    nterms[j, e] = len(terms)
    for t, (r, c) in enumerate(terms):
        rows[j, e, t], coefs[j, e, t] = r, c


# ---------------------------------------------------------------------------- the model's arrays
class SphereKinematics:
    """The kinematic chain of ``robot`` and the spheres of ``spheres`` as flat arrays for the kernels.

    Built from the Pinocchio model (joint placements, joint kinds and axes) and the sphere model
    (each sphere's centre moved into its parent joint's frame), through the same chain description
    as :func:`hybrid_planner.robot.sphere_kinematics.sphere_positions`.

    Args:
        robot: the robot (default :func:`hybrid_planner.robot.load_panda`).
        spheres: its sphere model (default ``load_sphere_model("panda")``).
        kernel: ``"blocked"`` (default) or ``"scalar"``, the frame kernel (see the module docstring).

    Attributes:
        compiled: True when the numba kernels run (numba installed and the chain supported).
        kernel: the frame kernel.  block_size: configurations per block of the blocked kernel.
        parent: (nj,) int, parent joint of each joint (row 0: the world).
        rot: (nj, 3, 3) and trans: (nj, 3) m, joint placements in the parent joint frame.
        kind: (nj,) int, 0 revolute, 1 prismatic.  axis: (nj, 3) unit joint axes.  iq: (nj,) int, q index.
        zaxis: (nj,) bool, revolute about +z (the Panda's every joint): a cheaper rotation.
        joint_of_sphere: (S,) int.  centers_joint: (S, 3) m in the parent joint frame.  radii: (S,) m.
        rows, coefs, nterms: the placements as sparse terms (:func:`_placement_terms`).
        spheres_by_joint: (S,) int, the spheres ordered by joint; joint ``j``'s are
        ``spheres_by_joint[joint_start[j]:joint_start[j + 1]]`` (joint_start: (nj + 1,) int).
    """

    def __init__(self, robot: RobotModel | None = None, spheres: SphereModel | None = None, *,
                 kernel: str = "blocked"):
        if robot is None:
            from .model import load_panda

            robot = load_panda()
        if spheres is None:
            spheres = load_sphere_model("panda")
        if not isinstance(robot, RobotModel):
            raise InputError("robot", f"expected a RobotModel, got {type(robot).__name__}")
        spheres.check_robot(robot)
        self.robot, self.spheres = robot, spheres
        self.kernel = check_choice("kernel", kernel, KERNELS)
        self.block_size = BLOCK_SIZE
        plan = _plan(robot, spheres)
        chain = plan.chain
        nj = robot.model.njoints
        self.nq = robot.model.nq
        self.n_spheres = spheres.n_spheres
        self.parent = np.zeros(nj, dtype=np.int64)
        self.rot = np.tile(np.eye(3), (nj, 1, 1))
        self.trans = np.zeros((nj, 3))
        self.kind = np.zeros(nj, dtype=np.int64)
        self.axis = np.zeros((nj, 3))
        self.iq = np.zeros(nj, dtype=np.int64)
        self.zaxis = np.zeros(nj, dtype=np.bool_)
        if chain is not None:
            for j, (par, M, kind, axis, iq, _iv) in enumerate(chain, start=1):
                self.parent[j] = par
                self.rot[j], self.trans[j] = M[:3, :3], M[:3, 3]
                self.kind[j] = 0 if kind == "R" else 1
                self.axis[j] = axis
                self.iq[j] = iq
                self.zaxis[j] = kind == "R" and bool(np.array_equal(axis, [0.0, 0.0, 1.0]))
        self.joint_of_sphere = np.ascontiguousarray(plan.joint_of_sphere, dtype=np.int64)
        self.centers_joint = np.ascontiguousarray(plan.centers_joint, dtype=np.float64)
        self.radii = np.ascontiguousarray(plan.radii, dtype=np.float64)
        self.rows, self.coefs, self.nterms = _placement_terms(self.rot, self.trans)
        self.spheres_by_joint = np.argsort(self.joint_of_sphere, kind="stable").astype(np.int64)
        by_joint = self.joint_of_sphere[self.spheres_by_joint]
        self.joint_start = np.searchsorted(by_joint, np.arange(nj + 1)).astype(np.int64)
        self.compiled = bool(HAVE_NUMBA and chain is not None)

    def chain_arrays(self) -> tuple:
        """``(parent, rot, trans, kind, axis, iq, zaxis)``: the scalar kernels' chain arguments."""
        return self.parent, self.rot, self.trans, self.kind, self.axis, self.iq, self.zaxis

    def block_chain_arrays(self) -> tuple:
        """``(parent, rows, coefs, nterms, kind, axis, iq, zaxis)``: the blocked kernels' chain arguments."""
        return self.parent, self.rows, self.coefs, self.nterms, self.kind, self.axis, self.iq, self.zaxis

    def check_q(self, q: ArrayLike, name: str = "q") -> np.ndarray:
        """``q (M, nq)`` (or (nq,)) as a C-contiguous float64 (M, nq) array; finite, no limit check."""
        arr = as_array(name, q, ndim_options=(1, 2))
        if arr.shape[-1] != self.nq:
            raise ShapeError(name, f"expected (M, {self.nq}) or ({self.nq},) joint positions (rad), got {arr.shape}")
        return np.ascontiguousarray(np.atleast_2d(arr), dtype=np.float64)

    def positions(self, q: ArrayLike) -> np.ndarray:
        """(M, S, 4) world spheres ``(x, y, z, r)`` (m) of ``q (M, nq)`` rad (or (S, 4) for (nq,)); no limit check."""
        Q = self.check_q(q)
        if not self.compiled:
            out = sphere_positions(self.robot, self.spheres, Q, check_limits=False)
        elif self.kernel == "blocked":
            out = _sphere_positions_blocked(Q, self.block_chain_arrays(), self.spheres_by_joint, self.joint_start,
                                            self.centers_joint, self.radii,
                                            check_positive_int("block_size", self.block_size))
        else:
            out = _sphere_positions_loops(Q, *self.chain_arrays(), self.joint_of_sphere, self.centers_joint, self.radii)
        return out[0] if np.ndim(q) == 1 else out


_DEFAULT: dict = {}


def _kinematics(robot, spheres) -> SphereKinematics:
    key = (id(robot), spheres)
    kin = _DEFAULT.get(key)
    if kin is None or kin.robot is not robot:
        kin = SphereKinematics(robot, spheres)
        if len(_DEFAULT) > 8:
            _DEFAULT.clear()
        _DEFAULT[key] = kin
    return kin


def compiled_sphere_positions(robot: RobotModel | None, sphere_model: SphereModel | None, q: ArrayLike) -> np.ndarray:
    """World spheres of many configurations, compiled.

    Args:
        robot: the robot (None: :func:`~hybrid_planner.robot.load_panda`).
        sphere_model: its sphere model (None: the shipped Panda model).
        q: (M, nq) or (nq,) rad; finite; not checked against the joint limits.

    Returns:
        (M, S, 4) (or (S, 4)): centre in the world frame (m) and radius (m) — equal to
        ``sphere_positions(robot, sphere_model, q, check_limits=False)`` to rounding. Without numba
        it *is* that function (numpy speed).
    """
    if robot is None:
        from .model import load_panda

        robot = load_panda()
    if sphere_model is None:
        sphere_model = load_sphere_model("panda")
    return _kinematics(robot, sphere_model).positions(q)

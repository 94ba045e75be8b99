"""Compiled batched sphere forward kinematics (optional: ``pip install 'hybrid-planner[fast]'``).

:func:`compiled_sphere_positions` computes the world collision spheres of many configurations in
one compiled loop: per configuration, the joint frames down the kinematic chain (joint placements,
kinds and axes read from the Pinocchio model — the same chain description that
:func:`hybrid_planner.spheres.sphere_positions` uses, nothing hard-coded), then every sphere centre
``R_j c_s + p_j`` in its parent joint's frame. It equals :func:`~hybrid_planner.spheres.sphere_positions`
(``check_limits=False``) to rounding (1e-12 m; tested) and runs many times faster on large batches
(``python benchmarks/bench_checks.py``).

Without numba (or for a model whose joints are not all 1-DoF revolute/prismatic) it falls back to
:func:`~hybrid_planner.spheres.sphere_positions` itself — the same numbers, at numpy speed;
:attr:`SphereKinematics.compiled` says which runs. numba compiles the kernel on the first call
(about a second) and caches the machine code on disk.
"""

from __future__ import annotations

import numpy as np

from ._validate import as_array
from .errors import InputError, ShapeError
from .refinement._kernels import HAVE_NUMBA, require_numba
from .robot import RobotModel
from .spheres import SphereModel, _plan, load_sphere_model, sphere_positions

__all__ = ["SphereKinematics", "compiled_sphere_positions"]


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


# ---------------------------------------------------------------------------- the model's arrays
class SphereKinematics:
    """The kinematic chain of ``robot`` and the spheres of ``spheres`` as flat arrays for the kernels.

    Built from the Pinocchio model (joint placements, joint kinds and axes) and the sphere model
    (each sphere's centre moved into its parent joint's frame), through the same chain description
    as :func:`hybrid_planner.spheres.sphere_positions`.

    Args:
        robot: the robot (default :func:`hybrid_planner.robot.load_panda`).
        spheres: its sphere model (default ``load_sphere_model("panda")``).

    Attributes:
        compiled: True when the numba kernels run (numba installed and the chain supported).
        parent: (nj,) int, parent joint of each joint (row 0: the world).
        rot: (nj, 3, 3) and trans: (nj, 3) m, joint placements in the parent joint frame.
        kind: (nj,) int, 0 revolute, 1 prismatic.  axis: (nj, 3) unit joint axes.  iq: (nj,) int, q index.
        zaxis: (nj,) bool, revolute about +z (the Panda's every joint): a cheaper rotation.
        joint_of_sphere: (S,) int.  centers_joint: (S, 3) m in the parent joint frame.  radii: (S,) m.
    """

    def __init__(self, robot: RobotModel | None = None, spheres: SphereModel | None = None):
        if robot is None:
            from .robot import load_panda

            robot = load_panda()
        if spheres is None:
            spheres = load_sphere_model("panda")
        if not isinstance(robot, RobotModel):
            raise InputError("robot", f"expected a RobotModel, got {type(robot).__name__}")
        spheres.check_robot(robot)
        self.robot, self.spheres = robot, spheres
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
        self.compiled = bool(HAVE_NUMBA and chain is not None)

    def chain_arrays(self) -> tuple:
        """``(parent, rot, trans, kind, axis, iq, zaxis)``: the kernels' chain arguments."""
        return self.parent, self.rot, self.trans, self.kind, self.axis, self.iq, self.zaxis

    def check_q(self, q, name: str = "q") -> np.ndarray:
        """``q (M, nq)`` (or (nq,)) as a C-contiguous float64 (M, nq) array; finite, no limit check."""
        arr = as_array(name, q, ndim_options=(1, 2))
        if arr.shape[-1] != self.nq:
            raise ShapeError(name, f"expected (M, {self.nq}) or ({self.nq},) joint positions (rad), got {arr.shape}")
        return np.ascontiguousarray(np.atleast_2d(arr), dtype=np.float64)

    def positions(self, q) -> np.ndarray:
        """(M, S, 4) world spheres ``(x, y, z, r)`` (m) of ``q (M, nq)`` rad (or (S, 4) for (nq,)); no limit check."""
        Q = self.check_q(q)
        if not self.compiled:
            out = sphere_positions(self.robot, self.spheres, Q, check_limits=False)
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


def compiled_sphere_positions(robot: RobotModel | None, sphere_model: SphereModel | None, q) -> np.ndarray:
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
        from .robot import load_panda

        robot = load_panda()
    if sphere_model is None:
        sphere_model = load_sphere_model("panda")
    return _kinematics(robot, sphere_model).positions(q)

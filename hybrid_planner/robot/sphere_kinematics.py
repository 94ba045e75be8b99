"""Batched forward kinematics of collision spheres: world centres and their Jacobians.

:func:`sphere_positions` gives the world spheres ``(..., S, 4)`` (x, y, z, r) m of a
:class:`~hybrid_planner.robot.spheres.SphereModel` on a robot for configurations ``(7,)`` or
``(T, 7)`` rad, :func:`sphere_jacobians` their centres' Jacobians and
:func:`sphere_point_jacobians` both for chosen (configuration, sphere) pairs only. The numpy chain
kinematics is vectorised over the trajectory; Pinocchio is the fallback and the reference. The
compiled kernels of :mod:`hybrid_planner.robot.fast_kinematics` share the chain description
(:func:`_plan`).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from ..errors import InputError, OutOfRangeError, ShapeError, UnknownNameError
from .model import RobotModel
from .spheres import SphereModel

__all__ = ["sphere_positions", "sphere_jacobians", "sphere_point_jacobians"]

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
    ancestor_mask: Any  # (S, nv) bool, True where velocity index affects the sphere; None without a chain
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
    joint_ids: list[int] = []
    centres: list[np.ndarray] = []
    for link, c in zip(spheres.links, spheres.centers_link):
        fr = model.frames[robot.frame_id(link)]
        joint_ids.append(int(fr.parentJoint))
        centres.append(fr.placement.act(np.asarray(c, dtype=float)))
    jos = np.array(joint_ids)
    chain = _chain_description(model)
    mask = None
    if chain is not None:
        mask = np.zeros((len(jos), model.nv), dtype=bool)
        for s, j in enumerate(jos):
            while j > 0:
                mask[s, chain[j - 1][5]] = True
                j = chain[j - 1][0]
    cj = np.array(centres).reshape(-1, 3)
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
    assert plan.chain is not None  # the numpy path runs only for a supported chain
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


def sphere_positions(robot: RobotModel, spheres: SphereModel, q: ArrayLike, *, check_limits: bool = True,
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
    assert plan.chain is not None
    for j, (_parent, _M, kind, axis, _iq, iv) in enumerate(plan.chain, start=1):
        axes[:, iv] = R[:, j] @ axis
        origins[:, iv] = p[:, j]
        revolute[iv] = kind == "R"
    return axes, origins, revolute


def sphere_jacobians(robot: RobotModel, spheres: SphereModel, q: ArrayLike, *, check_limits: bool = True,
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



def sphere_point_jacobians(robot: RobotModel, spheres: SphereModel, q: ArrayLike, sample: ArrayLike,
                           sphere: ArrayLike, *, check_limits: bool = True) -> tuple[np.ndarray, np.ndarray]:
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

"""Poses as (x, y, z, w, i, j, k) with unit quaternions mapped to w >= 0.

All functions are vectorised over leading dimensions.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .._validate import as_array
from ..errors import QuaternionError

__all__ = [
    "canonical_quat",
    "quat_to_matrix",
    "matrix_to_quat",
    "pose_from_transform",
    "transform_from_pose",
    "quat_angle",
    "pose_error",
    "validate_pose",
    "yaw_down_quat",
]

QUAT_NORM_TOL = 1e-6
#: |w| below this counts as w = 0 when choosing the sign of a quaternion.
W_TIE_TOL = 1e-9


def canonical_quat(q_wijk: np.ndarray) -> np.ndarray:
    """Map quaternions (..., 4) in (w, i, j, k) order to the half-space w >= 0."""
    q = np.array(q_wijk, dtype=np.float64, copy=True)
    # w < 0 flips. On the boundary |w| <= W_TIE_TOL (every top-down grasp is a 180 deg
    # rotation, so w is 0 up to rounding) the first non-zero of (i, j, k) is made
    # positive instead, so that FK rounding noise does not flip the sign.
    w, i, j, k = (q[..., n] for n in range(4))
    tie = np.abs(w) <= W_TIE_TOL
    key = np.where(~tie, w, np.where(np.abs(i) > W_TIE_TOL, i, np.where(np.abs(j) > W_TIE_TOL, j, k)))
    q[key < 0] *= -1.0
    return q


def quat_to_matrix(q_wijk: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from unit quaternions (..., 4) in (w, i, j, k)."""
    q = np.asarray(q_wijk, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) in (w, i, j, k) with w >= 0 from rotation matrices (..., 3, 3)."""
    R = np.asarray(R, dtype=np.float64)
    shape = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    out = np.empty((R.shape[0], 4))
    tr = np.trace(R, axis1=1, axis2=2)
    for n in range(R.shape[0]):  # Shepperd's method, branch per matrix
        m = R[n]
        t = tr[n]
        if t > 0:
            s = 2.0 * np.sqrt(1.0 + t)
            out[n] = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            out[n] = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
        elif m[1, 1] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            out[n] = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
        else:
            s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            out[n] = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return canonical_quat(out).reshape(shape + (4,))


def pose_from_transform(T: np.ndarray) -> np.ndarray:
    """Poses (..., 7) (x, y, z, w, i, j, k) from homogeneous transforms (..., 4, 4)."""
    T = np.asarray(T, dtype=np.float64)
    return np.concatenate([T[..., :3, 3], matrix_to_quat(T[..., :3, :3])], axis=-1)


def transform_from_pose(pose: np.ndarray) -> np.ndarray:
    """Homogeneous transforms (..., 4, 4) from poses (..., 7)."""
    pose = np.asarray(pose, dtype=np.float64)
    T = np.zeros(pose.shape[:-1] + (4, 4))
    T[..., :3, :3] = quat_to_matrix(pose[..., 3:7])
    T[..., :3, 3] = pose[..., :3]
    T[..., 3, 3] = 1.0
    return T


def quat_angle(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between unit quaternions (..., 4), sign-invariant."""
    qa, qb = np.asarray(qa, dtype=np.float64), np.asarray(qb, dtype=np.float64)
    # relative rotation qa^-1 * qb; atan2 form is accurate for tiny angles (arccos is not)
    w = np.sum(qa * qb, axis=-1)
    va, vb = qa[..., 1:], qb[..., 1:]
    v = qa[..., :1] * vb - qb[..., :1] * va - np.cross(va, vb)
    return 2.0 * np.arctan2(np.linalg.norm(v, axis=-1), np.abs(w))


def pose_error(pose_a: np.ndarray, pose_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position error in m, angle error in rad) between poses (..., 7)."""
    pa, pb = np.asarray(pose_a), np.asarray(pose_b)
    return np.linalg.norm(pa[..., :3] - pb[..., :3], axis=-1), quat_angle(pa[..., 3:7], pb[..., 3:7])


def validate_pose(name: str, pose: ArrayLike, *, batch: bool = False) -> np.ndarray:
    """Check a pose (7,) — or (N, 7) with ``batch`` — is finite with a unit quaternion.

    Returns a copy with the quaternion mapped to w >= 0. Unnormalised quaternions raise
    :class:`QuaternionError`; nothing is renormalised silently.
    """
    arr = as_array(name, pose, (None, 7) if batch else (7,))
    norms = np.linalg.norm(arr[..., 3:7], axis=-1)
    if np.any(np.abs(norms - 1.0) > QUAT_NORM_TOL):
        bad = float(np.atleast_1d(norms)[np.argmax(np.abs(np.atleast_1d(norms) - 1.0))])
        raise QuaternionError(name, f"quaternion (w, i, j, k) must have unit norm (|q| - 1 within {QUAT_NORM_TOL}), got |q| = {bad:.6g}")
    out = arr.copy()
    out[..., 3:7] = canonical_quat(out[..., 3:7])
    return out


def yaw_down_quat(yaw: np.ndarray | float) -> np.ndarray:
    """Top-down gripper orientations (..., 4) (w, i, j, k), w >= 0, for yaw angles (rad).

    The gripper's z axis points straight down (world -z); ``yaw`` rotates it about the
    world z axis. Yaw 0 aligns the gripper's x axis with world +x.
    """
    yaw = np.asarray(yaw, dtype=np.float64)
    # R = Rz(yaw) @ Rx(pi): quaternion of Rz(yaw) * quaternion of Rx(pi) = (cos(y/2),0,0,sin(y/2)) * (0,1,0,0)
    c, s = np.cos(yaw / 2.0), np.sin(yaw / 2.0)
    return canonical_quat(np.stack([np.zeros_like(c), c, s, np.zeros_like(c)], axis=-1))

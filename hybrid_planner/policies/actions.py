"""The coordinates a network predicts, and their map to the public 34 x 7 actions.

Joint-space models predict joints (rad) as they are. Cartesian models return poses
(x, y, z, w, i, j, k) with w >= 0, but a top-down grasp sits at w = 0 exactly, where the w >= 0
convention flips the sign of (i, j, k): 85 % of the eval phases of the collision-avoidance
dataset have such a flip between two consecutive steps. A network regressing those
quaternions must learn a discontinuous target.

``rotation="grasp"`` removes the flip: the network predicts the quaternion of
``R_grasp^T R`` (w >= 0), the rotation relative to the top-down grasp
``R_grasp = Rx(pi)`` (:func:`hybrid_planner.robot.pose.yaw_down_quat` at yaw 0). The dataset's grasps
lie within about 70 deg of it, far from the flip at 180 deg. ``rotation="world"`` keeps the
world-frame quaternion (the checkpoints trained before this option).
"""

from __future__ import annotations

import numpy as np

from ..errors import UnknownNameError
from ..robot.pose import canonical_quat, matrix_to_quat, quat_to_matrix, yaw_down_quat

__all__ = ["ROTATIONS", "encode_actions", "decode_actions"]

#: Rotation coordinates of Cartesian models: world-frame quaternion, or relative to the top-down grasp.
ROTATIONS = ("world", "grasp")

_R_GRASP = quat_to_matrix(yaw_down_quat(0.0))


def _check(space: str, rotation: str) -> None:
    if space not in ("joint", "cartesian"):
        raise UnknownNameError("space", f"unknown space {space!r}; valid: 'joint', 'cartesian'")
    if rotation not in ROTATIONS:
        raise UnknownNameError("rotation", f"unknown rotation {rotation!r}; valid: {', '.join(map(repr, ROTATIONS))}")


def _unit(q: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(norm > 1e-9, q / np.maximum(norm, 1e-12), np.array([1.0, 0.0, 0.0, 0.0]))


def encode_actions(actions: np.ndarray, space: str, rotation: str = "world") -> np.ndarray:
    """Public actions (..., 7) -> network coordinates (..., 7) (float64).

    Joints and ``rotation="world"`` poses pass through; ``"grasp"`` replaces the quaternion by
    that of ``R_grasp^T R`` with w >= 0.
    """
    _check(space, rotation)
    out = np.array(actions, dtype=np.float64)
    if space == "cartesian" and rotation == "grasp":
        R = quat_to_matrix(_unit(out[..., 3:7]))
        out[..., 3:7] = matrix_to_quat(np.swapaxes(_R_GRASP, -1, -2) @ R)
    return out


def decode_actions(coords: np.ndarray, space: str, rotation: str = "world") -> np.ndarray:
    """Network coordinates (..., 7) -> public actions (..., 7) (float64).

    Joints pass through. Cartesian quaternions are normalised (a zero quaternion becomes the
    identity of its frame), rotated back to the world for ``"grasp"``, and mapped to w >= 0.
    """
    _check(space, rotation)
    out = np.array(coords, dtype=np.float64)
    if space == "cartesian":
        q = _unit(out[..., 3:7])
        out[..., 3:7] = matrix_to_quat(_R_GRASP @ quat_to_matrix(q)) if rotation == "grasp" else canonical_quat(q)
    return out

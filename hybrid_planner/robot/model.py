"""The one robot model: the Franka Panda URDF of pybullet_data, loaded by Pinocchio.

The fingers are locked open (:data:`~hybrid_planner.robot.limits.FINGER_OPENING`) so the
model has exactly the 7 arm joints. Every function is batched over a trajectory
``q: (T, 7) rad`` and also accepts a single configuration ``(7,)``.

End effector: ``panda_grasptarget`` (10.5 cm beyond ``panda_hand`` along its z axis,
between the finger tips) — the point that pick and place targets refer to.
"""

from __future__ import annotations

import functools
import os

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from .._validate import as_array
from ..errors import ShapeError, UnknownNameError
from .limits import DATASHEET_LIMITS, FINGER_OPENING, JointLimits
from .pose import pose_from_transform

__all__ = ["RobotModel", "panda_urdf_path", "panda_package_dir", "load_panda", "EE_FRAME", "HOME_Q"]

#: End-effector frame used everywhere (targets, errors, observations).
EE_FRAME = "panda_grasptarget"

#: Home configuration (rad): the arm upright, gripper pointing down; every episode starts here.
HOME_Q = np.array([0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398])
HOME_Q.setflags(write=False)

#: The links that carry collision geometry, in kinematic order.
PANDA_COLLISION_LINKS = (
    "panda_link0", "panda_link1", "panda_link2", "panda_link3", "panda_link4", "panda_link5",
    "panda_link6", "panda_link7", "panda_hand", "panda_leftfinger", "panda_rightfinger",
)


def panda_package_dir() -> str:
    """Folder of pybullet_data's ``franka_panda`` (the URDF's ``package://`` root)."""
    import pybullet_data

    return os.path.join(pybullet_data.getDataPath(), "franka_panda")


def panda_urdf_path() -> str:
    """Path to pybullet_data's ``franka_panda/panda.urdf``: the one source of truth."""
    return os.path.join(panda_package_dir(), "panda.urdf")


class RobotModel:
    """Kinematics of a fixed-base arm from a URDF, with locked extra joints.

    Args:
        urdf_path: the URDF file.
        package_dir: folder that ``package://`` mesh paths resolve against.
        locked_joints: joint name -> value (m or rad) to lock (e.g. the fingers).
        limits: joint limits of the remaining joints.
        ee_frame: name of the end-effector frame.

    Attributes:
        model, data: the reduced Pinocchio model (``nq`` = ``nv`` = number of free joints) and its data.
        collision_model: the Pinocchio ``GeometryModel`` of collision meshes (for coal).
    """

    def __init__(self, urdf_path: str, package_dir: str, locked_joints: dict[str, float] | None = None,
                 limits: JointLimits = DATASHEET_LIMITS, ee_frame: str = EE_FRAME):
        if not os.path.isfile(urdf_path):
            raise FileNotFoundError(f"urdf_path: no such file {urdf_path!r}")
        self.urdf_path = urdf_path
        self.package_dir = package_dir
        full = pin.buildModelFromUrdf(urdf_path)
        geom = pin.buildGeomFromUrdf(full, urdf_path, pin.GeometryType.COLLISION, package_dirs=[package_dir])
        locked_joints = dict(locked_joints or {})
        q_ref = pin.neutral(full)
        lock_ids = []
        for name, value in locked_joints.items():
            if not full.existJointName(name):
                raise UnknownNameError("locked_joints", f"unknown joint {name!r}; joints: {list(full.names)[1:]}")
            jid = full.getJointId(name)
            q_ref[full.joints[jid].idx_q] = value
            lock_ids.append(jid)
        if lock_ids:
            self.model, self.collision_model = pin.buildReducedModel(full, geom, lock_ids, q_ref)
        else:
            self.model, self.collision_model = full, geom
        self.data = self.model.createData()
        self.collision_data = pin.GeometryData(self.collision_model)
        self.nq = self.model.nq
        self.joint_names = tuple(self.model.names[1:])
        self.limits = limits
        self.frame_names = tuple(f.name for f in self.model.frames)
        if ee_frame not in self.frame_names:
            raise UnknownNameError("ee_frame", f"unknown frame {ee_frame!r}; frames: {list(self.frame_names)}")
        self.ee_frame = ee_frame
        self.ee_frame_id = self.model.getFrameId(ee_frame)

    # ------------------------------------------------------------------ validation
    def frame_id(self, name: str) -> int:
        """Pinocchio frame id of ``name``; unknown names raise with the list of valid ones."""
        if not isinstance(name, str) or not self.model.existFrame(name):
            raise UnknownNameError("frame", f"unknown frame {name!r}; valid frames: {', '.join(self.frame_names)}")
        return self.model.getFrameId(name)

    def check_q(self, q: ArrayLike, name: str = "q", *, check_limits: bool = True) -> np.ndarray:
        """Validate ``q`` of shape (7,) or (T, 7): finite, and within position limits."""
        arr = as_array(name, q, ndim_options=(1, 2))
        if arr.shape[-1] != self.nq:
            raise ShapeError(name, f"expected shape ({self.nq},) or (T, {self.nq}) rad, got {arr.shape}")
        if check_limits:
            self.limits.check_positions(arr, name)
        return arr

    # ------------------------------------------------------------------ kinematics
    def frame_transforms(self, q: ArrayLike, frames: str | list[str] | tuple[str, ...] | None = None, *,
                         check_limits: bool = True) -> np.ndarray:
        """World transforms ``T_world_frame`` of frames.

        Args:
            q: (7,) or (T, 7) rad.
            frames: one name (default: the end effector) or a list of names.

        Returns:
            (..., 4, 4) for one name, (..., F, 4, 4) for a list, where ``...`` is ``()`` or ``(T,)``.
        """
        arr = self.check_q(q, check_limits=check_limits)
        single = frames is None or isinstance(frames, str)
        if frames is None:
            names = [self.ee_frame]
        elif isinstance(frames, str):
            names = [frames]
        else:
            names = list(frames)
        ids = [self.frame_id(n) for n in names]
        Q = np.atleast_2d(arr)
        out = np.empty((Q.shape[0], len(ids), 4, 4))
        model, data = self.model, self.data
        for t in range(Q.shape[0]):
            pin.framesForwardKinematics(model, data, Q[t])
            for k, fid in enumerate(ids):
                out[t, k] = data.oMf[fid].homogeneous
        if single:
            out = out[:, 0]
        return out[0] if arr.ndim == 1 else out

    def ee_pose(self, q: ArrayLike, frame: str | None = None, *, check_limits: bool = True) -> np.ndarray:
        """End-effector pose (x, y, z, w, i, j, k), w >= 0, of shape (7,) or (T, 7)."""
        return pose_from_transform(self.frame_transforms(q, frame, check_limits=check_limits))

    def points_world(self, q: ArrayLike, link: str, points_link: ArrayLike, *,
                     check_limits: bool = True) -> np.ndarray:
        """World positions (..., P, 3) m of points ``points_link: (P, 3)`` m fixed in ``link``."""
        P = as_array("points_link", points_link, (None, 3))
        T = self.frame_transforms(q, link, check_limits=check_limits)
        return np.einsum("...ij,pj->...pi", T[..., :3, :3], P) + T[..., None, :3, 3]

    def point_jacobians(self, q: ArrayLike, link: str, points_link: ArrayLike, *,
                        check_limits: bool = True) -> np.ndarray:
        """Jacobians d p_world / d q of points fixed in ``link``.

        Args:
            q: (7,) or (T, 7) rad.
            link: frame the points are fixed in.
            points_link: (P, 3) m, in the link frame.

        Returns:
            (..., P, 3, 7) in m/rad, world-aligned.
        """
        arr = self.check_q(q, check_limits=check_limits)
        P = as_array("points_link", points_link, (None, 3))
        fid = self.frame_id(link)
        Q = np.atleast_2d(arr)
        out = np.empty((Q.shape[0], P.shape[0], 3, self.nq))
        model, data = self.model, self.data
        for t in range(Q.shape[0]):
            pin.computeJointJacobians(model, data, Q[t])
            pin.updateFramePlacements(model, data)
            J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            oMf = data.oMf[fid]
            r = P @ oMf.rotation.T  # (P, 3) lever arms in world axes
            Jv, Jw = J[:3], J[3:]
            # v_p = v_o + w x r = Jv qd - [r]x Jw qd
            out[t] = Jv[None] - np.cross(r[:, None, :], Jw.T[None, :, :]).transpose(0, 2, 1)
        return out[0] if arr.ndim == 1 else out

    def frame_jacobian(self, q: ArrayLike, frame: str | None = None, *, check_limits: bool = True) -> np.ndarray:
        """Frame Jacobian (6, 7) — or (T, 6, 7) — in LOCAL_WORLD_ALIGNED (linear rows first)."""
        arr = self.check_q(q, check_limits=check_limits)
        fid = self.ee_frame_id if frame is None else self.frame_id(frame)
        Q = np.atleast_2d(arr)
        out = np.empty((Q.shape[0], 6, self.nq))
        for t in range(Q.shape[0]):
            out[t] = pin.computeFrameJacobian(self.model, self.data, Q[t], fid, pin.LOCAL_WORLD_ALIGNED)
        return out[0] if arr.ndim == 1 else out


@functools.lru_cache(maxsize=1)
def load_panda() -> RobotModel:
    """The shared Panda model (fingers locked open, datasheet limits, ``panda_grasptarget``)."""
    return RobotModel(
        panda_urdf_path(),
        panda_package_dir(),
        locked_joints={"panda_finger_joint1": FINGER_OPENING, "panda_finger_joint2": FINGER_OPENING},
        limits=DATASHEET_LIMITS,
        ee_frame=EE_FRAME,
    )

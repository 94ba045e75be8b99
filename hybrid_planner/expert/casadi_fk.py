"""Forward kinematics as CasADi expressions, built from the Pinocchio model's joint placements.

pip's ``pin`` wheel ships no ``pinocchio.casadi``, so the chain is rebuilt symbolically: for
every joint ``j`` with parent ``p``, ``T_j = T_p · M_j · J(q_j)`` where ``M_j`` is
``model.jointPlacements[j]`` and ``J`` a rotation about (or translation along) the joint axis.
Frames and sphere centres are then fixed placements in their parent joint's frame.

The expert's SCP does not need it (it uses the numpy sphere Jacobians); it is here for NLP
formulations (CasADi + IPOPT) and is tested against Pinocchio in ``tests/test_expert.py``.

    fk = CasadiFK(load_panda(), load_sphere_model("panda"))
    f = fk.function()               # casadi.Function q (7,) -> (ee position (3,), ee rotation (3, 3), centres (S, 3))
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["CasadiFK"]

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def _joint_kind(jm) -> tuple[str, np.ndarray]:
    sn = jm.shortname()
    if sn in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return "R", np.array(_AXES[sn[-1]])
    if sn in ("JointModelPX", "JointModelPY", "JointModelPZ"):
        return "P", np.array(_AXES[sn[-1]])
    if sn == "JointModelRevoluteUnaligned":
        return "R", np.asarray(jm.extract().axis, dtype=float)
    if sn == "JointModelPrismaticUnaligned":
        return "P", np.asarray(jm.extract().axis, dtype=float)
    raise InputError("robot", f"CasadiFK supports 1-DoF revolute / prismatic joints, got {sn}")


class CasadiFK:
    """Symbolic FK of the end-effector frame and sphere centres.

    Args:
        robot: a :class:`~hybrid_planner.robot.RobotModel`.
        spheres: a :class:`~hybrid_planner.spheres.SphereModel` or None.
    """

    def __init__(self, robot, spheres=None):
        import casadi as ca

        self.ca = ca
        self.robot = robot
        self.spheres = spheres
        model = robot.model
        self.chain = []
        for j in range(1, model.njoints):
            jm = model.joints[j]
            kind, axis = _joint_kind(jm)
            self.chain.append((int(model.parents[j]), model.jointPlacements[j].homogeneous.copy(), kind,
                               axis / np.linalg.norm(axis), int(jm.idx_q)))

    def _rot(self, axis: np.ndarray, angle):
        ca = self.ca
        K = ca.DM([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
        return ca.DM.eye(3) + ca.sin(angle) * K + (1 - ca.cos(angle)) * (K @ K)

    def joint_frames(self, q):
        """World (R (3, 3), p (3,)) of every joint (index 0 = universe) for symbolic ``q`` (nq,)."""
        ca = self.ca
        frames = [(ca.DM.eye(3), ca.DM.zeros(3))]
        for parent, M, kind, axis, iq in self.chain:
            Rp, pp = frames[parent]
            RM = Rp @ ca.DM(M[:3, :3])
            pM = pp + Rp @ ca.DM(M[:3, 3])
            if kind == "R":
                frames.append((RM @ self._rot(axis, q[iq]), pM))
            else:
                frames.append((RM, pM + (RM @ ca.DM(axis)) * q[iq]))
        return frames

    def frame_pose(self, q, frame: str | None = None, frames=None):
        """World (R (3, 3), p (3,)) of a frame (default the end effector)."""
        ca = self.ca
        fr = self.robot.model.frames[self.robot.ee_frame_id if frame is None else self.robot.frame_id(frame)]
        R, p = (frames or self.joint_frames(q))[int(fr.parentJoint)]
        P = fr.placement
        return R @ ca.DM(P.rotation), p + R @ ca.DM(P.translation)

    def sphere_centers(self, q, frames=None):
        """(S, 3) world centres of the sphere model's spheres."""
        ca = self.ca
        if self.spheres is None:
            raise InputError("spheres", "this CasadiFK was built without a sphere model")
        frames = frames or self.joint_frames(q)
        rows = []
        model = self.robot.model
        for link, c in zip(self.spheres.links, self.spheres.centers_link):
            fr = model.frames[self.robot.frame_id(link)]
            R, p = frames[int(fr.parentJoint)]
            cj = fr.placement.act(np.asarray(c, dtype=float))
            rows.append((p + R @ ca.DM(cj)).T)
        return ca.vertcat(*rows)

    def function(self):
        """``casadi.Function('fk', [q], [ee_pos, ee_rot, centres])``."""
        ca = self.ca
        q = ca.SX.sym("q", self.robot.nq)
        frames = self.joint_frames(q)
        R, p = self.frame_pose(q, frames=frames)
        outs = [p, R]
        names = ["ee_pos", "ee_rot"]
        if self.spheres is not None:
            outs.append(self.sphere_centers(q, frames))
            names.append("centres")
        return ca.Function("fk", [q], outs, ["q"], names)

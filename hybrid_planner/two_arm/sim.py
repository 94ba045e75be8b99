"""Two actuated Pandas in one PyBullet world.

Both are pybullet_data's ``franka_panda/panda.urdf`` (the file the Pinocchio model loads): arm 0 at the
origin, arm 1 at ``(d, 0, 0)`` turned by 180 degrees about z (``rotate_180``). Each runs its 7 arm joints
under ``POSITION_CONTROL`` with the evaluation's gains, torque and velocity caps and joint stops
(:class:`~hybrid_planner.evaluation.config.EvalConfig`, as :class:`~hybrid_planner.evaluation.sim.PandaSim`),
the command interpolated linearly over the ``substeps`` physics steps (``command_mode="linear"``).
Contacts between the two arms are switched off in the physics: collisions are measured geometrically
afterwards (spheres and exact meshes, :mod:`hybrid_planner.two_arm.metrics`), so a contact never
changes the motion that is scored.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .._validate import as_array
from ..errors import InputError
from ..evaluation.sim import _PyBulletClient
from ..robot.limits import FINGER_OPENING, N_JOINTS

if TYPE_CHECKING:
    from ..evaluation.config import EvalConfig

__all__ = ["TwoPandaSim"]


class TwoPandaSim(_PyBulletClient):
    """Two actuated Pandas (``rotate_180``, ``base_distance_m`` apart), stepped together.

    Args:
        config: an :class:`~hybrid_planner.evaluation.config.EvalConfig` (gains, caps, substeps, dt, gui).
        base_distance_m: m, where arm 1's base stands on the x axis.
    """

    def __init__(self, config: EvalConfig | None = None, base_distance_m: float = 1.0):
        import pybullet as p

        from ..evaluation.config import EvalConfig
        from ..evaluation.sim import ARM_JOINT_NAMES, FINGER_JOINT_NAMES
        from ..robot import panda_urdf_path

        self.config = config or EvalConfig()
        if not isinstance(self.config, EvalConfig):
            raise InputError("config", f"expected an EvalConfig, got {type(self.config).__name__}")
        self._p = p
        cid = self.client = p.connect(p.GUI if self.config.gui else p.DIRECT)
        if cid < 0:
            raise RuntimeError("PyBullet: could not connect (a GUI needs a display)")
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0.0, 0.0, self.config.gravity, physicsClientId=cid)
        p.setTimeStep(self.config.physics_dt, physicsClientId=cid)
        urdf = panda_urdf_path()
        orn = p.getQuaternionFromEuler((0.0, 0.0, np.pi))
        self.robots = [p.loadURDF(urdf, basePosition=(0, 0, 0), useFixedBase=True, physicsClientId=cid),
                       p.loadURDF(urdf, basePosition=(float(base_distance_m), 0, 0), baseOrientation=orn,
                                  useFixedBase=True, physicsClientId=cid)]
        self.arm_joints, self.finger_joints = [], []
        for rid in self.robots:
            names = {p.getJointInfo(rid, j, physicsClientId=cid)[1].decode(): j
                     for j in range(p.getNumJoints(rid, physicsClientId=cid))}
            self.arm_joints.append([names[n] for n in ARM_JOINT_NAMES])
            self.finger_joints.append([names[n] for n in FINGER_JOINT_NAMES])
            if self.config.soft_limits:
                from ..robot.limits import DATASHEET_LIMITS

                for k, j in enumerate(self.arm_joints[-1]):
                    p.changeDynamics(rid, j, jointLowerLimit=float(DATASHEET_LIMITS.q_min[k]),
                                     jointUpperLimit=float(DATASHEET_LIMITS.q_max[k]), physicsClientId=cid)
        n0, n1 = (p.getNumJoints(r, physicsClientId=cid) for r in self.robots)
        for a in range(-1, n0):
            for b in range(-1, n1):
                p.setCollisionFilterPair(self.robots[0], self.robots[1], a, b, 0, physicsClientId=cid)
        self._kp = [self.config.resolved_position_gain] * N_JOINTS
        self._kd = [self.config.velocity_gain] * N_JOINTS
        self._last_cmd: list[np.ndarray | None] = [None, None]
        self.last_substeps: np.ndarray | None = None  # (2, substeps, 7) rad

    def _command(self, arm: int, q: np.ndarray) -> None:
        p, cid, rid = self._p, self.client, self.robots[arm]
        for k, j in enumerate(self.arm_joints[arm]):
            p.setJointMotorControl2(rid, j, p.POSITION_CONTROL, targetPosition=float(q[k]), targetVelocity=0.0,
                                    positionGain=self._kp[k], velocityGain=self._kd[k],
                                    force=self.config.max_forces[k], maxVelocity=self.config.max_velocities[k],
                                    physicsClientId=cid)
        p.setJointMotorControlArray(rid, self.finger_joints[arm], p.POSITION_CONTROL, targetPositions=[FINGER_OPENING] * 2,
                                    forces=[self.config.finger_force] * 2, physicsClientId=cid)

    def reset(self, q: np.ndarray) -> np.ndarray:
        """Both arms at ``q (2, 7)`` rad, at rest, held there. Returns the measured (2, 7)."""
        Q = as_array("q", q, (2, N_JOINTS))
        p, cid = self._p, self.client
        for a in range(2):
            for k, j in enumerate(self.arm_joints[a]):
                p.resetJointState(self.robots[a], j, float(Q[a, k]), 0.0, physicsClientId=cid)
            for j in self.finger_joints[a]:
                p.resetJointState(self.robots[a], j, FINGER_OPENING, 0.0, physicsClientId=cid)
            self._command(a, Q[a])
            self._last_cmd[a] = Q[a].copy()
        self.last_substeps = None
        return self.joint_positions()

    def step(self, q_target: np.ndarray) -> np.ndarray:
        """Command ``q_target (2, 7)`` rad (each arm in its own joints) and run one trajectory step.

        Returns the measured (2, 7) rad afterwards; :attr:`last_substeps` holds (2, substeps, 7)."""
        Q = as_array("q_target", q_target, (2, N_JOINTS))
        n = self.config.substeps
        linear = self.config.command_mode == "linear"
        start = [self._last_cmd[a] if self._last_cmd[a] is not None else self.joint_positions()[a] for a in range(2)]
        if not linear:
            for a in range(2):
                self._command(a, Q[a])
        sub = np.empty((2, n, N_JOINTS))
        for i in range(n):
            if linear:
                for a in range(2):
                    self._command(a, start[a] + (Q[a] - start[a]) * ((i + 1) / n))
            self._p.stepSimulation(physicsClientId=self.client)
            sub[:, i] = self.joint_positions()
        self.last_substeps = sub
        self._last_cmd = [Q[0].copy(), Q[1].copy()]
        return sub[:, -1].copy()

    def _states(self, a: int):
        return self._p.getJointStates(self.robots[a], self.arm_joints[a], physicsClientId=self.client)

    def joint_positions(self) -> np.ndarray:
        """(2, 7) rad, both arms' measured joints (each in its own joint space)."""
        return np.array([[s[0] for s in self._states(a)] for a in range(2)])

    def joint_velocities(self) -> np.ndarray:
        """(2, 7) rad/s."""
        return np.array([[s[1] for s in self._states(a)] for a in range(2)])

    def link_position(self, arm: int, link_name: str = "panda_grasptarget") -> np.ndarray:
        """World position (3,) m of a link of ``arm`` (PyBullet's FK; for checking frames)."""
        p, cid, rid = self._p, self.client, self.robots[arm]
        for j in range(p.getNumJoints(rid, physicsClientId=cid)):
            if p.getJointInfo(rid, j, physicsClientId=cid)[12].decode() == link_name:
                return np.array(p.getLinkState(rid, j, computeForwardKinematics=True, physicsClientId=cid)[4])
        raise InputError("link_name", f"no link {link_name!r}")

"""The PyBullet world of the closed-loop evaluation.

The actuated Panda is pybullet_data's ``franka_panda/panda.urdf`` — the same file the
Pinocchio model loads — standing at the origin with a fixed base. Its 7 arm joints run under
``POSITION_CONTROL`` (gains, torque caps 87 / 12 N m and velocity caps 2.175 / 2.61 rad/s from
:class:`~hybrid_planner.evaluation.config.EvalConfig`), its fingers are held open at 0.04 m; its joint stops are the datasheet's position limits
(``soft_limits``; the URDF's hard limits are wider).
:meth:`PandaSim.step` takes the next joint target and runs ``substeps`` (20) physics steps of
``dt / substeps`` (5 ms): with ``command_mode="linear"`` (default) the motors' target moves
linearly from the previous command to the new one over the substeps, as a robot's 1 kHz
interpolator would; with ``"hold"`` the new target is set once and the servo converges to it
(the thesis). The metrics are computed from the joint states PyBullet reports after those
substeps, not from the plan; the arm's joints are also measured after every physics step
(:attr:`PandaSim.last_substeps`) for the substep collision check.

Why ``"linear"``: a held target jump asks the servo for a burst of speed at the start of every
step, so under the real torque caps the arm falls behind on hard decelerations (25 mrad on a
refined plan within cuRobo's limits, measured) and shows accelerations the plan never had; the
interpolated target tracks such plans to ~0.01 mrad. The velocity caps keep an infeasible jump
(e.g. a raw proposal's replan) a lag at full speed instead of a whip of the wrist.

The ghost takes no part in the physics (no collision shapes; the evaluation's collision checks
are geometric): it is drawn as its 61 spheres, or — under the ``rotate_180`` placement, where a
real Panda can stand — as a second Panda loaded from the same URDF at ``(x_offset, 0, 0)``
turned by 180° about z, its joints set kinematically each step.

``DIRECT`` mode by default (tests, batch runs); ``EvalConfig(gui=True)`` opens the GUI.
"""

from __future__ import annotations

import time
from typing import Any, TypeVar

import numpy as np

from .._validate import as_array
from ..errors import InputError
from ..robot.limits import FINGER_OPENING, N_JOINTS
from .config import EvalConfig

__all__ = ["PandaSim", "ARM_JOINT_NAMES", "FINGER_JOINT_NAMES"]

ARM_JOINT_NAMES = tuple(f"panda_joint{k}" for k in range(1, 8))
FINGER_JOINT_NAMES = ("panda_finger_joint1", "panda_finger_joint2")
_GHOST_RGBA = (0.55, 0.55, 0.6, 0.45)

_Client = TypeVar("_Client", bound="_PyBulletClient")


class _PyBulletClient:
    """Owns one PyBullet physics client (``client``, its id, reached through the module ``_p``):
    :meth:`close` disconnects it (idempotent); a context manager that closes it on exit.
    The base of :class:`PandaSim` and :class:`~hybrid_planner.two_arm.sim.TwoPandaSim`."""

    _p: Any
    client: int | None

    def close(self) -> None:
        if self.client is not None and self.client >= 0:
            try:
                self._p.disconnect(physicsClientId=self.client)
            except Exception:  # already gone (e.g. GUI closed)
                pass
        self.client = None

    def __enter__(self: _Client) -> _Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class PandaSim(_PyBulletClient):
    """One PyBullet client holding the actuated Panda and the ghost.

    Args:
        config: :class:`EvalConfig` (gains, substeps, dt, ghost placement and display, gui).

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, config: EvalConfig | None = None):
        import pybullet as p

        from ..robot import panda_urdf_path

        self.config = config or EvalConfig()
        if not isinstance(self.config, EvalConfig):
            raise InputError("config", f"expected an EvalConfig, got {type(self.config).__name__}")
        self._p = p
        self.client = p.connect(p.GUI if self.config.gui else p.DIRECT)
        if self.client < 0:
            raise RuntimeError("PyBullet: could not connect (a GUI needs a display)")
        cid = self.client
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0.0, 0.0, self.config.gravity, physicsClientId=cid)
        p.setTimeStep(self.config.physics_dt, physicsClientId=cid)
        self.urdf_path = panda_urdf_path()
        self.robot_id = p.loadURDF(self.urdf_path, basePosition=(0, 0, 0), useFixedBase=True, physicsClientId=cid)
        names = {p.getJointInfo(self.robot_id, j, physicsClientId=cid)[1].decode(): j
                 for j in range(p.getNumJoints(self.robot_id, physicsClientId=cid))}
        self.arm_joints = [names[n] for n in ARM_JOINT_NAMES]
        self.finger_joints = [names[n] for n in FINGER_JOINT_NAMES]
        if self.config.soft_limits:
            from ..robot.limits import DATASHEET_LIMITS

            for k, j in enumerate(self.arm_joints):
                p.changeDynamics(self.robot_id, j, jointLowerLimit=float(DATASHEET_LIMITS.q_min[k]),
                                 jointUpperLimit=float(DATASHEET_LIMITS.q_max[k]), physicsClientId=cid)
        self._kp = [self.config.resolved_position_gain] * N_JOINTS
        self._kd = [self.config.velocity_gain] * N_JOINTS
        self._forces = list(self.config.max_forces)
        self._vmax = list(self.config.max_velocities)
        self._last_cmd: np.ndarray | None = None
        self.last_substeps: np.ndarray | None = None  # (substeps, 7) rad, measured after each physics step
        self._ghost_display = self.config.resolved_ghost_display
        self._ghost_bodies: list[int] = []
        self._ghost_radii: np.ndarray | None = None
        self._ghost_robot: int | None = None
        if self._ghost_display == "panda":
            self._load_ghost_panda()
        self.physics_steps = 0

    # ------------------------------------------------------------------ lifecycle (close(), with: the base class)
    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    # ------------------------------------------------------------------ the actuated Panda
    def reset(self, q: np.ndarray) -> np.ndarray:
        """Put the arm at ``q (7,)`` rad at rest (fingers open) and hold it there. Returns ``q``."""
        q = as_array("q", q, (N_JOINTS,))
        p, cid = self._p, self.client
        for k, j in enumerate(self.arm_joints):
            p.resetJointState(self.robot_id, j, float(q[k]), 0.0, physicsClientId=cid)
        for j in self.finger_joints:
            p.resetJointState(self.robot_id, j, FINGER_OPENING, 0.0, physicsClientId=cid)
        self._command(q)
        self._last_cmd = q.copy()
        self.last_substeps = None
        return self.joint_positions()

    def _command(self, q_target: np.ndarray) -> None:
        p, cid = self._p, self.client
        for k, j in enumerate(self.arm_joints):
            p.setJointMotorControl2(self.robot_id, j, p.POSITION_CONTROL, targetPosition=float(q_target[k]),
                                    targetVelocity=0.0, positionGain=self._kp[k], velocityGain=self._kd[k],
                                    force=self._forces[k], maxVelocity=self._vmax[k], physicsClientId=cid)
        p.setJointMotorControlArray(self.robot_id, self.finger_joints, p.POSITION_CONTROL,
                                    targetPositions=[FINGER_OPENING] * 2,
                                    forces=[self.config.finger_force] * 2, physicsClientId=cid)

    def step(self, q_target: np.ndarray) -> np.ndarray:
        """Command ``q_target (7,)`` rad and run one trajectory step (``substeps`` physics steps).

        Returns the measured joint positions (7,) rad afterwards. The arm's measured joints after
        each physics step are kept in :attr:`last_substeps` ``(substeps, 7)`` rad (its last row is
        the value returned); the substep collision metrics use them.
        """
        q = as_array("q_target", q_target, (N_JOINTS,))
        p, cid = self._p, self.client
        n = self.config.substeps
        start = self._last_cmd if self._last_cmd is not None else self.joint_positions()
        linear = self.config.command_mode == "linear"
        if not linear:
            self._command(q)
        t0 = time.perf_counter()
        sub = np.empty((n, N_JOINTS))
        for i in range(n):
            if linear:
                self._command(start + (q - start) * ((i + 1) / n))
            p.stepSimulation(physicsClientId=cid)
            sub[i] = self.joint_positions()
        self.last_substeps = sub
        self._last_cmd = q.copy()
        self.physics_steps += self.config.substeps
        if self.config.gui and self.config.realtime:
            rest = self.config.dt - (time.perf_counter() - t0)
            if rest > 0:
                time.sleep(rest)
        return sub[-1].copy()

    def joint_positions(self) -> np.ndarray:
        """(7,) rad, the arm's measured joint positions."""
        st = self._p.getJointStates(self.robot_id, self.arm_joints, physicsClientId=self.client)
        return np.array([s[0] for s in st])

    def joint_velocities(self) -> np.ndarray:
        """(7,) rad/s, the arm's measured joint velocities."""
        st = self._p.getJointStates(self.robot_id, self.arm_joints, physicsClientId=self.client)
        return np.array([s[1] for s in st])

    def link_pose(self, link_name: str = "panda_grasptarget") -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) m and quaternion (x, y, z, w) of a link of the actuated Panda (PyBullet's FK)."""
        p, cid = self._p, self.client
        for j in range(p.getNumJoints(self.robot_id, physicsClientId=cid)):
            if p.getJointInfo(self.robot_id, j, physicsClientId=cid)[12].decode() == link_name:
                s = p.getLinkState(self.robot_id, j, computeForwardKinematics=True, physicsClientId=cid)
                return np.array(s[4]), np.array(s[5])
        raise InputError("link_name", f"no link {link_name!r} in {self.urdf_path}")

    # ------------------------------------------------------------------ the ghost
    def _load_ghost_panda(self) -> None:
        p, cid = self._p, self.client
        x0 = self.config.ghost_x_offset
        orn = p.getQuaternionFromEuler((0.0, 0.0, np.pi))
        gid = p.loadURDF(self.urdf_path, basePosition=(x0, 0.0, 0.0), baseOrientation=orn, useFixedBase=True,
                         physicsClientId=cid)
        for link in range(-1, p.getNumJoints(gid, physicsClientId=cid)):
            p.setCollisionFilterGroupMask(gid, link, 0, 0, physicsClientId=cid)
            p.changeVisualShape(gid, link, rgbaColor=_GHOST_RGBA, physicsClientId=cid)
        names = {p.getJointInfo(gid, j, physicsClientId=cid)[1].decode(): j
                 for j in range(p.getNumJoints(gid, physicsClientId=cid))}
        self._ghost_robot = gid
        self._ghost_arm = [names[n] for n in ARM_JOINT_NAMES]
        self._ghost_fingers = [names[n] for n in FINGER_JOINT_NAMES]
        for j in self._ghost_fingers:
            p.resetJointState(gid, j, FINGER_OPENING, 0.0, physicsClientId=cid)
        # hold its joints where they are set (no sagging under gravity between resets)
        p.setJointMotorControlArray(gid, self._ghost_arm, p.VELOCITY_CONTROL, targetVelocities=[0.0] * N_JOINTS,
                                    forces=[1e4] * N_JOINTS, physicsClientId=cid)

    def _make_ghost_spheres(self, radii: np.ndarray) -> None:
        p, cid = self._p, self.client
        for b in self._ghost_bodies:
            p.removeBody(b, physicsClientId=cid)
        self._ghost_bodies = []
        for r in radii:
            vis = p.createVisualShape(p.GEOM_SPHERE, radius=float(r), rgbaColor=_GHOST_RGBA, physicsClientId=cid)
            self._ghost_bodies.append(p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=-1,
                                                        baseVisualShapeIndex=vis, basePosition=(0.0, 0.0, -5.0),
                                                        physicsClientId=cid))
        self._ghost_radii = np.array(radii, dtype=float)

    def set_ghost(self, spheres: np.ndarray | None = None, recorded_q: np.ndarray | None = None) -> None:
        """Show the ghost at one step.

        Args:
            spheres: (N, 4) placed world spheres (x, y, z, r) m — drawn with the ``"spheres"`` display.
            recorded_q: (7,) rad, the ghost's recorded joints — drawn with the ``"panda"`` display
                (the second Panda is already placed under ``rotate_180``).
        """
        p, cid = self._p, self.client
        if self._ghost_display == "spheres" and spheres is not None:
            S = as_array("spheres", spheres, (None, 4))
            if self._ghost_radii is None or len(self._ghost_radii) != len(S) or not np.allclose(self._ghost_radii, S[:, 3]):
                self._make_ghost_spheres(S[:, 3])
            for b, c in zip(self._ghost_bodies, S[:, :3]):
                p.resetBasePositionAndOrientation(b, c.tolist(), (0.0, 0.0, 0.0, 1.0), physicsClientId=cid)
        elif self._ghost_display == "panda" and recorded_q is not None:
            q = as_array("recorded_q", recorded_q, (N_JOINTS,))
            for k, j in enumerate(self._ghost_arm):
                p.resetJointState(self._ghost_robot, j, float(q[k]), 0.0, physicsClientId=cid)

    def ghost_panda_link_position(self, link_name: str = "panda_grasptarget") -> np.ndarray:
        """World position (3,) m of a link of the ghost Panda (``"panda"`` display only)."""
        if self._ghost_robot is None:
            raise InputError("ghost_display", "the ghost is not drawn as a Panda (needs ghost_placement='rotate_180')")
        p, cid = self._p, self.client
        for j in range(p.getNumJoints(self._ghost_robot, physicsClientId=cid)):
            if p.getJointInfo(self._ghost_robot, j, physicsClientId=cid)[12].decode() == link_name:
                return np.array(p.getLinkState(self._ghost_robot, j, computeForwardKinematics=True,
                                               physicsClientId=cid)[4])
        raise InputError("link_name", f"no link {link_name!r}")

    def ghost_sphere_positions(self) -> np.ndarray:
        """(N, 3) m, where the ghost's sphere bodies are drawn (``"spheres"`` display)."""
        p, cid = self._p, self.client
        return np.array([p.getBasePositionAndOrientation(b, physicsClientId=cid)[0] for b in self._ghost_bodies])


"""The evaluation's settings: one frozen, validated :class:`EvalConfig`.

Defaults reproduce the thesis's simulated evaluation (section 4.2): replan every 8 steps,
blend the first two steps after a replan (1/3 new + 2/3 old, then 2/3 new + 1/3 old),
20 PyBullet substeps per trajectory step of :data:`~hybrid_planner.robot.limits.DT`, position
control, the ghost placed as in :data:`~hybrid_planner.scenes.COLLISION_AVOIDANCE_SCENE` — with one
addition since session 11: a refined plan is checked at every step between two replans and replanned
at once when it is no longer clear (``monitor=True``; ``monitor=False`` is the thesis's loop).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from .._validate import check_choice, check_int_in, check_positive_int, check_range
from ..errors import OutOfRangeError, ShapeError
from ..robot.limits import DATASHEET_LIMITS, DT, N_JOINTS, STEPS_PER_PHASE
from ..scenes import COLLISION_AVOIDANCE_SCENE

__all__ = ["EvalConfig", "GHOST_DISPLAYS", "PANDA_MAX_TORQUES", "COMMAND_MODES"]

#: How a step's joint target reaches the motors over the substeps: ``"linear"`` interpolates from
#: the previous command to the new one (one target per physics step, like a robot's 1 kHz
#: interpolator); ``"hold"`` sets the new target once and lets the servo converge (the thesis).
COMMAND_MODES = ("linear", "hold")

#: How the ghost is drawn in PyBullet: its 61 spheres, a second Panda (only where a real Panda can
#: stand, i.e. ``rotate_180``), nothing, or ``"auto"`` (a Panda under ``rotate_180``, else spheres).
GHOST_DISPLAYS = ("auto", "spheres", "panda", "none")

#: The Panda URDF's joint efforts (N m), the datasheet's torque limits: the motors' force caps.
PANDA_MAX_TORQUES = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)


@dataclass(frozen=True)
class EvalConfig:
    """Settings of the closed-loop evaluation (validated on construction; use ``dataclasses.replace``).

    Attributes:
        replan_every: steps executed between two plans (the thesis's action horizon, 8).
        monitor: at every step between two replans, ask a planner that has ``monitor(obs, plan)``
            (:meth:`hybrid_planner.planner.Planner.monitor`; the evaluation's adapter passes it on for
            refined planners only) whether the plan is still clear under a forecast made from that
            step's observation, and replan at once when it is not (an *early* replan, off the
            ``replan_every`` grid; the next replan stays on the grid). Default True (session 11: the
            default planner meets issue 13's targets in this loop); False is the thesis's protocol,
            plans only on the grid.
        resume: with ``monitor``, at the steps between where the running plan is safe but not certified
            (a verified stop, a path short of an occupied target) and still clear, ask a planner that has
            ``resume(obs, plan)`` (:meth:`hybrid_planner.planner.Planner.resume`) for a better plan — certified,
            or safe and ending closer to the target — and switch to it when there is one (an early replan,
            ``PlanCall.resumed``). Default True (session 12: phases stopped mid-way no longer wait for the
            grid); False checks only.
        blend: blend the first steps after a replan between the old and the new plan (thesis 4.2.2);
            ``False`` is the ablation (switch straight to the new plan).
        blend_weights: weight of the *new* plan on the 1st, 2nd, ... step after a replan, each in
            [0, 1] (thesis: (1/3, 2/3)); the old plan gets ``1 - w``.
        blend_smooth: also blend a new plan that the planner certifies within the limits from the
            measured state (``result.certificate.within_limits``). Default False: such a plan already
            continues smoothly from where the arm is, and mixing two of them can break the limits
            (measured: refined plans blended gave acceleration violations, unblended none). The
            thesis blended every replan: ``blend_smooth=True`` reproduces that.
        substeps: physics steps per trajectory step (thesis: 20).
        dt: s per trajectory step; the physics step is ``dt / substeps``.
        command_mode: one of :data:`COMMAND_MODES` (default ``"linear"``).
        position_gain, velocity_gain: PyBullet ``POSITION_CONTROL`` gains. ``position_gain=None``
            picks 1.0 for ``"linear"`` (tracks to ~0.05 mrad at 2 rad/s) and 0.3 for ``"hold"``
            (PyBullet's default 0.1 lags by several mrad, 1.0 oscillates at speed with ``"hold"``).
        max_forces: (7,) N m, the motors' force caps (the URDF's efforts, 87 / 12 N m).
        max_velocities: (7,) rad/s, the motors' velocity caps (the datasheet's): a command that asks
            for more makes the arm lag at full speed instead of whipping round.
        finger_force: N, holding the fingers open at 0.04 m.
        soft_limits: PyBullet's joint stops at the datasheet's position limits (the URDF's safety
            limits) instead of the URDF's wider hard limits.
        limit_snap_rad: measured joints at most this far past a position limit (the joint stop's
            solver tolerance, ~2e-8 rad) are put on the limit in the planner's observation (counted
            as ``observation_snaps``); the metrics use the measured values as they are.
        gravity: m/s^2 along z.
        ghost_placement: ``"mirror_x"`` (thesis) or ``"rotate_180"``; the ghost's recorded joints are
            placed by :func:`hybrid_planner.robot.mesh_distance.apply_placement` with it.
        ghost_x_offset: m, the placement's x shift (1 m).
        ghost_display: one of :data:`GHOST_DISPLAYS`.
        gui: open PyBullet's GUI instead of ``DIRECT``.
        realtime: in the GUI, sleep so that one step takes ``dt`` of wall time.
        collision_margin: m; a phase collides when a signed distance (spheres, or meshes) is below it.
        mesh_check: also run the exact-mesh collision check (coal).
        substep_check: also count collisions at every physics substep (the arm's measured joints,
            the ghost interpolated linearly in joint space between its rows), spheres and — with
            ``mesh_check`` — meshes (``docs/evaluation.md`` → Protocol).
        mesh_geometry: ``"convex"`` (signed distances on the links' convex hulls) or ``"mesh"``.
        steps_per_phase: 34.
        oracle_after_steps: rows of the next phase's ghost appended to ``ghost_future`` (what the
            ``oracle`` forecast may know about the ghost while the arm waits at a phase's end), 0..34.
        ghost_before_steps: steps of the previous phase the planner may see, 0..33: the ghost for the
            forecast (``ExecutorObservation.ghost_before``; the arm has watched it then) and the arm's
            measured joints for continuity at the handover (``ExecutorObservation.joints_before``).
        seed: seeds everything random in the evaluation (planner sampling gets it through the planner).
    """

    replan_every: int = 8
    monitor: bool = True
    resume: bool = True
    blend: bool = True
    blend_weights: tuple[float, ...] = (1.0 / 3.0, 2.0 / 3.0)
    blend_smooth: bool = False
    substeps: int = 20
    dt: float = DT
    command_mode: str = "linear"
    position_gain: float | None = None
    velocity_gain: float = 1.0
    max_forces: tuple[float, ...] = PANDA_MAX_TORQUES
    max_velocities: tuple[float, ...] = tuple(float(v) for v in DATASHEET_LIMITS.v_max)
    finger_force: float = 20.0
    soft_limits: bool = True
    limit_snap_rad: float = 1e-6
    gravity: float = -9.81
    ghost_placement: str = COLLISION_AVOIDANCE_SCENE.ghost_placement  # type: ignore[assignment]  # this scene has one
    ghost_x_offset: float = COLLISION_AVOIDANCE_SCENE.ghost_x_offset
    ghost_display: str = "auto"
    gui: bool = False
    realtime: bool = False
    collision_margin: float = 0.0
    mesh_check: bool = True
    substep_check: bool = True
    mesh_geometry: str = "convex"
    steps_per_phase: int = STEPS_PER_PHASE
    oracle_after_steps: int = 8
    ghost_before_steps: int = 8
    seed: int = 0

    def __post_init__(self):
        check_positive_int("replan_every", self.replan_every)
        if not isinstance(self.blend, (bool, np.bool_)):
            raise OutOfRangeError("blend", f"expected True or False, got {self.blend!r}")
        w = tuple(float(check_range(f"blend_weights[{k}]", v, 0.0, 1.0)) for k, v in enumerate(self.blend_weights))
        if len(w) >= self.replan_every:
            raise OutOfRangeError("blend_weights", f"at most replan_every - 1 = {self.replan_every - 1} weights, got {len(w)}")
        object.__setattr__(self, "blend_weights", w)
        check_positive_int("substeps", self.substeps)
        check_range("dt", self.dt, 0.0, 10.0, lo_open=True)
        check_choice("command_mode", self.command_mode, COMMAND_MODES)
        if self.position_gain is not None:
            object.__setattr__(self, "position_gain", check_range("position_gain", self.position_gain, 0.0, 10.0,
                                                                  lo_open=True))
        check_range("velocity_gain", self.velocity_gain, 0.0, 10.0)
        for name, unit in (("max_forces", "N m"), ("max_velocities", "rad/s")):
            f = tuple(float(v) for v in getattr(self, name))
            if len(f) != N_JOINTS:
                raise ShapeError(name, f"expected {N_JOINTS} values ({unit}), got {len(f)}")
            for k, v in enumerate(f):
                check_range(f"{name}[{k}]", v, 0.0, lo_open=True)
            object.__setattr__(self, name, f)
        check_range("finger_force", self.finger_force, 0.0)
        check_range("gravity", self.gravity, -100.0, 100.0)
        check_choice("ghost_placement", self.ghost_placement, ("mirror_x", "rotate_180"))
        check_range("ghost_x_offset", self.ghost_x_offset)
        check_choice("ghost_display", self.ghost_display, GHOST_DISPLAYS)
        if self.ghost_display == "panda" and self.ghost_placement != "rotate_180":
            raise OutOfRangeError("ghost_display", "'panda' needs ghost_placement='rotate_180' "
                                  "(a mirrored Panda cannot stand there; use 'spheres')")
        check_range("limit_snap_rad", self.limit_snap_rad, 0.0, 1e-3)
        check_int_in("ghost_before_steps", self.ghost_before_steps, 0, STEPS_PER_PHASE - 1)
        check_int_in("oracle_after_steps", self.oracle_after_steps, 0, STEPS_PER_PHASE)
        for name in ("gui", "realtime", "mesh_check", "substep_check", "blend_smooth", "soft_limits", "monitor", "resume"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise OutOfRangeError(name, f"expected True or False, got {getattr(self, name)!r}")
        check_range("collision_margin", self.collision_margin, -0.1, 0.5)
        check_choice("mesh_geometry", self.mesh_geometry, ("convex", "mesh"))
        check_positive_int("steps_per_phase", self.steps_per_phase)
        if self.steps_per_phase < 2:
            raise OutOfRangeError("steps_per_phase", f"must be >= 2, got {self.steps_per_phase}")
        check_int_in("seed", self.seed)

    # ------------------------------------------------------------------ derived
    @property
    def physics_dt(self) -> float:
        """s per physics step (``dt / substeps``; 5 ms by default)."""
        return self.dt / self.substeps

    @property
    def resolved_position_gain(self) -> float:
        """The position gain used: ``position_gain``, or 1.0 (``"linear"``) / 0.3 (``"hold"``)."""
        if self.position_gain is not None:
            return float(self.position_gain)
        return 1.0 if self.command_mode == "linear" else 0.3

    @property
    def plan_steps(self) -> tuple[int, ...]:
        """Phase steps at which a plan is made: 0, 8, 16, 24, 32 by default."""
        return tuple(range(0, self.steps_per_phase - 1, self.replan_every))

    @property
    def resolved_ghost_display(self) -> str:
        if self.ghost_display != "auto":
            return self.ghost_display
        return "panda" if self.ghost_placement == "rotate_180" else "spheres"

    def with_(self, **changes: Any) -> "EvalConfig":
        """A validated copy with ``changes`` (``dataclasses.replace``)."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["blend_weights"] = list(self.blend_weights)
        d["max_forces"] = list(self.max_forces)
        d["max_velocities"] = list(self.max_velocities)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "EvalConfig":
        d = dict(d)
        for k in ("blend_weights", "max_forces", "max_velocities"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)

    def fingerprint(self) -> str:
        """Short hash of the settings that change results (not ``gui`` / ``realtime``)."""
        d = self.to_dict()
        d.pop("gui"), d.pop("realtime")
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]

"""Joint limits of the Franka Panda: the one place they live.

Position limits are the URDF's safety-controller (soft) limits, which equal the
Franka datasheet's. Velocity, acceleration and jerk limits are the datasheet's.
cuRobo plans with far stricter acceleration (15 rad/s^2) and jerk (500 rad/s^3);
the datasheet jerk limits are meant for 1 kHz control and hardly ever bind at a
trajectory step of ~0.1 s, so :data:`PLANNING_LIMITS` (cuRobo's) is what the
planner enforces by default and :data:`DATASHEET_LIMITS` is the outer bound.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from .._validate import as_array
from ..errors import OutOfRangeError

__all__ = [
    "JointLimits",
    "DATASHEET_LIMITS",
    "PLANNING_LIMITS",
    "DT",
    "STEPS_PER_PHASE",
    "N_JOINTS",
    "FINGER_OPENING",
    "CUROBO_ACC",
    "CUROBO_JERK",
]

#: Duration of one trajectory step in seconds (thesis: 0.07-0.099 s).
DT: float = 0.1
#: Steps in one pick, place or retract phase.
STEPS_PER_PHASE: int = 34
#: Actuated arm joints (fingers are held open and not planned).
N_JOINTS: int = 7
#: Finger joint position (m) held fixed for both fingers: fully open.
FINGER_OPENING: float = 0.04


def _vec(x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64).reshape(N_JOINTS)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, each a read-only (7,) array.

    Attributes:
        q_min, q_max: position limits, rad.
        v_max: velocity limit (symmetric), rad/s.
        a_max: acceleration limit (symmetric), rad/s^2.
        j_max: jerk limit (symmetric), rad/s^3.
        name: a label used in reports.
    """

    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    j_max: np.ndarray
    name: str = field(default="custom")

    def __post_init__(self):
        for f in ("q_min", "q_max", "v_max", "a_max", "j_max"):
            object.__setattr__(self, f, _vec(as_array(f, getattr(self, f), (N_JOINTS,))))
        if np.any(self.q_min >= self.q_max):
            raise OutOfRangeError("q_min", "must be strictly below q_max for every joint")
        for f in ("v_max", "a_max", "j_max"):
            if np.any(getattr(self, f) <= 0):
                raise OutOfRangeError(f, "must be > 0 for every joint")

    def scaled(self, factor: float, name: str | None = None) -> "JointLimits":
        """Velocity, acceleration and jerk limits scaled by ``factor`` (positions kept)."""
        if not (0 < factor):
            raise OutOfRangeError("factor", f"must be > 0, got {factor}")
        return JointLimits(self.q_min, self.q_max, self.v_max * factor, self.a_max * factor,
                           self.j_max * factor, name or f"{self.name}x{factor:g}")

    def check_positions(self, q: ArrayLike, name: str = "q", tol: float = 1e-9) -> np.ndarray:
        """Raise :class:`OutOfRangeError` if any joint of ``q`` (..., 7) is outside the limits."""
        q = as_array(name, q)
        if q.shape[-1:] != (N_JOINTS,):
            from ..errors import ShapeError
            raise ShapeError(name, f"last dimension must be {N_JOINTS} joints, got shape {q.shape}")
        lo = q < self.q_min - tol
        hi = q > self.q_max + tol
        if np.any(lo | hi):
            idx = np.argwhere(lo | hi)[0]
            j = int(idx[-1])
            raise OutOfRangeError(
                name,
                f"joint {j + 1} = {q[tuple(idx)]:.4f} rad at index {tuple(int(i) for i in idx)} is outside "
                f"[{self.q_min[j]:.4f}, {self.q_max[j]:.4f}] rad",
            )
        return q

    def to_dict(self) -> dict:
        return {"name": self.name, **{f: getattr(self, f).tolist() for f in ("q_min", "q_max", "v_max", "a_max", "j_max")}}


_Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
_Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])

#: Franka datasheet limits: the outer bound every plan is reported against.
DATASHEET_LIMITS = JointLimits(
    q_min=_Q_MIN,
    q_max=_Q_MAX,
    v_max=np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]),
    a_max=np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]),
    j_max=np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0]),
    name="datasheet",
)

#: cuRobo's published planning limits (acceleration 15 rad/s^2, jerk 500 rad/s^3 for every joint).
CUROBO_ACC, CUROBO_JERK = 15.0, 500.0

#: What the planner enforces by default: cuRobo's acceleration and jerk, never looser than the
#: datasheet (joint 2's datasheet acceleration, 7.5 rad/s^2, is stricter than cuRobo's 15).
PLANNING_LIMITS = JointLimits(
    q_min=_Q_MIN,
    q_max=_Q_MAX,
    v_max=DATASHEET_LIMITS.v_max,
    a_max=np.minimum(CUROBO_ACC, DATASHEET_LIMITS.a_max),
    j_max=np.minimum(CUROBO_JERK, DATASHEET_LIMITS.j_max),
    name="curobo",
)

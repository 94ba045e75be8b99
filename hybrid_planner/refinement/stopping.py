"""The stopping trajectory: brake along the current motion, then hold — what a planner returns
when it found nothing safe in time.

:func:`braking_proposal` continues the executed rows with a velocity that falls smoothly to zero
(the smoothstep profile ``1 - (3 s² - 2 s³)`` over ``n`` steps, ``n`` long enough that the
deceleration stays within half the acceleration limit) and then holds the stopping configuration.
:meth:`Refiner.refine <hybrid_planner.refinement.scp.Refiner.refine>` with no target then makes
it feasible (its restoration QP enforces the velocity, acceleration and jerk limits from the
measured history) and keeps it clear of the obstacles where it can, and its certificate says
whether the stop is collision-free and within the limits: a *verified* stop, or not.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from .._validate import as_array, check_positive_int, check_range
from ..errors import ShapeError
from ..robot.limits import DT, N_JOINTS, JointLimits

__all__ = ["braking_proposal"]


def braking_proposal(q_executed: ArrayLike, steps: int, limits: JointLimits, dt: float = DT) -> np.ndarray:
    """A (steps, 7) rad trajectory: the executed rows, then a smooth stop, then a hold.

    Args:
        q_executed: (n, 7) rad, the rows already executed (row n-1 = now; n >= 1). The current
            velocity is their last difference (zero when n = 1).
        steps: rows of the result (> n).
        limits: the velocity and acceleration limits the braking profile is sized for, and the
            position limits the stopping configuration is kept within.
        dt: step duration, s.
    """
    qe = as_array("q_executed", q_executed, (None, N_JOINTS))
    n = qe.shape[0]
    check_positive_int("steps", steps)
    check_range("dt", dt, 0.0, lo_open=True)
    if n < 1 or steps <= n:
        raise ShapeError("q_executed", f"expected 1 <= n < steps = {steps} executed rows, got {n}")
    v = (qe[-1] - qe[-2]) / dt if n >= 2 else np.zeros(N_JOINTS)
    v = np.clip(v, -limits.v_max, limits.v_max)
    # smoothstep velocity profile: peak deceleration 1.5 |v| / (k dt) <= a_max / 2
    k_need = np.max(3.0 * np.abs(v) / (limits.a_max * dt)) if np.any(v) else 0.0
    k = int(min(max(3, math.ceil(k_need)), steps - n))
    s = np.arange(1, k + 1) / k
    vel = v[None] * (1.0 - (3 * s ** 2 - 2 * s ** 3))[:, None]  # (k, 7), the last one 0
    brake = qe[-1] + dt * np.cumsum(vel, axis=0)
    brake = np.clip(brake, limits.q_min, limits.q_max)
    hold = np.repeat(brake[-1:], steps - n - k, axis=0)
    return np.vstack([qe, brake, hold])

"""The stop planned one call ahead: recursive feasibility for the receding-horizon planner.

A plan is certified over the next ``horizon_steps`` (8: until the next replan). That says nothing
about the state the arm is in *at* the next replan: when the other arm approaches, the next call
may find neither a certified plan nor a verified stop within its deadline (finding a stop that
swerves clear can take several times the budget), and it then returns an uncertified plan.

So each call that returns a safe plan, and has budget left, also plans the **contingency**: the
plan's rows up to the next replan step ``t + R`` (``R`` = the horizon), then a stop (braking along
the plan's motion, :func:`~hybrid_planner.refinement.stopping.braking_proposal`, refined to stay clear
when braking straight does not), checked against this call's forecast up to ``t + R + R``. The next
call, if it finds nothing safe in time, re-certifies that contingency against *its* forecast — a
check, not a search, a few milliseconds — and returns it as its verified stop. Its safety flag comes
from that check alone, never from the earlier call.

The contingency is only reused by the next call of the same phase (same target, ``obs.t == t + R``)
whose executed rows follow the plan (within :data:`FOLLOW_TOL_RAD`); anything else discards it, and
:meth:`Planner.reset() <hybrid_planner.planner.Planner.reset>` forgets it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .refinement.certificate import Certificate
from .refinement.stopping import braking_proposal
from .robot.limits import STEPS_PER_PHASE, JointLimits

if TYPE_CHECKING:
    from .refinement.scp import Refiner

__all__ = ["Contingency", "FOLLOW_TOL_RAD", "plan_contingency", "contingency_rows"]

#: How far (rad, any joint, any executed row) the measured joints may be from the plan a contingency
#: continues for it to be reused; the executor's tracking error is well below this.
FOLLOW_TOL_RAD = 0.02


@dataclass(frozen=True, eq=False)
class Contingency:
    """A stop planned at step ``t_made`` for use at the replan step ``t_from``.

    Attributes:
        target: (7,) the phase's target pose (x, y, z, w, i, j, k) the plan was made for.
        t_made: the step of the call that planned it.
        t_from: the step of the next replan, where the stop may take over (``t_made + R``).
        q: (34, 7) rad, the plan's rows ``0..t_from``, then the braking stop and the hold.
        certificate: its certificate against the forecast of the call that made it (a record: the
            call that uses it certifies it again).
        refined: whether braking straight was not clear, so the stop was refined.
    """

    target: np.ndarray
    t_made: int
    t_from: int
    q: np.ndarray
    certificate: Certificate
    refined: bool

    def applies(self, t: int, target: np.ndarray, joints: np.ndarray) -> bool:
        """Whether a call at step ``t`` for ``target (7,)`` whose executed rows are ``joints (t+1, 7)`` rad
        may use this contingency: same phase, at ``t_from``, the plan followed within :data:`FOLLOW_TOL_RAD`."""
        if t != self.t_from or joints.shape[0] != t + 1 or not np.array_equal(target, self.target):
            return False
        return bool(np.max(np.abs(joints - self.q[:t + 1])) <= FOLLOW_TOL_RAD)


def contingency_rows(hist: np.ndarray, plan_q: np.ndarray, t_from: int, limits: JointLimits, dt: float) -> np.ndarray:
    """(h + 34, 7) rad: ``hist (h, 7)``, the plan's rows ``0..t_from``, then braking along the plan's
    motion at ``t_from`` and holding (:func:`~hybrid_planner.refinement.stopping.braking_proposal`)."""
    executed = np.vstack([hist, plan_q[:t_from + 1]])
    return braking_proposal(executed, hist.shape[0] + STEPS_PER_PHASE, limits, dt)


def plan_contingency(refiner: Refiner, hist: np.ndarray, plan_q: np.ndarray, t: int, replan_steps: int,
                     target: np.ndarray, obst_x: np.ndarray, deadline: float | None) -> Contingency | None:
    """The contingency of a plan made at step ``t`` (None where the phase ends before the next replan).

    Args:
        refiner: the planner's :class:`~hybrid_planner.refinement.scp.Refiner`.
        hist: (h, 7) rad, the history rows the call's refinement prepended.
        plan_q: (34, 7) rad, the call's plan.
        t: the call's step; the stop takes over at ``t + replan_steps``.
        replan_steps: steps until the next replan (the planner's horizon).
        target: (7,) the phase's target pose.
        obst_x: (h + 34, N, 4) m, the call's obstacles (history rows first).
        deadline: ``perf_counter`` seconds by which the refinement of a stop must end (None: none).

    Braking straight is certified first (a check, about a millisecond); only when it is not clear is
    the stop refined, within ``deadline``.
    """
    t_from = t + replan_steps
    if t_from >= STEPS_PER_PHASE - 1:
        return None
    h = hist.shape[0]
    cfg = refiner.config
    prop = contingency_rows(hist, plan_q, t_from, cfg.limits, cfg.dt)
    n_fixed = h + t_from + 1
    until = min(h + t_from + replan_steps, h + STEPS_PER_PHASE - 1)
    cert = refiner.certify(prop, obst_x, n_fixed=n_fixed, collision_horizon=until, deadline=deadline)
    q, refined = prop, False
    if not cert.safe:
        rr = refiner.refine(prop, obst_x, q_executed=prop[:n_fixed], deadline=deadline, collision_horizon=until)
        cert_r = refiner.certify(rr.q, obst_x, n_fixed=n_fixed, collision_horizon=until, deadline=deadline)
        if cert_r.rank() < cert.rank():
            q, cert, refined = rr.q, cert_r, True
    return Contingency(np.array(target, copy=True), t, t_from, np.array(q[h:], copy=True), cert, refined)

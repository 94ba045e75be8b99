"""The refinement's named strategies: one start repair before the main SCP run, and the fallbacks after it.

* :class:`TerminalIkBend` (start repair, ``RefineConfig.terminal_ik``): the proposal's end is blocked at
  the last step, which the pose target pins to one IK branch; bend the proposal towards a
  collision-aware IK goal before the SCP starts.
* :data:`FALLBACKS`, tried in this order on calls not yet certified, each only while the budget lasts:

  1. :class:`ColdStart` (``fallback_cold_start``): SCP is local; run once more from the minimum-jerk
     joint path to the proposal's end (or the IK goal).
  2. :class:`TargetPush` (``target_push``): safe but off a target not provably occupied; continue from
     the best plan with the target slack weighted up.
  3. :class:`IkGoalReplan` (``terminal_ik``): the target was missed; plan to a collision-aware IK goal
     held as a joint goal (a nested refinement), from the bent proposal, then from the minimum-jerk path.

Every fallback has the same signature, ``attempt(refiner, ctx, progress) -> tuple[Candidate, ...]``
(nothing, or the checked candidates it produced, in order), and says how a candidate is kept
(:meth:`Fallback.keeps`: :func:`~hybrid_planner.refinement.state.better` or
:func:`~hybrid_planner.refinement.state.ranks_higher`) and what the message then says
(:meth:`Fallback.noted`). The pipeline (:func:`hybrid_planner.refinement.pipeline.run_fallbacks`) checks
:meth:`Fallback.applies` and the budget, and keeps what ranks higher.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import replace
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from ..robot.limits import N_JOINTS, JointLimits
from ..smoothness import min_jerk
from .certificate import certify_trajectory
from .config import RefineConfig, RefineResult
from .scp_run import run_scp, settled_when_blocked
from .state import Candidate, Progress, ScpContext, Start, Trace, better, ranks_higher, without_goal

if TYPE_CHECKING:
    from .scp import Refiner

__all__ = ["Fallback", "TerminalIkBend", "ColdStart", "TargetPush", "IkGoalReplan", "START_REPAIR", "FALLBACKS",
           "terminal_goal", "bend", "ik_verdict"]


# ---------------------------------------------------------------------------- shared pieces
def terminal_goal(refiner: Refiner, q_end: np.ndarray, target_pose: np.ndarray, obstacles_last: np.ndarray,
                  deadline: float = np.inf) -> tuple[np.ndarray | None, bool]:
    """A joint goal (7,) rad for ``target_pose`` clear of ``obstacles_last (N, 4)`` by the QP margin, or None.

    Two deterministic searches of 20 restarts each: the first pulls every solution's null space
    towards ``q_end`` (a goal near the proposal's end is preferred); when all of those collide,
    the second has no pull, so its random restarts land on other IK branches and elbow angles
    (with the pull, every restart slid back to the same blocked self-motion). Under a finite
    ``deadline`` (``time.perf_counter()`` seconds) no search and no restart starts that would likely
    end after it.

    Returns:
        (goal or None, whether both searches ran in full).
    """
    from ..robot.ik import IKConfig, solve_ik

    cfg = refiner.config
    if obstacles_last.shape[0] == 0:
        return None, True
    seed_q = np.clip(q_end, refiner.robot.limits.q_min, refiner.robot.limits.q_max)
    ik_cfg = IKConfig(collision_margin=cfg.margin_m + cfg.plan_margin_extra_m, max_restarts=20,
                      tolerance_pos=min(1e-4, cfg.target_tol_pos_m), tolerance_ang=min(1e-3, cfg.target_tol_ang_rad))
    budget = bool(np.isfinite(deadline))
    for c in (ik_cfg, replace(ik_cfg, nullspace_gain=0.0)):
        # the first attempt of a search always runs; later restarts stop one attempt before the end
        if time.perf_counter() >= deadline or (budget and time.perf_counter() + refiner.costs("ik") > deadline):
            return None, False
        t0 = time.perf_counter()
        ik = solve_ik(target_pose, seed_q=seed_q, robot=refiner.robot, sphere_model=refiner.spheres,
                      obstacle_spheres=obstacles_last, seed=0, config=c,
                      deadline=deadline - refiner.costs("ik") if budget else None)
        refiner.costs.note("ik", time.perf_counter() - t0, ik.restarts + 1)
        if ik.success:
            return ik.q, True
        if ik.restarts < c.max_restarts and ik.status != "unreachable":  # cut short by the deadline
            return None, False
    return None, True


def ik_verdict(goal: np.ndarray | None, complete: bool) -> bool | None:
    """``RefineResult.target_ik_clear`` of a terminal-goal search: True (found), False (searched in
    full, nothing clear), None (cut short by the budget: no verdict)."""
    if goal is not None:
        return True
    return False if complete else None


def bend(limits: JointLimits, x0: np.ndarray, goal: np.ndarray, n_fixed: int) -> np.ndarray:
    """``x0 (T, 7)`` rad bent smoothly (minimum-jerk weights) so that its last step is ``goal (7,)``; rows
    before ``n_fixed`` unchanged, joints kept within ``limits``' positions."""
    T = x0.shape[0]
    w = min_jerk(np.zeros(N_JOINTS), np.ones(N_JOINTS), T - n_fixed + 1)[1:]
    x = x0.copy()
    x[n_fixed:] += w * (goal - x0[-1])
    x[n_fixed:] = np.clip(x[n_fixed:], limits.q_min, limits.q_max)
    return x


def _min_jerk_path(q_executed: np.ndarray, end: np.ndarray, T: int) -> np.ndarray:
    """(T, 7) rad: the executed steps, then the minimum-jerk joint path from the current state to ``end``."""
    n_fixed = q_executed.shape[0]
    return np.vstack([q_executed, min_jerk(q_executed[-1], end, T - n_fixed + 1)[1:]])


def _checked_start(refiner: Refiner, ctx: ScpContext, q: np.ndarray) -> Start | None:
    """``q``'s path evaluation and (planning-limit) certificate; None when the budget ran out first."""
    p = ctx.problem
    ev = refiner._evaluate(q, p.obstacles, p.n_fixed, p.until, t_end=p.t_end)
    if ev is None:
        return None
    cert, _ = certify_trajectory(refiner.geometry, q, p.obstacles, p.n_fixed, p.target_pose_cert, refiner.config, ev,
                                 outer=False, goal_q=p.goal_q)
    return Start(q, ev, cert)


def _trace_of(result: RefineResult) -> Trace:
    """The QP solves of a nested refinement, as a :class:`Trace`."""
    return Trace(list(result.log), list(result.solve_times_s), list(result.qp_statuses), result.iterations,
                 result.out_of_time)


# ---------------------------------------------------------------------------- the start repair
class TerminalIkBend:
    """Start repair: when the proposal's last configuration is closer than the QP margin to the obstacles
    at the last step (a forecast, or the true ghost, standing where the arm must end), seek a
    collision-aware IK goal for the target and bend the proposal smoothly towards it; the bent proposal
    becomes the start and the reference the cost stays near (the original end is unusable)."""

    name: ClassVar[str] = "terminal_ik_bend"
    NOTE: ClassVar[str] = " (the proposal's end was blocked at the last step: bent towards a collision-aware IK goal)"

    def applies(self, config: RefineConfig, ctx: ScpContext, progress: Progress) -> bool:
        """A pose target without a joint goal, ``terminal_ik``, the last step checked and its end blocked."""
        p = ctx.problem
        if not (p.target_pose is not None and p.goal_q is None and config.terminal_ik and p.end_checked):
            return False
        if p.blocked:  # proven: no configuration within the target tolerance clears the margin, so no goal exists
            return False
        ev0 = progress.proposal.evaluation
        end_clear = ev0.sample_lb[ev0.time >= p.T - 1 - 1e-9]
        return bool(end_clear.size and end_clear.min() < config.margin_m + config.plan_margin_extra_m)

    def __call__(self, refiner: Refiner, ctx: ScpContext, progress: Progress) -> ScpContext:
        """Search the goal (under a budget with a third of what is left: the SCP that follows is what makes
        the plan safe), bend, check. Returns the context of the main run; sets ``progress.start``,
        ``goal``, ``ik_clear``, ``note``, and ``trace.out_of_time`` when the bent path could not be
        checked in time (then no SCP runs)."""
        p = ctx.problem
        now = time.perf_counter()
        ik_end = p.t_end if not np.isfinite(p.t_end) else now + (p.t_end - now) / 3.0
        assert p.target_pose is not None  # applies(): a pose target
        goal, complete = terminal_goal(refiner, p.x0[-1], p.target_pose, p.obstacles[-1], ik_end)
        progress.goal, progress.ik_clear = goal, ik_verdict(goal, complete)
        if goal is None:
            return ctx
        start = _checked_start(refiner, ctx, bend(refiner.robot.limits, p.x0, goal, p.n_fixed))
        if start is None:  # out of time: the proposal stands
            progress.trace.out_of_time = True
            return ctx
        progress.start, progress.note = start, self.NOTE
        return replace(ctx, consts=ctx.structure.call_constants(start.q, p.q_executed), reference=start.q)


# ---------------------------------------------------------------------------- the fallbacks
class Fallback(ABC):
    """A further attempt after the main SCP run, on a call not yet certified.

    The pipeline calls :meth:`attempt` only when :meth:`applies` and the budget allows it; it offers the
    returned candidates, in order, to :meth:`keeps` against the best so far, and on a keep sets the
    message's note to :meth:`noted`.
    """

    #: the strategy's name (log tag of its SCP iterations where it has its own)
    name: ClassVar[str]

    @abstractmethod
    def applies(self, config: RefineConfig, ctx: ScpContext, progress: Progress) -> bool:
        """Whether the fallback is wanted here (its settings and the best plan so far; not the budget)."""

    @abstractmethod
    def attempt(self, refiner: Refiner, ctx: ScpContext, progress: Progress) -> tuple[Candidate, ...]:
        """Run the fallback; returns the checked candidates it produced, in order (possibly none). Adds its
        QP solves to ``progress.trace`` and sets ``progress.trace.out_of_time`` when the budget cut it short."""

    def keeps(self, candidate: Candidate, best: Candidate) -> bool:
        """Whether ``candidate`` replaces ``best`` (default: its certificate ranks strictly higher)."""
        return ranks_higher(candidate, best)

    @abstractmethod
    def noted(self, note: str, config: RefineConfig, ctx: ScpContext, progress: Progress) -> str:
        """The message's note once a candidate of this fallback was kept (``note``: the note so far)."""


class ColdStart(Fallback):
    """SCP is local: start once more from the minimum-jerk joint path to the proposal's end (the joint
    goal, or the IK goal of the start repair); same cost, still near the proposal. Kept by
    :func:`~hybrid_planner.refinement.state.better` (its merit is comparable)."""

    name: ClassVar[str] = "fallback"

    def applies(self, config: RefineConfig, ctx: ScpContext, progress: Progress) -> bool:
        p = ctx.problem
        return bool(config.fallback_cold_start and not progress.best.certificate.certified
                    and progress.failure is None and p.n_fixed < p.T - 1
                    and not settled_when_blocked(p, progress.best))

    def attempt(self, refiner: Refiner, ctx: ScpContext, progress: Progress) -> tuple[Candidate, ...]:
        p = ctx.problem
        end = p.goal_q if p.goal_q is not None else (progress.goal if progress.goal is not None else p.proposal[-1])
        x1 = _min_jerk_path(p.q_executed, end, p.T)
        if not np.max(np.abs(x1 - progress.start.q)) > 1e-6:  # the main run started there already
            return ()
        start = _checked_start(refiner, ctx, x1)
        if start is None:
            progress.trace.out_of_time = True
            return ()
        outcome = run_scp(refiner, ctx, start)
        progress.trace.absorb(outcome.trace, self.name)
        return (outcome.best,)

    def keeps(self, candidate: Candidate, best: Candidate) -> bool:
        return better(candidate, best)

    def noted(self, note: str, config: RefineConfig, ctx: ScpContext, progress: Progress) -> str:
        to_goal = progress.goal is not None and ctx.problem.goal_q is None
        return (" (from the cold-start fallback: minimum-jerk path to the "
                + ("collision-aware IK goal)" if to_goal else "proposal's end)"))


class TargetPush(Fallback):
    """Safe but off a target not provably occupied: the ℓ1 target penalty was not exact — staying near the
    proposal, or the QP's extra clearance (``plan_margin_extra_m``) beyond the certified margin, outweighed
    the last millimetres. Continue from the best plan with the target slack weighted ``target_push`` times;
    kept only if certified, or safe and closer to certified (its merit is not comparable)."""

    name: ClassVar[str] = "target_push"

    def applies(self, config: RefineConfig, ctx: ScpContext, progress: Progress) -> bool:
        best = progress.best.certificate
        return bool(config.target_push > 1.0 and ctx.problem.mode == "pose" and not best.certified and best.safe
                    and progress.failure is None and not ctx.problem.blocked)

    def attempt(self, refiner: Refiner, ctx: ScpContext, progress: Progress) -> tuple[Candidate, ...]:
        cfg, p, st, best = refiner.config, ctx.problem, ctx.structure, progress.best
        q_scaled = ctx.consts["q"].copy()
        q_scaled[st.nx + st.ns:] *= cfg.target_push
        pushed = replace(ctx, consts=dict(ctx.consts, q=q_scaled), target_scale=float(cfg.target_push))
        ev = refiner._evaluate(best.q, p.obstacles, p.n_fixed, p.until, t_end=p.t_end)
        if ev is None:
            progress.trace.out_of_time = True
            return ()
        outcome = run_scp(refiner, pushed, Start(best.q, ev, best.certificate))
        progress.trace.absorb(outcome.trace, self.name)
        return (outcome.best,)

    def noted(self, note: str, config: RefineConfig, ctx: ScpContext, progress: Progress) -> str:
        return note + f" (then pushed to the target: target slack weight x{config.target_push:g})"


class IkGoalReplan(Fallback):
    """The pose target was missed: look for a configuration at the target that is clear of the last step's
    obstacles (maybe on another IK branch than the proposal's) and plan to it as a joint goal — a nested
    refinement under the same budget — from the proposal bent towards it, then from the minimum-jerk path
    to it (the second only when the first is not certified). Kept by the certificate rank (the goal is
    this call's own, so its check is dropped: :func:`~hybrid_planner.refinement.state.without_goal`)."""

    name: ClassVar[str] = "ik_goal"

    def applies(self, config: RefineConfig, ctx: ScpContext, progress: Progress) -> bool:
        p, best = ctx.problem, progress.best.certificate
        return bool(p.target_pose is not None and p.goal_q is None and config.terminal_ik and not best.certified
                    and best.target_reached is False and progress.failure is None and p.obstacles.shape[1] > 0
                    and p.n_fixed < p.T - 1 and not p.blocked)

    def attempt(self, refiner: Refiner, ctx: ScpContext, progress: Progress) -> tuple[Candidate, ...]:
        p = ctx.problem
        if progress.ik_clear is None:  # not searched at the start (or cut short there)
            assert p.target_pose is not None  # applies(): a pose target
            goal, complete = terminal_goal(refiner, progress.best.q[-1], p.target_pose, p.obstacles[-1], p.t_end)
            progress.goal, progress.ik_clear = goal, ik_verdict(goal, complete)
        goal = progress.goal
        if goal is None:
            return ()
        out = []
        for x_try in (bend(refiner.robot.limits, p.x0, goal, p.n_fixed), _min_jerk_path(p.q_executed, goal, p.T)):
            if not progress.in_budget(p):
                progress.trace.out_of_time = True
                break
            sub = refiner._refine(x_try, p.obstacles, p.q_executed, p.target_pose, goal, p.t_start, p.t_end, p.until)
            progress.trace.absorb(_trace_of(sub), self.name)
            cert = without_goal(sub.certificate)  # the IK goal is this call's own, not the caller's
            out.append(Candidate(sub.q, cert, np.inf))
            if cert.certified:
                break
        return tuple(out)

    def noted(self, note: str, config: RefineConfig, ctx: ScpContext, progress: Progress) -> str:
        return note + " (then planned to a collision-aware IK goal for the target, held as a joint goal)"


#: the start repair, run before the main SCP run
START_REPAIR = TerminalIkBend()
#: the fallbacks, in the order they are tried
FALLBACKS: tuple[Fallback, ...] = (ColdStart(), TargetPush(), IkGoalReplan())

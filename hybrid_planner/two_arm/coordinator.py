"""The coordinator: both arms planned by the library's :class:`~hybrid_planner.planner.Planner`, each
against the other arm's **committed plan** — no forecast, no guessing.

Each arm keeps a timeline (:class:`ArmTimeline`): its measured joints up to now and, after now, the
commands it has committed to (the rows of its last plan, blended where the executor's rule blends;
after its phase, or while it waits, a hold at its last command). When an arm plans, its
:class:`~hybrid_planner.observation.Observation` carries the other arm's timeline over its own phase
as ``other_plan`` (``Planner(forecast="committed")``): the other arm *will* move so, because it has
committed to it, and it replans only against whatever this arm commits now.

**Priority** (:func:`priority_order`): the arm with fewer completed tasks first; ties to arm 0. It
changes only when a task completes, so it does not flip between replans of one phase.

**A replan round** (:meth:`TwoArmPlanner.plan_pair`; arms replan every 8 steps of their phase, both in
the same round when their phases are in step): the due arms plan in priority order, each against the
other's commitment at that moment (the lower-priority arm sees the plan just committed). Every plan
of the round is then **re-certified against the other arm's final commitment** (solver-free, no
deadline: :attr:`ArmPlan.certificate`, the certificate each result keeps). The conflict rule,
deterministic: when the last plan is not safe against the other's commitment, the other arm yields
this round and replans out of turn against it. A plan that is still not safe is replaced by the first
safe of: the arm's previous commitment (the one the other arm planned against), a braking stop
(``ArmPlan.status`` ``kept_previous`` / ``braking``). Planners certify the whole phase
(``TwoArmConfig.horizon_steps=None``): with the single-arm 8-step horizon two arms moving towards each
other were clear for 0.8 s and past saving after it.

**Yielding** (the lower-priority arm yields): it waits on a verified hold or stop — the planner's
``fallback_stop``, or a phase that waits for its turn — or, when the higher-priority arm stays
blocked (:meth:`TwoArmPlanner.retreat_needed`: ``patience`` consecutive uncertified plans, or a failed
phase attempt, while the other arm is idle or has lower priority), it **detours**: it retreats to
its home pose and waits there until the arm it yielded to has completed its current task.

Modes (:data:`MODES`): ``"coordinated"`` (the above), ``"independent"`` (each arm plans with the best
forecast of the other — ``Planner(forecast="auto")`` without a committed plan: the motion library of
recorded Panda motions, else the bounded forecast — and no conflict rule), ``"sequential"`` (one arm
moves while the other holds: its hold is its committed plan; the runner admits one active arm at a time).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validate import check_choice, check_int_in, check_range, check_seconds
from ..errors import InputError
from ..robot.limits import N_JOINTS, STEPS_PER_PHASE

if TYPE_CHECKING:
    from ..observation import Observation
    from ..planner import Planner, PlanResult
    from ..policy_api import Proposal
    from ..refinement.certificate import Certificate
    from ..robot.model import RobotModel
    from ..robot.spheres import SphereModel

__all__ = ["MODES", "TwoArmConfig", "ArmTimeline", "PhaseRequest", "ArmPlan", "PairResult", "TwoArmPlanner",
           "priority_order", "plan_pair", "ContinuationPolicy"]

#: How the two arms are planned (see the module docstring).
MODES = ("coordinated", "independent", "sequential")


@dataclass(frozen=True)
class TwoArmConfig:
    """Settings of the two-arm coordinator and its closed loop (validated; ``dataclasses.replace``).

    Attributes:
        mode: one of :data:`MODES`.
        deadline_s: each plan call's deadline (s, or None: none — results then do not depend on the machine).
        round_budget_s: s for all plan calls of one replan round (both arms, a conflict replan included);
            each call gets ``min(deadline_s, what is left)``, at least ``min_call_s``. None: no round budget.
        min_call_s: the least deadline one call gets within a round (s).
        replan_every: steps of a phase between an arm's replans (8, as the executor).
        patience: consecutive uncertified plans of the higher-priority arm after which the blocking arm retreats.
        max_attempts: phase attempts per task before it counts as failed (an attempt that ends with the
            target missed is retried from where the arm stands).
        tracking_margin_m: m added to the other arm's planned radii (its controller's lag).
        done_pos_m, done_ang_rad: a phase completes its task when it ends this close to the target.
        max_steps: the episode's step cap (a deadlock guard: an episode that reaches it did not finish).
        wait_check_every: steps between two checks of a waiting arm whether it may start.
        blend: blend the first two steps after a replan that is not within the limits (the executor's rule).
        horizon_steps: each planner's receding horizon (steps; None: the whole phase and the terminal hold),
            as :class:`~hybrid_planner.planner.Planner`'s. Default None: two arms moving towards each other
            can be clear for the next 8 steps and past saving after them; certified over the whole phase,
            every pair of commitments stays clear until both hold, and keeping the previous commitment is
            always a safe fallback.
        deadlock_rule: apply the retreat rule (:meth:`TwoArmPlanner.retreat_needed`); False is the ablation.
        limit_snap_rad: measured joints at most this far past a position limit (rad, 0..1e-3) are put on
            the limit before they reach a planner — PyBullet's joint stop lets a joint driven to its limit
            overshoot by a hair — and counted, once per observation that contains them
            (``TwoArmPlanner.limit_snaps``, ``TwoArmRecord.limit_snaps``);
            further past it the observation is refused with a typed error.
    """

    mode: str = "coordinated"
    deadline_s: float | None = 0.09
    round_budget_s: float | None = 0.18
    min_call_s: float = 0.03
    replan_every: int = 8
    patience: int = 3
    max_attempts: int = 3
    tracking_margin_m: float = 0.002
    done_pos_m: float = 0.01
    done_ang_rad: float = 0.0873
    max_steps: int = 1000
    wait_check_every: int = 1
    blend: bool = True
    horizon_steps: int | None = None
    deadlock_rule: bool = True
    limit_snap_rad: float = 1e-4

    def __post_init__(self) -> None:
        check_choice("mode", self.mode, MODES)
        check_range("limit_snap_rad", self.limit_snap_rad, 0.0, 1e-3)
        if self.deadline_s is not None:
            check_seconds("deadline_s", self.deadline_s, 0.0, 10.0, lo_open=True, note=" or None")
        if self.round_budget_s is not None:
            check_seconds("round_budget_s", self.round_budget_s, 0.0, 30.0, lo_open=True, note=" or None")
        check_seconds("min_call_s", self.min_call_s, 0.0, 10.0, lo_open=True)
        check_int_in("replan_every", self.replan_every, 1, STEPS_PER_PHASE - 1)
        check_int_in("patience", self.patience, 1, 100)
        check_int_in("max_attempts", self.max_attempts, 1, 20)
        check_range("tracking_margin_m", self.tracking_margin_m, 0.0, 0.1)
        check_range("done_pos_m", self.done_pos_m, 0.0, 1.0, lo_open=True)
        check_range("done_ang_rad", self.done_ang_rad, 0.0, np.pi, lo_open=True)
        check_int_in("max_steps", self.max_steps, STEPS_PER_PHASE, 100_000)
        check_int_in("wait_check_every", self.wait_check_every, 1, STEPS_PER_PHASE)
        for name in ("blend", "deadlock_rule"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InputError(name, f"expected True or False, got {getattr(self, name)!r}")
        if self.horizon_steps is not None:
            check_int_in("horizon_steps", self.horizon_steps, 1, STEPS_PER_PHASE - 1, " or None (the whole phase)")


def _seed_arc_growth(spheres: np.ndarray, joints: np.ndarray, robot: RobotModel, sphere_model: SphereModel) -> None:
    """Give the committed forecast the other arm's joints, which the coordinator knows, instead of
    letting it recover them from the spheres row by row (about 5 ms a row: most of a plan call).

    The committed forecast grows the other arm's radii by its arcs' deviation from the chords between
    steps (:mod:`hybrid_planner.arcs`), from joints it recovers from the spheres and caches per sphere
    array (``hybrid_planner.forecast._ARC_CACHE``). This puts the same result — computed by the same
    functions (:func:`~hybrid_planner.arcs.chord_deviation`, :func:`~hybrid_planner.arcs.grow_radii`)
    from the exact joints — under the same key, so the certificate's assumption is unchanged."""
    import hashlib

    from .. import forecast as fc
    from ..arcs import chord_deviation, grow_radii

    known = np.ascontiguousarray(np.asarray(spheres, dtype=float))
    key = hashlib.sha1(known.tobytes()).hexdigest() + str(known.shape)
    if key in fc._ARC_CACHE or known.shape[0] < 2:
        return
    dev = chord_deviation(joints, robot=robot, sphere_model=sphere_model)
    growth = grow_radii(known, dev)[..., 3] - known[..., 3]
    growth.setflags(write=False)
    if len(fc._ARC_CACHE) > 64:
        fc._ARC_CACHE.clear()
    fc._ARC_CACHE[key] = (growth, f"it moves joint-linearly between steps (its joints recovered from the spheres); "
                                  f"radii grown by the arcs' deviation from the chords, up to {growth.max() * 1e3:.1f} mm")


class ContinuationPolicy:
    """The proposal source of the coordinator's planners: the arm's committed plan for the rest of the
    phase first (already smooth from where the arm is, and certified against the other arm's earlier
    commitment, so a replan often needs no refinement at all), then the library's
    :class:`~hybrid_planner.planner.LinearInterpolationPolicy` (IK goal + minimum-jerk path). At a
    phase's first plan there is no commitment yet: the linear proposal alone.
    A :class:`~hybrid_planner.policy_api.Policy` (``uses_torch`` False)."""

    name = "continuation+linear"
    space = "joint"
    uses_torch = False

    def __init__(self) -> None:
        from ..planner import LinearInterpolationPolicy

        self.linear = LinearInterpolationPolicy()
        self.continuation: np.ndarray | None = None  # (34, 7) rad, set by the coordinator before a call

    def sample(self, history: np.ndarray, n: int = 1, generator: Any = None) -> Proposal:
        from ..policy_api import Proposal

        lin = self.linear.sample(history, 1, generator)
        if self.continuation is None:
            return lin
        q = np.concatenate([self.continuation[None], np.asarray(lin.joints)])
        return Proposal(q, sample_time_s=lin.sample_time_s, ik_time_s=lin.ik_time_s, extras=lin.extras)


def priority_order(completed: Sequence[int]) -> tuple[int, int]:
    """The two arms, higher priority first: fewer completed tasks first, ties to arm 0."""
    c = tuple(int(v) for v in completed)
    if len(c) != 2:
        raise InputError("completed", f"expected two counts (arm 0, arm 1), got {completed!r}")
    first, second = sorted((0, 1), key=lambda a: (c[a], a))
    return first, second


class ArmTimeline:
    """One arm's joints by global step: measured up to now, committed after now (each in its own base frame).

    Args:
        start_q: (7,) rad, the measured joints at step 0.
    """

    def __init__(self, start_q: np.ndarray):
        q = np.asarray(start_q, dtype=float).reshape(N_JOINTS)
        self.measured = [q.copy()]
        self.velocity = [np.zeros(N_JOINTS)]
        self.plan_start = 1  # global step of plan row 0
        self.plan = q[None].copy()  # (n, 7) committed commands from plan_start on; after: the last row held

    @property
    def now(self) -> int:
        return len(self.measured) - 1

    def record(self, q: np.ndarray, qd: np.ndarray) -> None:
        """The measured joints and velocities after the next step."""
        self.measured.append(np.asarray(q, float).copy())
        self.velocity.append(np.asarray(qd, float).copy())

    def measured_rows(self, g0: int, g1: int) -> np.ndarray:
        """(g1 - g0 + 1, 7) measured rows ``g0..g1`` (steps before 0: row 0)."""
        idx = np.clip(np.arange(g0, g1 + 1), 0, self.now)
        return np.array([self.measured[i] for i in idx]).reshape(-1, N_JOINTS)

    def committed(self, g: int) -> np.ndarray:
        """(7,) the command committed for step ``g`` (> now), the last one held after the plan."""
        k = int(np.clip(g - self.plan_start, 0, len(self.plan) - 1))
        return self.plan[k].copy()

    def rows(self, g0: int, n: int) -> np.ndarray:
        """(n, 7) the arm over steps ``g0 .. g0 + n - 1``: measured up to now, committed after."""
        return np.array([self.measured[max(g, 0)] if g <= self.now else self.committed(g)
                         for g in range(g0, g0 + n)])

    def commit(self, g_from: int, q_rows: np.ndarray) -> None:
        """Commit to ``q_rows (n, 7)`` for steps ``g_from ..`` (replacing what came after)."""
        self.plan_start = int(g_from)
        self.plan = np.asarray(q_rows, float).reshape(-1, N_JOINTS).copy()

    def hold(self) -> None:
        """Commit to holding the last command from the next step on."""
        g = self.now + 1
        self.commit(g, self.committed(g)[None])


@dataclass(frozen=True)
class PhaseRequest:
    """An arm in a phase, as the coordinator needs it.

    Attributes:
        phase_start: global step of the phase's row 0.
        target: (7,) pose in the arm's base frame.
        due: it replans in this round (its phase step is a replan step).
    """

    phase_start: int
    target: np.ndarray
    due: bool = True


@dataclass(eq=False)
class ArmPlan:
    """One arm's plan in a round.

    Attributes:
        arm: 0 or 1.
        step: global step it planned at.  t: its phase step.
        result: the :class:`~hybrid_planner.planner.PlanResult` (its certificate against what it saw).
        certificate: re-certified against the other arm's committed plan at the end of the round
            (the other's actual plan), with the planner's assumption.
        wall_ms: the plan call's wall time (observation included).
        out_of_turn: planned because of the conflict rule, not its replan schedule.
        blended: its first commands were blended with the previous plan.
    """

    arm: int
    step: int
    t: int
    result: PlanResult
    certificate: Certificate | None
    wall_ms: float
    out_of_turn: bool = False
    blended: bool = False
    fallback: str = ""
    previous: np.ndarray | None = None

    @property
    def status(self) -> str:
        """The planner's status, or ``kept_previous`` / ``braking`` when the coordinator's fallback replaced it."""
        return self.fallback or self.result.status

    @property
    def certified(self) -> bool:
        return bool(self.certificate is not None and self.certificate.certified)

    @property
    def safe(self) -> bool:
        """Collision-free (against the other's actual plan) and within the limits."""
        return bool(self.certificate is not None and self.certificate.safe)


@dataclass(eq=False)
class PairResult:
    """A replan round: the plans made (in order), the priority, whether the conflict rule acted, its wall time."""

    step: int
    priority: tuple[int, int]
    plans: list[ArmPlan] = field(default_factory=list)
    conflict: bool = False
    wall_ms: float = 0.0

    def latest(self, arm: int) -> ArmPlan | None:
        out = [p for p in self.plans if p.arm == arm]
        return out[-1] if out else None


class TwoArmPlanner:
    """Plans both arms (see the module docstring).

    Args:
        config: a :class:`TwoArmConfig`.
        base_distance_m: m, arm 1's base stands at ``(base_distance_m, 0, 0)`` turned by 180 degrees.
        start_q: (2, 7) rad, both arms at step 0 (default both at HOME_Q).
        planners: two :class:`~hybrid_planner.planner.Planner` (default: built for the mode, sharing the
            library's robot model and sphere model).
    """

    def __init__(self, config: TwoArmConfig | None = None, *, base_distance_m: float = 1.0,
                 start_q: np.ndarray | None = None, planners: Sequence[Planner] | None = None):
        from ..planner import Planner
        from ..robot import HOME_Q, load_panda
        from ..robot.spheres import load_sphere_model

        self.config = TwoArmConfig() if config is None else config
        #: measured joint entries put back on a position limit (``TwoArmConfig.limit_snap_rad``) so far
        self.limit_snaps = 0
        if not isinstance(self.config, TwoArmConfig):
            raise InputError("config", f"expected a TwoArmConfig, got {type(self.config).__name__}")
        self.base_distance_m = check_range("base_distance_m", base_distance_m, 0.0, 5.0)
        self.robot = load_panda()
        self.spheres = load_sphere_model("panda")
        if planners is None:
            cfg = self.config
            kw: dict[str, Any]
            if cfg.mode == "independent":
                kw = {"forecast": "auto"}
            else:
                kw = {"forecast": "committed", "forecast_kwargs": {"tracking_margin_m": cfg.tracking_margin_m}}
            planners = [Planner(ContinuationPolicy(), deadline_s=cfg.deadline_s, horizon_steps=cfg.horizon_steps,
                                robot=self.robot, spheres=self.spheres, **kw)
                        for _ in range(2)]
        if len(planners) != 2 or not all(isinstance(p, Planner) for p in planners):
            raise InputError("planners", "expected two hybrid_planner.planner.Planner objects")
        self.planners = list(planners)
        q0 = np.repeat(np.asarray(HOME_Q, float)[None], 2, axis=0) if start_q is None else np.asarray(start_q, float)
        self.timelines = [ArmTimeline(q0[0]), ArmTimeline(q0[1])]
        self.stuck = [0, 0]

    @property
    def uses_committed(self) -> bool:
        return self.config.mode != "independent"

    def warmup(self) -> dict:
        """Pay each planner's cold start now (numba kernels, the first plan): seconds per arm."""
        return {f"arm{a}": p.warmup()["total_s"] for a, p in enumerate(self.planners)}

    # ------------------------------------------------------------------ timelines
    def record(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Both arms measured after a step: ``q``, ``qd`` (2, 7)."""
        for a in range(2):
            self.timelines[a].record(q[a], qd[a])

    def command(self, arm: int) -> np.ndarray:
        """(7,) ``arm``'s committed command for the next step."""
        tl = self.timelines[arm]
        return tl.committed(tl.now + 1)

    def hold(self, arm: int) -> None:
        """``arm`` waits: it commits to holding its last command."""
        self.timelines[arm].hold()

    # ------------------------------------------------------------------ observations
    def _snap(self, q: np.ndarray) -> np.ndarray:
        lim = self.robot.limits
        tol = self.config.limit_snap_rad
        out = q.copy()
        lo = (out < lim.q_min) & (out >= lim.q_min - tol)
        hi = (out > lim.q_max) & (out <= lim.q_max + tol)
        self.limit_snaps += int(lo.sum() + hi.sum())
        out[lo] = np.broadcast_to(lim.q_min, out.shape)[lo]
        out[hi] = np.broadcast_to(lim.q_max, out.shape)[hi]
        return out

    def observation(self, arm: int, req: PhaseRequest, *, committed: bool | None = None) -> Observation:
        """The :class:`~hybrid_planner.observation.Observation` of ``arm`` now (its phase from ``req``);
        with the other arm's committed plan as ``other_plan`` unless ``committed`` is False."""
        from ..observation import Observation

        tl, ot = self.timelines[arm], self.timelines[1 - arm]
        g, s = tl.now, req.phase_start
        committed = self.uses_committed if committed is None else committed
        k = min(8, s)
        hist = dict(q_history=self._snap(tl.measured_rows(s - k, s - 1)) if k else np.zeros((0, N_JOINTS)),
                    other_history=self._snap(ot.measured_rows(s - k, s - 1)) if k else np.zeros((0, N_JOINTS)))
        plan = self._snap(ot.rows(s, STEPS_PER_PHASE + 1)) if committed else None
        obs = Observation.from_state(self._snap(tl.measured_rows(s, g)), req.target, self._snap(ot.measured_rows(s, g)),
                                     placement="rotate_180", x_offset=self.base_distance_m, other_plan_q=plan,
                                     velocity=tl.velocity[g], robot=self.robot, spheres=self.spheres, **hist)
        if plan is not None:
            assert obs.other_plan is not None  # from_state places other_plan_q
            _seed_arc_growth(obs.other_plan, plan, self.robot, self.spheres)
        return obs

    # ------------------------------------------------------------------ planning
    def _plan_arm(self, arm: int, req: PhaseRequest, round_end: float | None, out_of_turn: bool = False) -> ArmPlan:
        planner = self.planners[arm]
        cfg = self.config
        if cfg.deadline_s is not None:
            left = cfg.deadline_s if round_end is None else round_end - time.perf_counter()
            planner.deadline_s = float(min(cfg.deadline_s, max(cfg.min_call_s, left)))
        t0 = time.perf_counter()
        obs = self.observation(arm, req)
        pol = getattr(planner, "policy", None)
        if isinstance(pol, ContinuationPolicy):
            tl = self.timelines[arm]
            pol.continuation = (None if obs.t == 0 else
                                np.vstack([obs.joints, tl.rows(tl.now + 1, STEPS_PER_PHASE - obs.t - 1)]))
            if pol.continuation is not None:
                lim = self.robot.limits
                pol.continuation = np.clip(pol.continuation, lim.q_min, lim.q_max)
        tl = self.timelines[arm]
        previous = tl.rows(tl.now + 1, STEPS_PER_PHASE - obs.t - 1)
        res = planner.plan(obs)
        wall = (time.perf_counter() - t0) * 1e3
        blended = self._publish(arm, req, res)
        out = ArmPlan(arm, tl.now, obs.t, res, res.certificate, wall, out_of_turn, blended)
        out.previous = previous
        return out

    def _publish(self, arm: int, req: PhaseRequest, res: PlanResult) -> bool:
        """Commit ``arm`` to ``res.q``'s rows after now (the first two blended with the previous
        commitment when the plan is not within the limits from the measured state, as the executor
        does); returns whether it blended."""
        tl = self.timelines[arm]
        g, s = tl.now, req.phase_start
        t = g - s
        rows = np.array(res.q[t + 1:], dtype=float)
        within = bool(res.certificate is not None and res.certificate.within_limits)
        blended = False
        if self.config.blend and not within and t > 0:
            for k, w in enumerate((1.0 / 3.0, 2.0 / 3.0)[:len(rows)]):
                rows[k] = w * rows[k] + (1.0 - w) * tl.committed(g + 1 + k)
            blended = True
        tl.commit(g + 1, rows)
        return blended

    def certify_rows(self, arm: int, req: PhaseRequest, rows: np.ndarray) -> Certificate:
        """The certificate of ``arm`` executing ``rows`` (its commands after now, to the phase's end)
        against the other arm's committed plan now, as its planner would certify it (history rows,
        terminal hold, receding horizon, the committed forecast's arcs), with the planner's assumption."""
        planner = self.planners[arm]
        obs = self.observation(arm, req)
        hist = planner._history(obs)
        h = hist.shape[0]
        obstacles, f, fname = planner._obstacles(obs)
        obst_x = planner._with_history_rows(obstacles, h)
        q = np.vstack([obs.joints, np.asarray(rows, float).reshape(-1, N_JOINTS)])
        q_x = np.vstack([hist, q]) if h else q
        until = planner._until(obs.t)
        until = None if until is None else h + until
        cert = planner.refiner.certify(q_x, obst_x, n_fixed=h + obs.t + 1, target_pose=obs.target,
                                       collision_horizon=until)
        return replace(cert, assumption=planner._assumption(f, fname, obs.t))

    def recertify(self, plan: ArmPlan, req: PhaseRequest) -> None:
        """``plan.certificate`` := ``plan``'s committed rows certified against the other arm's committed plan now."""
        if not self.uses_committed or plan.result.certificate is None:
            return
        tl = self.timelines[plan.arm]
        t = tl.now - req.phase_start
        plan.certificate = self.certify_rows(plan.arm, req, tl.rows(tl.now + 1, STEPS_PER_PHASE - t - 1))

    def _fallback(self, plan: ArmPlan, req: PhaseRequest) -> None:
        """A plan that is not safe against the other's commitment is replaced by the first safe of: the
        previous commitment (the other arm planned against it), a braking stop from the measured motion."""
        from ..refinement.stopping import braking_proposal

        if plan.safe or not self.uses_committed:
            return
        tl = self.timelines[plan.arm]
        t = tl.now - req.phase_start
        cands = []
        if plan.previous is not None and plan.previous.shape[0] == STEPS_PER_PHASE - t - 1:
            cands.append(("kept_previous", plan.previous))
        cfg = self.planners[plan.arm].refiner.config
        executed = tl.measured_rows(max(req.phase_start, tl.now - 2), tl.now)
        stop = braking_proposal(executed, executed.shape[0] + STEPS_PER_PHASE - t - 1, cfg.limits, cfg.dt)
        cands.append(("braking", stop[executed.shape[0]:]))
        certs = []
        for name, rows in cands:
            cert = self.certify_rows(plan.arm, req, rows)
            if cert.safe:
                tl.commit(tl.now + 1, rows)
                plan.certificate, plan.fallback = cert, name
                return
            certs.append((name, rows, cert))
        # the previous commitment is what the other arm planned against: when it is still clear of the
        # other's commitment (within the margin only, by the asymmetric arc growth) and within the limits, keep it
        for name, rows, cert in certs:
            if name == "kept_previous" and cert.within_limits and cert.min_clearance_m > 0.0 \
                    and cert.path_clearance_lb_m > 0.0:
                tl.commit(tl.now + 1, rows)
                plan.certificate, plan.fallback = cert, name
                return
    def _recertify_latest(self, out: PairResult, requests: Mapping[int, PhaseRequest]) -> None:
        """Every arm's latest plan of the round certified against the other's commitment now (solver-free,
        no deadline: the certificate each result keeps)."""
        if not self.uses_committed:
            return
        for _ in range(2):  # a fallback changes a commitment: the other arm's plan is certified again
            changed = False
            for a in sorted({p.arm for p in out.plans}):
                p = out.latest(a)
                assert p is not None  # a is the arm of one of the plans
                self.recertify(p, requests[a])
                before = p.fallback
                self._fallback(p, requests[a])
                changed = changed or p.fallback != before
            if not changed:
                break

    def plan_pair(self, requests: Mapping[int, PhaseRequest]) -> PairResult:
        """One replan round.

        Args:
            requests: ``{arm: PhaseRequest}`` for every arm in a phase now (``due`` False: it plans only
                out of turn, under the conflict rule). Arms not listed are waiting (holding).

        Returns:
            the :class:`PairResult`; every plan made is already committed.
        """
        for a, r in requests.items():
            if a not in (0, 1) or not isinstance(r, PhaseRequest):
                raise InputError("requests", f"expected {{0 or 1: PhaseRequest}}, got {a!r}: {type(r).__name__}")
        t0 = time.perf_counter()
        cfg = self.config
        round_end = None if cfg.round_budget_s is None else t0 + cfg.round_budget_s
        completed = getattr(self, "_completed", (0, 0))
        order = priority_order(completed)
        out = PairResult(self.timelines[0].now, order)
        due = [a for a in order if a in requests and requests[a].due]
        for a in due:
            out.plans.append(self._plan_arm(a, requests[a], round_end))
        self._recertify_latest(out, requests)
        if cfg.mode == "coordinated" and due:
            last = out.plans[-1]
            other = 1 - last.arm
            if not last.safe and other in requests:
                # conflict: the other arm yields this round, replanning against the new commitment
                out.conflict = True
                out.plans.append(self._plan_arm(other, requests[other], round_end, out_of_turn=True))
                self._recertify_latest(out, requests)
        for a in {p.arm for p in out.plans}:
            p = out.latest(a)
            assert p is not None  # a is the arm of one of the plans
            self.stuck[a] = 0 if p.certified else self.stuck[a] + 1
        out.wall_ms = (time.perf_counter() - t0) * 1e3
        return out

    def set_completed(self, completed: Sequence[int]) -> None:
        """The tasks each arm has completed (the priority rule reads them)."""
        self._completed = tuple(int(v) for v in completed)

    def retreat_needed(self, active: Sequence[bool], idle_at_home: Sequence[bool],
                       phase_failed: Sequence[bool] = (False, False)) -> int | None:
        """The arm that must yield by detour (retreat home), or None.

        Args:
            active: per arm, whether it is in a task phase (not waiting, done or retreating).
            idle_at_home: per arm, whether it already stands at its home pose (a retreat would not help).
            phase_failed: per arm, whether its last phase attempt ended with its target missed.

        The rule: for the arms in priority order, an active arm that is blocked — ``patience``
        consecutive uncertified plans, or a failed phase attempt — makes the other arm retreat when
        that one is not at home and is idle or of lower priority.
        """
        if not self.config.deadlock_rule:
            return None
        order = priority_order(getattr(self, "_completed", (0, 0)))
        for rank, a in enumerate(order):
            b = 1 - a
            blocked = self.stuck[a] >= self.config.patience or bool(phase_failed[a])
            if blocked and active[a] and not idle_at_home[b] and (not active[b] or rank == 0):
                self.stuck[a] = 0
                return b
        return None


def plan_pair(targets: np.ndarray, *, start_q: np.ndarray | None = None, completed: Sequence[int] = (0, 0),
              base_distance_m: float = 1.0, config: TwoArmConfig | None = None,
              planner: TwoArmPlanner | None = None) -> PairResult:
    """Plan both arms once, from rest at ``start_q`` (2, 7) (default both at HOME_Q), towards
    ``targets`` (2, 7) — poses in each arm's own base frame — under the priority of ``completed``
    (tasks each arm has completed). A one-round :meth:`TwoArmPlanner.plan_pair`; pass ``planner`` to
    reuse one (its timelines must still be at step 0)."""
    from .._validate import as_array
    from ..robot.pose import validate_pose

    T = as_array("targets", targets, (2, 7))
    tp = [validate_pose(f"targets[{a}]", T[a]) for a in range(2)]
    if planner is None:
        planner = TwoArmPlanner(config, base_distance_m=base_distance_m, start_q=start_q)
    elif planner.timelines[0].now or planner.timelines[1].now:
        raise InputError("planner", "plan_pair plans from step 0; this TwoArmPlanner has run already")
    planner.set_completed(completed)
    return planner.plan_pair({a: PhaseRequest(0, tp[a]) for a in range(2)})

"""The closed loop: both Pandas driven in PyBullet, each replanning every 8 steps of its phase.

Time runs in global steps of ``dt`` (0.1 s). Each arm works through its task list one phase (34
rows, as the library's) at a time: row 0 is where it stands when the phase starts, it plans at phase
steps 0, 8, 16, 24 and 32 (the coordinator plans the arms that are due in the same step together,
:meth:`~hybrid_planner.two_arm.coordinator.TwoArmPlanner.plan_pair`), and after row 33 it holds its
last command for one step (the handover, as the executor's). A phase that ends within
``done_pos_m`` / ``done_ang_rad`` of its target completes the task; otherwise the task is tried again
from where the arm stands, up to ``max_attempts`` phases. An arm whose next task waits for a task
of the other arm (``ArmTask.after``), for its turn (the ``sequential`` mode) or for the arm it
yielded to (after a retreat) holds still: its hold is its committed plan.

Each step records both arms' measured joints, velocities, commands, and their joints after every
physics substep (for the substep collision checks of :mod:`hybrid_planner.two_arm.metrics`), and
what each arm was doing (:data:`ACTIVITIES`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError
from ..robot.limits import N_JOINTS, STEPS_PER_PHASE
from .coordinator import PhaseRequest, TwoArmConfig, TwoArmPlanner
from .tasks import TwoArmTasks, validate_tasks

if TYPE_CHECKING:
    from ..evaluation.config import EvalConfig
    from .metrics import TwoArmMetrics

__all__ = ["run_episode", "TwoArmRecord", "PhaseLog", "ACTIVITIES"]

#: What an arm does in a step: ``task`` (a task phase), ``stop`` (a task phase executing a verified
#: stop: yielding), ``retreat`` (the detour home), ``hold`` (the step between two phases), ``wait``
#: (waiting to start: a dependency, its turn, or the arm it yielded to), ``done`` (no tasks left).
ACTIVITIES = ("task", "stop", "retreat", "hold", "wait", "done")
#: m, the end effector within this of its home pose counts as home (the deadlock rule's "at home").
HOME_TOL_M = 0.02


@dataclass
class PhaseLog:
    """One phase of one arm: ``kind`` (``task`` / ``retreat``), the task index, its steps, its outcome."""

    arm: int
    kind: str
    task: int
    start: int
    end: int = -1
    pos_err_m: float = float("nan")
    ang_err_rad: float = float("nan")
    outcome: str = ""  # "completed", "missed" (retried or failed), "interrupted" (a retreat), "reached" (retreat)


@dataclass(eq=False)
class TwoArmRecord:
    """An executed two-arm episode.

    Attributes:
        tasks: the :class:`~hybrid_planner.two_arm.tasks.TwoArmTasks`.
        config: the :class:`~hybrid_planner.two_arm.coordinator.TwoArmConfig`.
        q: (G + 1, 2, 7) rad, measured joints at every global step (each arm in its own joints).
        qd: (G + 1, 2, 7) rad/s.  q_cmd: (G + 1, 2, 7) rad, the command of the step ending at each row.
        q_sub: (G + 1, 2, S, 7) rad, measured after every physics substep (row 0: the start, repeated).
        activity: (G + 1, 2) indices into :data:`ACTIVITIES` (row r: what the arm did in the step from r).
        phases: the :class:`PhaseLog` s, in order.
        rounds: one dict per replan round (step, priority, conflict, wall_ms, plans: one dict per plan).
        task_status: per arm, per task: ``done`` / ``failed`` / ``pending``.
        retreats: per arm, how many times it yielded by detour.
        finished: every task of both arms completed.  capped: the step cap ended the episode.
        wall_s: the episode's wall time.
        limit_snaps: measured joint entries put back on a position limit before planning
            (``TwoArmConfig.limit_snap_rad``; once per observation that contains them).
    """

    tasks: TwoArmTasks
    config: TwoArmConfig
    q: np.ndarray
    qd: np.ndarray
    q_cmd: np.ndarray
    q_sub: np.ndarray
    activity: np.ndarray
    phases: list = field(default_factory=list)
    rounds: list = field(default_factory=list)
    task_status: list = field(default_factory=list)
    retreats: list = field(default_factory=list)
    finished: bool = False
    capped: bool = False
    wall_s: float = 0.0
    limit_snaps: int = 0

    @property
    def steps(self) -> int:
        return self.q.shape[0] - 1

    def metrics(self, **kwargs: Any) -> TwoArmMetrics:
        """:func:`hybrid_planner.two_arm.metrics.episode_metrics` of this record."""
        from .metrics import episode_metrics

        return episode_metrics(self, **kwargs)


class _Arm:
    def __init__(self, idx: int, tasks: TwoArmTasks, home_pose: np.ndarray):
        self.idx = idx
        self.tasks = tasks.tasks[idx]
        self.status = ["pending"] * len(self.tasks)
        self.attempts = [0] * len(self.tasks)
        self.home_pose = home_pose
        self.phase: PhaseLog | None = None
        self.target: np.ndarray | None = None
        self.wait_for: tuple | None = None
        self.retreats = 0
        self.ended_now = False
        self.failed_now = False
        self.last_status = ""

    def next_task(self) -> int | None:
        for k, s in enumerate(self.status):
            if s == "pending":
                return k
        return None

    @property
    def completed(self) -> int:
        return sum(s == "done" for s in self.status)

    @property
    def in_task(self) -> bool:
        return self.phase is not None and self.phase.kind == "task"


def _plan_dict(p) -> dict:
    c, own = p.certificate, p.result.certificate
    return {"arm": p.arm, "t": p.t, "status": p.status, "forecast": p.result.forecast, "wall_ms": p.wall_ms,
            "certified_own": bool(p.result.certified), "certified": p.certified, "safe": p.safe,
            "min_clearance_m": None if c is None else float(c.min_clearance_m),
            "min_clearance_own_m": None if own is None else float(own.min_clearance_m),
            "out_of_turn": p.out_of_turn, "blended": p.blended, "out_of_time": bool(p.result.out_of_time)}


def run_episode(tasks: TwoArmTasks, config: TwoArmConfig | None = None, *, eval_config: EvalConfig | None = None,
                planner: TwoArmPlanner | None = None, validate: bool = True,
                progress: Callable[[int], object] | None = None) -> TwoArmRecord:
    """Run one two-arm episode in PyBullet.

    Args:
        tasks: the :class:`~hybrid_planner.two_arm.tasks.TwoArmTasks` (checked by
            :func:`~hybrid_planner.two_arm.tasks.validate_tasks` unless ``validate`` is False).
        config: the :class:`~hybrid_planner.two_arm.coordinator.TwoArmConfig` (mode, deadlines, rule).
        eval_config: the simulation's :class:`~hybrid_planner.evaluation.config.EvalConfig` (gains, substeps).
        planner: a :class:`~hybrid_planner.two_arm.coordinator.TwoArmPlanner` to reuse its planners
            (warm); its timelines are reset here. Its config wins over ``config``.
        progress: called with the global step after each step, or None.
    """
    from ..evaluation.config import EvalConfig
    from .sim import TwoPandaSim

    if not isinstance(tasks, TwoArmTasks):
        raise InputError("tasks", f"expected a TwoArmTasks, got {type(tasks).__name__}")
    if validate:
        validate_tasks(tasks)
    if planner is None:
        coord = TwoArmPlanner(config, base_distance_m=tasks.base_distance_m, start_q=tasks.start_q)
    else:
        if not isinstance(planner, TwoArmPlanner):
            raise InputError("planner", f"expected a TwoArmPlanner, got {type(planner).__name__}")
        coord = TwoArmPlanner(planner.config, base_distance_m=tasks.base_distance_m, start_q=tasks.start_q,
                              planners=planner.planners)
    cfg = coord.config
    ecfg = EvalConfig() if eval_config is None else eval_config
    robot = coord.robot
    start_q = tasks.start_q
    assert start_q is not None  # TwoArmTasks fills it in
    t_wall = time.perf_counter()
    arms = [_Arm(a, tasks, robot.ee_pose(start_q[a])) for a in range(2)]
    T = STEPS_PER_PHASE
    with TwoPandaSim(ecfg, tasks.base_distance_m) as sim:
        q_now = sim.reset(start_q)
        Q, QD, CMD, SUB, ACT = [q_now], [np.zeros((2, N_JOINTS))], [q_now.copy()], \
            [np.repeat(q_now[:, None], ecfg.substeps, axis=1)], []
        coord.timelines[0].measured[0] = q_now[0].copy()
        coord.timelines[1].measured[0] = q_now[1].copy()
        phases, rounds = [], []
        g = 0
        capped = False
        while True:
            # ---- phase ends (row 33 reached)
            for arm in arms:
                arm.ended_now = arm.failed_now = False
                ph = arm.phase
                if ph is not None and g - ph.start == T - 1:
                    pos, ang = _pose_error(robot, Q[g][arm.idx], arm.target)
                    ph.end, ph.pos_err_m, ph.ang_err_rad = g, pos, ang
                    ok = pos <= cfg.done_pos_m and ang <= cfg.done_ang_rad
                    if ph.kind == "task":
                        arm.attempts[ph.task] += 1
                        if ok:
                            arm.status[ph.task], ph.outcome = "done", "completed"
                        else:
                            ph.outcome = "missed"
                            arm.failed_now = True
                            if arm.attempts[ph.task] >= cfg.max_attempts:
                                arm.status[ph.task] = "failed"
                    else:
                        ph.outcome = "reached" if ok else "missed"
                    arm.phase, arm.ended_now = None, True
                    coord.hold(arm.idx)
            _cascade_failures(arms)
            coord.set_completed([a.completed for a in arms])
            # ---- the deadlock rule: the blocking arm yields by detour (retreat home)
            at_home = [arm.phase is None and _at_home(robot, Q[g][arm.idx], arm.home_pose) or
                       (arm.phase is not None and arm.phase.kind == "retreat") for arm in arms]
            r = coord.retreat_needed([a.in_task for a in arms], at_home, [a.failed_now for a in arms])
            if r is not None:
                arm, other = arms[r], arms[1 - r]
                if arm.phase is not None:  # interrupted: this attempt does not count
                    arm.phase.end, arm.phase.outcome = g, "interrupted"
                arm.wait_for = (other.idx, other.phase.task if other.in_task and other.phase is not None
                                else other.next_task())
                arm.retreats += 1
                arm.phase = PhaseLog(r, "retreat", -1, g)
                arm.target = arm.home_pose
                phases.append(arm.phase)
            # ---- phase starts
            for arm in arms:
                if arm.phase is not None or arm.ended_now:
                    continue
                k = arm.next_task()
                if k is None or not _may_start(arms, arm, k, cfg.mode):
                    continue
                arm.wait_for = None
                arm.phase = PhaseLog(arm.idx, "task", k, g)
                arm.target = arm.tasks[k].target
                phases.append(arm.phase)
            if all(a.phase is None and a.next_task() is None for a in arms):
                break
            if g >= cfg.max_steps:
                capped = True
                break
            # ---- plan
            reqs: dict[int, PhaseRequest] = {}
            for a in arms:
                if a.phase is not None:
                    assert a.target is not None  # set with the phase
                    reqs[a.idx] = PhaseRequest(a.phase.start, a.target,
                                               due=(g - a.phase.start) % cfg.replan_every == 0)
            for a in arms:
                if a.phase is None and not a.ended_now:
                    coord.hold(a.idx)
            if any(r_.due for r_ in reqs.values()):
                pr = coord.plan_pair(reqs)
                rounds.append({"step": g, "priority": list(pr.priority), "conflict": pr.conflict, "wall_ms": pr.wall_ms,
                               "plans": [_plan_dict(p) for p in pr.plans]})
                for p in pr.plans:
                    arms[p.arm].last_status = p.status
            act = []
            for a in arms:
                if a.phase is None:
                    act.append("hold" if a.ended_now else ("done" if a.next_task() is None else "wait"))
                elif a.phase.kind == "retreat":
                    act.append("retreat")
                else:
                    act.append("stop" if a.last_status == "fallback_stop" else "task")
            ACT.append([ACTIVITIES.index(x) for x in act])
            # ---- step
            cmd = np.stack([coord.command(0), coord.command(1)])
            q_now = sim.step(cmd)
            qd = sim.joint_velocities()
            coord.record(q_now, qd)
            assert sim.last_substeps is not None  # set by the step
            Q.append(q_now)
            QD.append(qd)
            CMD.append(cmd)
            SUB.append(sim.last_substeps.copy())
            g += 1
            if progress is not None:
                progress(g)
        ACT.append([ACTIVITIES.index("done" if a.next_task() is None else "wait") for a in arms])
    return TwoArmRecord(tasks, cfg, np.array(Q), np.array(QD), np.array(CMD), np.array(SUB), np.array(ACT, dtype=np.int8),
                        phases, rounds, [list(a.status) for a in arms], [a.retreats for a in arms],
                        finished=all(s == "done" for a in arms for s in a.status), capped=capped,
                        wall_s=time.perf_counter() - t_wall, limit_snaps=coord.limit_snaps)


def _pose_error(robot, q, target) -> tuple[float, float]:
    from ..evaluation.metrics import final_pose_errors

    pos, ang = final_pose_errors(np.asarray(q)[None], np.asarray(target)[None], robot)
    return float(pos[0]), float(ang[0])


def _at_home(robot, q, home_pose) -> bool:
    return bool(np.linalg.norm(robot.ee_pose(q, check_limits=False)[:3] - home_pose[:3]) <= HOME_TOL_M)


def _cascade_failures(arms) -> None:
    """A task that waits for a failed task can never start: it fails too."""
    changed = True
    while changed:
        changed = False
        for arm in arms:
            for k, t in enumerate(arm.tasks):
                if arm.status[k] == "pending" and any(arms[a].status[j] == "failed" for a, j in t.after):
                    arm.status[k] = "failed"
                    changed = True


def _may_start(arms, arm, k: int, mode: str) -> bool:
    """Whether ``arm`` may start task ``k`` now: its dependencies done, the arm it yielded to past the
    task it yielded for, and in the ``sequential`` mode the other arm holding and this arm's turn."""
    if any(arms[a].status[j] != "done" for a, j in arm.tasks[k].after):
        return False
    other = arms[1 - arm.idx]
    if arm.wait_for is not None:
        a, j = arm.wait_for
        if j is not None and arms[a].status[j] == "pending":
            return False
    if mode == "sequential":
        if other.phase is not None or other.ended_now:
            return False
        ko = other.next_task()
        if ko is not None and _may_start_deps(arms, other, ko):
            done_me = sum(s != "pending" for s in arm.status)
            done_other = sum(s != "pending" for s in other.status)
            if (done_other, other.idx) < (done_me, arm.idx):
                return False
    return True


def _may_start_deps(arms, arm, k: int) -> bool:
    return all(arms[a].status[j] == "done" for a, j in arm.tasks[k].after)

"""The closed-loop executor: plan, execute 8 steps in PyBullet, re-observe, replan, blend.

Per phase (34 steps, rows 0..33; row 0 is where the arm stands when the phase begins):

1. at step ``t = 0`` the planner sees the observation (rows 0..t of what was executed and seen)
   and returns a whole-phase plan ``q (34, 7)``;
2. the arm is commanded to rows ``t+1 .. t+8`` of the plan, one per trajectory step, each step
   ``substeps`` physics steps (:class:`~hybrid_planner.evaluation.sim.PandaSim`);
3. at ``t = 8`` it re-observes (the measured joints, the ghost as it now stands) and replans;
   likewise at 16, 24 and 32 (that plan runs the last step, 33) — 5 plans per phase, exactly 34 rows.
   With ``EvalConfig(monitor=True)`` (the default) it also asks the planner at each step between (``planner.monitor``,
   :meth:`hybrid_planner.planner.Planner.monitor`) whether the running plan is still clear under a
   forecast made from that step's observation, and replans there at once when it is not (an *early*
   replan, ``PlanCall.early``; it runs up to the next step of the grid). While the running plan is
   safe but not certified (a verified stop, a path short of its target) it also asks ``planner.resume``
   (:meth:`hybrid_planner.planner.Planner.resume`, ``EvalConfig.resume``) for a better plan at each of
   those steps (certified, or safe and ending closer to the target), and switches to one when it comes
   (``PlanCall.resumed``).

**Handover.** Between two phases one step passes, as in the datasets (whose phases share the arm's
configuration but not the ghost's row): the ghost moves to the next phase's row 0 while the arm is
held at its last command for one simulated step (the terminal hold; ``Planner(hold_steps=1)`` keeps
the last configuration clear of the ghost during it). The next phase's row 0 is measured after it.

**Substeps.** Besides the measured joints at the end of each step, every phase records the arm's
measured joints after each of the ``substeps`` physics steps (``PhaseRecord.q_sub``), for the
substep collision check (:mod:`hybrid_planner.evaluation.metrics`).

**Blending** (thesis 4.2.2). After a replan the first ``len(blend_weights)`` commands mix the new
plan with the old one at the same step: ``cmd_s = w_k new_s + (1 - w_k) old_s`` with
``w = (1/3, 2/3)`` — 1/3 new + 2/3 old on the first step, 2/3 new + 1/3 old on the second. The
first plan of a phase has nothing to blend with. ``EvalConfig(blend=False)`` is the ablation.
A new plan that the planner certifies within the limits from the measured state
(``result.certificate.within_limits``) already continues smoothly and is not blended unless
``EvalConfig(blend_smooth=True)`` (the thesis blended every replan).

A **planner** is anything with ``plan(observation) -> result`` where ``result.q`` is (34, 7) rad and
``observation`` an :class:`ExecutorObservation` — a :class:`hybrid_planner.observation.Observation`
(what :meth:`hybrid_planner.planner.Planner.plan` takes), built and validated once per call, plus the
evaluation's ``phase``, ``episode_id`` and ``dt``;
optional attributes of the result that the executor records: ``timings`` (dict of seconds or
milliseconds, see :func:`_timings_ms`), ``proposal`` (34, 7) (the raw proposal before refinement),
``status`` (str), ``certified`` (bool). A planner may define ``begin_phase(episode, phase)``,
called before each phase (the expert reference uses it to pick its recorded trajectory), and
``prepare_next()``, called after each timed plan call — work for the next call done while the arm
runs this plan (:meth:`Planner.prepare_next <hybrid_planner.planner.Planner.prepare_next>`); it returns
its seconds, recorded as the call's ``ahead_ms`` and not counted in ``wall_ms``. A
planner that raises a library error (:class:`~hybrid_planner.errors.HybridPlannerError`) does not
stop the run: the call is recorded with status ``"error"`` and its message, and the arm keeps to
the previous plan (holds still if there is none); so does an observation that fails its validation
(e.g. measured joints further past a position limit than ``EvalConfig.limit_snap_rad``). Other
exceptions propagate.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from .._validate import as_array
from ..errors import HybridPlannerError, InputError, OutOfRangeError, ShapeError
from ..observation import Observation
from ..robot.limits import N_JOINTS
from .config import EvalConfig
from .episodes import EvalEpisode

if TYPE_CHECKING:
    from .sim import PandaSim

__all__ = ["ExecutorObservation", "PlanCall", "MonitorCall", "PhaseRecord", "EpisodeRecord", "Executor", "PlannerLike", "blend_command"]


@dataclass(frozen=True, eq=False, kw_only=True)
class ExecutorObservation(Observation):
    """What the planner sees at step ``t`` of a phase: an :class:`~hybrid_planner.observation.Observation`
    (validated when built; a :class:`~hybrid_planner.planner.Planner` plans with it as it is) plus
    what only the evaluation knows.

    The executor fills in every field of the Observation: ``joints`` (t+1, 7) rad measured (snapped
    onto a position limit within ``EvalConfig.limit_snap_rad``), ``velocity`` (7,) rad/s PyBullet's
    measured joint velocities, ``ee_pose`` the FK of ``joints``, ``ghost_spheres`` (t+1, 61, 4) m the
    ghost as seen, ``ghost_future`` (34 + a, 61, 4) m the ghost over the whole phase and the first
    ``a = EvalConfig.oracle_after_steps`` steps of the next one (the last phase: its last row
    repeated) — for the ``oracle`` forecast only; an honest planner ignores rows after ``t`` —
    ``ghost_before`` (k, 61, 4) m and ``joints_before`` (k, 7) rad, the ghost and the measured joints
    in the last ``k = EvalConfig.ghost_before_steps`` steps of the previous phase (none before the first).

    Attributes (keyword-only, besides the Observation's):
        phase: 0 pick, 1 place, 2 retract.
        episode_id: the episode's id.
        dt: s per step.
    """

    phase: int
    episode_id: int
    dt: float

    def __post_init__(self):
        super().__post_init__()
        if isinstance(self.phase, bool) or not isinstance(self.phase, (int, np.integer)) or not 0 <= self.phase <= 2:
            raise OutOfRangeError("phase", f"expected 0 (pick), 1 (place) or 2 (retract), got {self.phase!r}")
        if isinstance(self.episode_id, bool) or not isinstance(self.episode_id, (int, np.integer)):
            raise OutOfRangeError("episode_id", f"expected an integer, got {self.episode_id!r}")
        if isinstance(self.dt, bool) or not isinstance(self.dt, (int, float, np.floating)) or not 0 < self.dt < np.inf:
            raise OutOfRangeError("dt", f"expected seconds > 0, got {self.dt!r}")
        object.__setattr__(self, "phase", int(self.phase))
        object.__setattr__(self, "episode_id", int(self.episode_id))
        object.__setattr__(self, "dt", float(self.dt))


class PlannerLike(Protocol):
    """What the executor drives: ``plan(observation)`` returns a result with ``q`` (34, 7) rad (see the
    module docstring for the optional attributes and ``begin_phase``)."""

    def plan(self, observation: ExecutorObservation) -> Any: ...


@dataclass(eq=False)
class PlanCall:
    """One call of the planner.

    Attributes:
        step: phase step ``t`` at which it planned.
        q: (34, 7) rad, the plan executed (refined where refinement ran).
        proposal: (34, 7) rad, the raw proposal before refinement, or None.
        wall_ms: wall time of ``plan()`` measured by the executor, ms.
        timings_ms: the planner's own timings, ms (keys as the planner names them).
        status: the planner's status string ("" if none).  certified: the planner's claim, or None.
        within_limits: the planner's certificate says the plan is within the limits from the measured
            state (None: no claim).
        blended: the first steps after this plan were blended with the previous plan.
        error: the planner raised a library error (``HybridPlannerError``); the message. The arm then
            keeps to the previous plan (or holds still at the phase start), and ``status`` is ``"error"``.
        snapped: joint entries of the observation put on a position limit (``EvalConfig.limit_snap_rad``).
        early: an early replan, off the ``replan_every`` grid, because the monitor found the previous plan
            no longer clear (``EvalConfig.monitor``), or a resumed phase (``resumed``).
        resumed: an early replan that ``planner.resume`` found while the previous plan was safe but not
            certified (``EvalConfig.resume``); ``wall_ms`` is that try's.
        result: the planner's result object as returned (what ``planner.monitor`` is given) while its phase
            runs; None after an error and once the phase is done (records keep the arrays, not the results).
    """

    step: int
    q: np.ndarray
    proposal: np.ndarray | None
    wall_ms: float
    timings_ms: dict
    status: str = ""
    certified: bool | None = None
    within_limits: bool | None = None
    blended: bool = False
    error: str = ""
    snapped: int = 0
    early: bool = False
    resumed: bool = False
    result: Any = field(default=None, repr=False)


@dataclass(eq=False)
class MonitorCall:
    """One check of the running plan between two replans (``EvalConfig.monitor``).

    Attributes:
        step: phase step of the observation.
        clear: the planner's verdict (``MonitorResult.clear``); False made the executor replan at this step.
        wall_ms: wall time of the check (building the observation and ``planner.monitor``), ms.
        min_clearance_m: least clearance under the forecast made at this step (m; NaN when the planner
            gave none, +inf when nothing was left to check).
        error: the planner raised a library error; its message (the plan then counts as not clear).
        resume_ms: wall time of the ``planner.resume`` try made after this check (ms; NaN: none was made,
            ``EvalConfig.resume``).
        resumed: that try found a better plan (the executor switched to it at this step).
    """

    step: int
    clear: bool
    wall_ms: float
    min_clearance_m: float = float("nan")
    error: str = ""
    resume_ms: float = float("nan")
    resumed: bool = False


@dataclass(eq=False)
class PhaseRecord:
    """One executed phase.

    Attributes:
        q: (34, 7) rad, measured joints at the end of each step (row 0: at the phase's start).
        qd: (34, 7) rad/s, measured joint velocities.
        q_cmd: (34, 7) rad, the command sent for each step (row 0: the hold command between phases;
            the start configuration in the first phase, not commanded).
        plans: the planner calls, in order.
        q_sub: (34, S, 7) rad, the measured joints after each of the ``S = substeps`` physics steps
            of the step that ended at each row (``q_sub[r, -1] == q[r]``); row 0 of a later phase holds
            the handover step's substeps, row 0 of the first phase (no step: the start) ``q[0]``
            repeated. None for records made without it.
        monitors: the checks of the running plan between replans (:class:`MonitorCall`; empty without
            ``EvalConfig.monitor``).
    """

    q: np.ndarray
    qd: np.ndarray
    q_cmd: np.ndarray
    plans: list = field(default_factory=list)
    q_sub: np.ndarray | None = None
    monitors: list = field(default_factory=list)


@dataclass(eq=False)
class EpisodeRecord:
    """An executed episode: its :class:`EvalEpisode` and the three :class:`PhaseRecord` s."""

    episode: EvalEpisode
    phases: list
    wall_s: float = 0.0

    @property
    def q(self) -> np.ndarray:
        """(3, 34, 7) rad, measured joints per phase."""
        return np.stack([p.q for p in self.phases])

    @property
    def q_sub(self) -> np.ndarray | None:
        """(3, 34, S, 7) rad, measured joints at every physics substep (see :class:`PhaseRecord`), or None."""
        if any(p.q_sub is None for p in self.phases):
            return None
        return np.stack([p.q_sub for p in self.phases])


def blend_command(new: np.ndarray, old: np.ndarray | None, k: int, weights: Sequence[float]) -> np.ndarray:
    """The command ``k`` steps (1-based) after a replan: ``w new + (1 - w) old`` for the
    ``k``-th weight, ``new`` once the weights are used up or without an old plan."""
    if old is None or k < 1 or k > len(weights):
        return np.array(new, dtype=float)
    w = float(weights[k - 1])
    return w * np.asarray(new, dtype=float) + (1.0 - w) * np.asarray(old, dtype=float)


def _timings_ms(timings: Any) -> dict[str, float]:
    """A planner's timings as a flat dict of milliseconds. Keys ending in ``_s`` are seconds
    (renamed ``*_ms``), keys ending in ``_ms`` are kept; other numeric keys are taken as seconds."""
    out: dict[str, float] = {}
    if timings is None:
        return out
    if not isinstance(timings, dict):
        timings = getattr(timings, "__dict__", {}) or {}
    for k, v in timings.items():
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
            continue
        if k.endswith("_ms"):
            out[k] = float(v)
        elif k.endswith("_s"):
            out[k[:-2] + "_ms"] = 1e3 * float(v)
        else:
            out[k + "_ms"] = 1e3 * float(v)
    return out


class Executor:
    """Runs episodes in PyBullet with a planner in the loop.

    Args:
        config: :class:`EvalConfig`.
        sim: an existing :class:`PandaSim` (default: one is created and owned).
    """

    def __init__(self, config: EvalConfig | None = None, sim: PandaSim | None = None):
        from ..robot import load_panda
        from ..robot.spheres import load_sphere_model
        from .sim import PandaSim

        self.config = config or EvalConfig()
        if not isinstance(self.config, EvalConfig):
            raise InputError("config", f"expected an EvalConfig, got {type(self.config).__name__}")
        self._own_sim = sim is None
        self.sim = sim if sim is not None else PandaSim(self.config)
        self.robot = load_panda()
        self.spheres = load_sphere_model("panda")

    def close(self) -> None:
        if self._own_sim:
            self.sim.close()

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ one episode
    def run_episode(self, planner: PlannerLike, episode: EvalEpisode,
                    progress: Callable[[int], object] | None = None) -> EpisodeRecord:
        """Execute the three phases of ``episode`` with ``planner`` in the loop (``progress``: called
        with the phase index after each phase)."""
        from ..robot.sphere_kinematics import sphere_positions

        if not isinstance(episode, EvalEpisode):
            raise InputError("episode", f"expected an EvalEpisode, got {type(episode).__name__}")
        cfg = self.config
        T = cfg.steps_per_phase
        if episode.steps_per_phase != T:
            raise ShapeError("episode", f"has {episode.steps_per_phase} steps per phase, the config {T}")
        t_start = time.perf_counter()
        sim = self.sim
        q_now = sim.reset(episode.q_start)
        sm = episode.sphere_model or self.spheres
        phases: list[PhaseRecord] = []
        for ph in range(3):
            if hasattr(planner, "begin_phase"):
                planner.begin_phase(episode, ph)
            q = np.empty((T, N_JOINTS))
            qd = np.zeros((T, N_JOINTS))
            q_cmd = np.empty((T, N_JOINTS))
            q_sub = np.empty((T, cfg.substeps, N_JOINTS))
            ghost = episode.ghost_spheres[ph]
            after = (episode.ghost_spheres[ph + 1][:cfg.oracle_after_steps] if ph < 2
                     else np.repeat(ghost[-1:], cfg.oracle_after_steps, axis=0))
            truth = np.concatenate([ghost, after])
            k_before = min(cfg.ghost_before_steps, T - 1)
            before = episode.ghost_spheres[ph - 1][T - k_before:] if ph > 0 and k_before else ghost[:0]
            joints_before = (self._snap(phases[-1].q[T - k_before:])[0] if ph > 0 and k_before
                             else np.zeros((0, N_JOINTS)))
            sim.set_ghost(ghost[0], episode.ghost_q[ph, 0])
            if ph > 0:
                # the terminal hold: one step passes between a phase's last row and the next phase's
                # row 0 (the ghost moves on a row); the arm is held at its last command meanwhile
                hold = phases[-1].q_cmd[T - 1]
                q_now = sim.step(hold)
                q[0], qd[0], q_cmd[0] = q_now, sim.joint_velocities(), hold
                q_sub[0] = sim.last_substeps
            else:
                q[0], qd[0], q_cmd[0] = q_now, sim.joint_velocities(), q_now
                q_sub[0] = q_now  # the start: no step, the arm stands there
            ee = np.empty((T, 7))
            panda = np.empty((T,) + ghost.shape[1:])
            ee[0] = self.robot.ee_pose(q[0], check_limits=False)
            panda[0] = sphere_positions(self.robot, sm, q[0], check_limits=False)
            plans: list[PlanCall] = []
            monitors: list[MonitorCall] = []
            old: np.ndarray | None = None

            bufs = dict(phase=ph, episode_id=episode.episode_id, target=episode.targets[ph], ghost_future=truth,
                        dt=cfg.dt, ghost_before=before, joints_before=joints_before)
            rows = (q, qd, ee, ghost, panda)

            t = 0
            resumed: PlanCall | None = None  # a plan planner.resume found at step t (EvalConfig.resume)
            while t < T - 1:
                if resumed is not None:
                    call, resumed = resumed, None
                else:
                    parts, snapped = self._parts(t, rows, bufs)
                    call = self._plan(planner, parts, T, old)
                    call.snapped = snapped
                call.early = t % cfg.replan_every != 0
                blend = (cfg.blend and old is not None and len(cfg.blend_weights) > 0
                         and (cfg.blend_smooth or not call.within_limits))
                call.blended = bool(blend)
                plans.append(call)
                # up to the next step of the replan grid (an early replan keeps the grid)
                n_exec = min(cfg.replan_every - t % cfg.replan_every, T - 1 - t)
                watch = (cfg.monitor and callable(getattr(planner, "monitor", None))
                         and getattr(call.result, "certificate", None) is not None)
                retry = watch and cfg.resume and not call.certified and callable(getattr(planner, "resume", None))
                s = t
                for k in range(1, n_exec + 1):
                    s = t + k
                    cmd = blend_command(call.q[s], old[s] if blend and old is not None else None, k,
                                        cfg.blend_weights)
                    sim.set_ghost(ghost[s], episode.ghost_q[ph, s])
                    q_cmd[s] = cmd
                    q[s] = sim.step(cmd)
                    q_sub[s] = sim.last_substeps
                    qd[s] = sim.joint_velocities()
                    ee[s] = self.robot.ee_pose(q[s], check_limits=False)
                    panda[s] = sphere_positions(self.robot, sm, q[s], check_limits=False)
                    if watch and k < n_exec:
                        parts, snapped = self._parts(s, rows, bufs)
                        mon = self._monitor(planner, parts, call)
                        monitors.append(mon)
                        if not mon.clear:
                            break  # the plan's certificate no longer holds: replan at this step
                        if retry:  # safe but short of the target: try to take the phase on to it
                            resumed = self._resume(planner, parts, call, T, mon)
                            if resumed is not None:
                                resumed.snapped = snapped
                                break
                old = call.q
                t = s
            for c in plans:  # what the monitor needed; a record keeps the arrays only
                c.result = None
            q_now = q[T - 1]
            phases.append(PhaseRecord(q=q, qd=qd, q_cmd=q_cmd, plans=plans, q_sub=q_sub, monitors=monitors))
            if progress is not None:
                progress(ph)
        return EpisodeRecord(episode=episode, phases=phases, wall_s=time.perf_counter() - t_start)

    def _parts(self, t: int, rows: tuple, bufs: dict) -> tuple[dict, int]:
        """The keyword arguments of the :class:`ExecutorObservation` at step ``t`` (rows ``0..t`` of the
        phase's buffers ``rows = (q, qd, ee, ghost, panda)``, the phase's constants ``bufs``) and the
        count of snapped joint entries."""
        q, qd, ee, ghost, panda = rows
        seen, snapped = self._snap(q[:t + 1])
        # the Observation copies what it keeps (read-only), so the buffers here are passed as they are
        return dict(bufs, t=t, joints=seen, velocity=qd[t], ee_pose=ee[:t + 1], ghost_spheres=ghost[:t + 1],
                    panda_spheres=panda[:t + 1]), snapped

    def _snap(self, q_seen: np.ndarray) -> tuple[np.ndarray, int]:
        """The measured joints for the observation: entries at most ``limit_snap_rad`` past a position
        limit are put on it (explicitly, counted); anything further is passed on unchanged."""
        lim = self.robot.limits
        tol = self.config.limit_snap_rad
        q = q_seen.copy()
        lo = (q < lim.q_min) & (q >= lim.q_min - tol)
        hi = (q > lim.q_max) & (q <= lim.q_max + tol)
        q[lo] = np.broadcast_to(lim.q_min, q.shape)[lo]
        q[hi] = np.broadcast_to(lim.q_max, q.shape)[hi]
        return q, int(lo.sum() + hi.sum())

    def _plan(self, planner: PlannerLike, parts: dict, T: int, old: np.ndarray | None = None) -> PlanCall:
        """Build the :class:`ExecutorObservation` from ``parts`` (its keyword arguments) and plan with it.

        ``wall_ms`` covers both: building (validating) the observation and ``plan()``. A library error
        in either (``HybridPlannerError``) becomes a call with status ``"error"`` that keeps to ``old``
        (34, 7) rad — or holds still without one — with the seen rows ``parts["joints"]`` in place."""
        t0 = time.perf_counter()
        try:
            obs = ExecutorObservation(**parts)
            res = planner.plan(obs)
        except HybridPlannerError as exc:
            wall = (time.perf_counter() - t0) * 1e3
            seen, t = parts["joints"], parts["t"]
            keep = old.copy() if old is not None else np.repeat(seen[-1:], T, axis=0)
            keep[: t + 1] = seen
            return PlanCall(step=t, q=keep, proposal=None, wall_ms=wall, timings_ms={}, status="error",
                            certified=False, within_limits=None, error=f"{type(exc).__name__}: {exc}")
        return self._record(planner, res, obs.t, T, (time.perf_counter() - t0) * 1e3)

    def _record(self, planner: PlannerLike, res: Any, t: int, T: int, wall: float) -> PlanCall:
        """The :class:`PlanCall` of the planner's result ``res`` for the observation of step ``t``, made in
        ``wall`` ms; then the planner's ``prepare_next`` (its work for the next call, not in ``wall``)."""
        qp = getattr(res, "q", None)
        if qp is None:
            raise InputError("plan", f"the planner's result has no 'q' (got {type(res).__name__})")
        qp = as_array("plan.q", qp, (T, N_JOINTS))
        prop = getattr(res, "proposal", None)
        if prop is not None:
            prop = np.asarray(prop, dtype=float)
            if prop.shape != (T, N_JOINTS):
                prop = None
        cert = getattr(res, "certified", None)
        wl = getattr(getattr(res, "certificate", None), "within_limits", None)
        timings_ms = _timings_ms(getattr(res, "timings", None))
        ahead = getattr(planner, "prepare_next", None)
        if callable(ahead):  # work for the next call, done while the arm runs this plan: not in wall_ms
            timings_ms["ahead_ms"] = 1e3 * float(ahead())
        return PlanCall(step=t, q=qp.copy(), proposal=None if prop is None else prop.copy(), wall_ms=wall,
                        timings_ms=timings_ms,
                        status=str(getattr(res, "status", "") or ""), certified=None if cert is None else bool(cert),
                        within_limits=None if wl is None else bool(wl), result=res)

    def _resume(self, planner: Any, parts: dict, call: PlanCall, T: int, mon: MonitorCall) -> PlanCall | None:
        """Ask ``planner.resume`` for a better plan from the observation built from ``parts``, while
        ``call``'s plan is safe but not certified; the try's time and outcome go to ``mon``. The new
        :class:`PlanCall` (``resumed``), or None: keep executing ``call`` (also after a library error,
        which the next replan on the grid then reports)."""
        t0 = time.perf_counter()
        try:
            res = planner.resume(ExecutorObservation(**parts), call.result)
        except HybridPlannerError as exc:
            mon.resume_ms = (time.perf_counter() - t0) * 1e3
            mon.error = f"resume: {type(exc).__name__}: {exc}"
            return None
        mon.resume_ms = wall = (time.perf_counter() - t0) * 1e3
        if res is None:
            return None
        mon.resumed = True
        new = self._record(planner, res, parts["t"], T, wall)
        new.resumed = True
        return new

    @staticmethod
    def _monitor(planner: Any, parts: dict, call: PlanCall) -> MonitorCall:
        """Ask ``planner.monitor`` whether ``call``'s plan is still clear at the observation built from
        ``parts``. A library error counts as not clear (the executor then replans, which reports it)."""
        t0 = time.perf_counter()
        try:
            mon = planner.monitor(ExecutorObservation(**parts), call.result)
        except HybridPlannerError as exc:
            return MonitorCall(step=parts["t"], clear=False, wall_ms=(time.perf_counter() - t0) * 1e3,
                               error=f"{type(exc).__name__}: {exc}")
        return MonitorCall(step=parts["t"], clear=bool(getattr(mon, "clear", False)),
                           wall_ms=(time.perf_counter() - t0) * 1e3,
                           min_clearance_m=float(getattr(mon, "min_clearance_m", float("nan"))))

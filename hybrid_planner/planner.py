"""The public planner: observation in, a (34, 7) joint plan and an honest report out.

::

    from hybrid_planner import plan, Planner, Observation

    obs = Observation.from_parts(joints=q_seen, target=target, ghost_spheres=ghost_seen)
    res = plan(obs)                        # shipped default policy, refinement on, static forecast
    res.q, res.certified, res.status, res.timings   # {diffusion_s, ik_s, forecast_s, refine_s, total_s}

    planner = Planner(policy=LinearInterpolationPolicy(), refine=RefineConfig(margin_m=0.02),
                      forecast="constant_velocity")
    res = planner.plan(obs)

Pipeline of :meth:`Planner.plan`: the policy proposes ``n_samples`` whole-phase trajectories
from the (34, 509) history; the rows already executed are replaced by the measured joints; a
forecast completes the ghost's future; each proposal is refined (or, with ``refine=False``,
only certified) until one is certified; the best is returned with its certificate. Every
flag comes from :func:`hybrid_planner.refine.certify`, never from a solver.

A policy is any object with ``sample(history, n, generator)`` returning ``(n, 34, 7)`` joints
or an object with a ``joints`` attribute of that shape (:class:`hybrid_planner.policies.Proposals`);
optional attributes ``sample_time_s`` / ``ik_time_s`` on the result, or ``last_timings`` on the
policy, split its time into diffusion and IK.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ._validate import as_array, check_choice, check_positive_int, rng_from
from .columns import COLLISION_AVOIDANCE_TABLE, N_SPHERES, TableLayout
from .errors import HybridPlannerError, InputError, OutOfRangeError, ShapeError
from .forecast import FORECAST_NAMES, Forecast, make_forecast, with_terminal_hold
from .limits import N_JOINTS, STEPS_PER_PHASE
from .observation import HISTORY_SHAPE, make_history, split_history
from .pose import validate_pose
from .refinement.certificate import Certificate
from .refinement.config import RefineConfig, RefineResult
from .refinement.scp import Refiner, get_refiner

__all__ = ["Observation", "Planner", "PlanResult", "LinearInterpolationPolicy", "PolicyNotAvailableError", "plan",
           "DEFAULT_POLICY", "PLAN_STATUSES"]

#: The shipped policy :func:`plan` uses.
DEFAULT_POLICY = "joint-transformer"

#: Statuses of a :class:`PlanResult`: the refinement's (see
#: :data:`~hybrid_planner.refine.REFINE_STATUSES`), or for unrefined plans the certificate's verdict
#: (``certified``, ``uncertified_collision``, ``uncertified_limits``, ``uncertified_target``),
#: or ``proposal_failed`` (the policy returned no finite proposal).
PLAN_STATUSES = ("certified", "uncertified_collision", "uncertified_limits", "uncertified_target", "infeasible",
                 "solver_failed", "proposal_failed")


class PolicyNotAvailableError(HybridPlannerError, RuntimeError):
    """No shipped diffusion policy is installed (yet), so :func:`plan` has nothing to propose with."""


# ============================================================================ observation
@dataclass(frozen=True, eq=False)
class Observation:
    """What the planner sees at step ``t`` of a phase.

    Attributes:
        t: current step (0..33); rows 0..t were executed and seen.
        joints: (t+1, 7) rad, row t = now.
        ee_pose: (t+1, 7) end-effector poses (x, y, z, w, i, j, k).
        target: (7,) the phase's target pose.
        ghost_spheres: (t+1, 61, 4) m, the other robot as seen.
        panda_spheres: (t+1, 61, 4) m, the actuated Panda's spheres.
        ghost_future: (34 + a, 61, 4) the other robot over the whole phase and, optionally, ``a >= 0``
            steps after it (what it does while the arm waits at the target) — for the ``oracle``
            forecast in evaluation only; None otherwise.
        velocity: (7,) rad/s measured now, or None (informational).
        ghost_before: (k, 61, 4) m, the other robot as seen in the ``k`` steps *before* this phase
            began (oldest first), or None. Not part of the policy's history; forecasts use it so that
            the ghost's motion is known at the phase start too (a phase starts while it moves).
        joints_before: (k, 7) rad, the arm's joints in the ``k`` steps before this phase began (oldest
            first; the row after the last one is ``joints[0]``), or None. Not part of the policy's
            history; the refinement keeps the plan's first differences continuous with them
            (``Planner(history_steps=...)``), since a phase starts while the arm still settles.
    """

    t: int
    joints: np.ndarray
    ee_pose: np.ndarray
    target: np.ndarray
    ghost_spheres: np.ndarray
    panda_spheres: np.ndarray
    ghost_future: np.ndarray | None = None
    velocity: np.ndarray | None = None
    ghost_before: np.ndarray | None = None
    joints_before: np.ndarray | None = None

    def __post_init__(self):
        t = self.t
        if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or not 0 <= t < STEPS_PER_PHASE:
            raise OutOfRangeError("t", f"must be an integer step in [0, {STEPS_PER_PHASE - 1}], got {t!r}")
        n = int(t) + 1
        object.__setattr__(self, "t", int(t))
        # make_history validates every part (shapes, NaN, unit quaternions)
        hist = make_history(int(t), self.joints, self.ee_pose, self.target, self.ghost_spheres, self.panda_spheres)
        parts = split_history(hist)
        for name in ("joints", "ee_pose", "target", "ghost_spheres", "panda_spheres"):
            a = np.array(getattr(parts, name), copy=True)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "_history", hist)
        hist.setflags(write=False)
        if self.ghost_future is not None:
            gf = as_array("ghost_future", self.ghost_future, (None, None, 4)).copy()
            if gf.shape[0] < STEPS_PER_PHASE:
                raise ShapeError("ghost_future", f"expected (34 + a, N, 4) spheres with at least {STEPS_PER_PHASE} "
                                                 f"rows (the phase, then a >= 0 rows after it), got {gf.shape}")
            gf.setflags(write=False)
            object.__setattr__(self, "ghost_future", gf)
        if self.ghost_before is not None:
            gb = as_array("ghost_before", self.ghost_before, (None,) + self.ghost_spheres.shape[1:]).copy()
            gb.setflags(write=False)
            object.__setattr__(self, "ghost_before", gb)
        if self.joints_before is not None:
            jb = as_array("joints_before", self.joints_before, (None, N_JOINTS)).copy()
            jb.setflags(write=False)
            object.__setattr__(self, "joints_before", jb)
        if self.velocity is not None:
            v = as_array("velocity", self.velocity, (N_JOINTS,)).copy()
            v.setflags(write=False)
            object.__setattr__(self, "velocity", v)
        del n

    @property
    def history(self) -> np.ndarray:
        """(34, 509) masked history (:func:`hybrid_planner.observation.make_history`), read-only."""
        return self._history

    @property
    def q_current(self) -> np.ndarray:
        """(7,) rad, the joints now."""
        return self.joints[-1]

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_parts(cls, joints, target, ghost_spheres, *, ee_pose=None, panda_spheres=None, t: int | None = None,
                   ghost_future=None, velocity=None, robot=None, spheres=None) -> "Observation":
        """From named parts; end-effector poses and Panda spheres are computed by FK when omitted.

        Args:
            joints: (t+1, 7) rad executed so far (or (7,) at the phase start).
            target: (7,) target pose.
            ghost_spheres: (t+1, 61, 4) m seen so far (or (61, 4) at the phase start).
            ee_pose, panda_spheres: optional; FK of ``joints`` by default.
            t: the current step (default ``len(joints) - 1``).
        """
        from .robot import load_panda
        from .spheres import load_sphere_model, sphere_positions

        q = as_array("joints", joints, ndim_options=(1, 2))
        q = q[None] if q.ndim == 1 else q
        g = as_array("ghost_spheres", ghost_spheres, ndim_options=(2, 3))
        g = g[None] if g.ndim == 2 else g
        if t is None:
            t = q.shape[0] - 1
        robot = load_panda() if robot is None else robot
        if q.shape[-1] != N_JOINTS:
            raise ShapeError("joints", f"expected (t+1, 7) rad, got {q.shape}")
        robot.limits.check_positions(q, "joints")
        ee = robot.ee_pose(q) if ee_pose is None else ee_pose
        if panda_spheres is None:
            panda_spheres = sphere_positions(robot, load_sphere_model("panda") if spheres is None else spheres, q)
        return cls(t, q, ee, target, g, panda_spheres, ghost_future, velocity)

    @classmethod
    def from_history(cls, history, *, ghost_future=None, velocity=None) -> "Observation":
        """From a (34, 509) masked history (:func:`hybrid_planner.observation.split_history`)."""
        p = split_history(history)
        return cls(p.t, p.joints, p.ee_pose, p.target, p.ghost_spheres, p.panda_spheres, ghost_future, velocity)

    @classmethod
    def from_rows(cls, rows, *, t: int | None = None, layout: TableLayout = COLLISION_AVOIDANCE_TABLE,
                  keep_future: bool = False) -> "Observation":
        """From a block of consecutive rows of one phase of a wide table (thesis table 3.2).

        Args:
            rows: (n, 522) rows of one episode and phase with steps 0..n-1, in order.
            t: the current step (default ``n - 1``); rows after ``t`` are the future.
            layout: the table layout (column groups are looked up by name only).
            keep_future: with all 34 rows, keep their ghost spheres as ``ghost_future`` (for the
                oracle forecast; evaluation only).
        """
        cols = {k: layout[k] for k in ("joints", "ee_pose", "target", "ghost_spheres", "panda_spheres")}
        R = as_array("rows", rows, (None, layout.n_columns))
        if R.shape[0] < 1:
            raise ShapeError("rows", "needs at least one row")
        for key in ("episode", "phase"):
            if key in layout.names:
                col = R[:, layout.index(key)]
                if np.any(col != col[0]):
                    raise InputError("rows", f"rows must come from one {key}; got {sorted(set(col.tolist()))}")
        if "step" in layout.names:
            steps = R[:, layout.index("step")]
            if not np.array_equal(steps, np.arange(R.shape[0])):
                raise InputError("rows", f"the step column must run 0..{R.shape[0] - 1} in order, got {steps[:6].tolist()}...")
        n = R.shape[0] if t is None else int(t) + 1
        if t is not None and not 0 <= int(t) < R.shape[0]:
            raise OutOfRangeError("t", f"must be in [0, {R.shape[0] - 1}] for {R.shape[0]} rows, got {t}")
        seen = R[:n]
        joints = seen[:, cols["joints"]][:, :N_JOINTS]
        ghost = seen[:, cols["ghost_spheres"]].reshape(n, N_SPHERES, 4)
        panda = seen[:, cols["panda_spheres"]].reshape(n, N_SPHERES, 4)
        future = None
        if keep_future:
            if R.shape[0] != STEPS_PER_PHASE:
                raise ShapeError("rows", f"keep_future needs all {STEPS_PER_PHASE} rows of the phase, got {R.shape[0]}")
            future = R[:, cols["ghost_spheres"]].reshape(STEPS_PER_PHASE, N_SPHERES, 4)
        return cls(n - 1, joints, seen[:, cols["ee_pose"]], seen[0, cols["target"]], ghost, panda, future)


# ============================================================================ baseline policy
class LinearInterpolationPolicy:
    """A non-learned proposal: IK for the target, then a minimum-jerk joint path from now to it.

    Rows 0..t of a proposal are the executed joints; the rest runs from the current joints to
    the IK goal in ``34 - t`` steps with the minimum-jerk profile (at rest at both ends). The
    IK is seeded with the current joints and deterministic. ``generator`` is ignored: every
    sample is the same. Its IK time is reported in ``last_timings["ik_s"]``.

    Args:
        ik_config: an :class:`~hybrid_planner.ik.IKConfig` (default ``IKConfig()``).
        seed: the IK's restart seed.
    """

    name = "linear"
    space = "joint"

    def __init__(self, ik_config=None, seed: int = 0):
        self.ik_config = ik_config
        self.seed = seed
        self.last_timings: dict = {}
        self.last_ik = None

    def sample(self, history, n: int = 1, generator=None) -> np.ndarray:
        from .ik import solve_ik
        from .refinement.crafted import min_jerk

        check_positive_int("n", n)
        p = split_history(history)
        q_now = p.joints[-1]
        t0 = time.perf_counter()
        ik = solve_ik(p.target, seed_q=q_now, config=self.ik_config, seed=self.seed)
        self.last_ik = ik
        self.last_timings = {"ik_s": time.perf_counter() - t0}
        rest = min_jerk(q_now, ik.q, STEPS_PER_PHASE - p.t)
        q = np.vstack([p.joints[:-1], rest])
        return np.repeat(q[None], n, axis=0)


# ============================================================================ result
@dataclass(frozen=True, eq=False)
class PlanResult:
    """Outcome of :meth:`Planner.plan`.

    Attributes:
        q: (34, 7) rad, the plan (rows 0..t are the executed joints).
        status: one of :data:`PLAN_STATUSES`.
        certified: collision-free with margin against the forecast, within limits, target reached
            (see :class:`~hybrid_planner.refine.Certificate`).
        message: why, in words.
        proposal: (34, 7) the chosen proposal (after the executed rows were filled in), or None.
        refine_result: the :class:`~hybrid_planner.refine.RefineResult` (None without refinement).
        certificate: the :class:`~hybrid_planner.refine.Certificate` of ``q`` (None if no proposal).
        timings: seconds: ``diffusion_s`` (the policy's sampling), ``ik_s`` (Cartesian proposals,
            the baseline's and the goal's IK), ``forecast_s``, ``refine_s`` (all refinement and
            certification), ``total_s``.
        obstacles: (34, N, 4) the obstacles planned against (observed + forecast).
        candidate: index of the chosen proposal among the ``n_samples``.
        proposal_clipped: the chosen proposal had joints outside the position limits and was
            clipped to them (explicitly, before refinement).
        history_rows: rows of ``Observation.joints_before`` the refinement and the certificate saw
            before row 0 (``Planner(history_steps=...)``); ``refine_result.q`` has that many rows more
            than ``q``, and certificate times are shifted by it.
    """

    q: np.ndarray
    status: str
    certified: bool
    message: str
    proposal: np.ndarray | None
    refine_result: RefineResult | None
    certificate: Certificate | None
    timings: dict
    obstacles: np.ndarray
    candidate: int = 0
    proposal_clipped: bool = False
    history_rows: int = 0

    def summary(self) -> dict:
        return {"status": self.status, "certified": self.certified, "message": self.message,
                "timings": dict(self.timings), "candidate": self.candidate, "proposal_clipped": self.proposal_clipped,
                "refine": None if self.refine_result is None else self.refine_result.summary()}


# ============================================================================ planner
def _generator_for(policy, seed: int):
    """The sampling generator the policy expects: torch for the diffusion policies, numpy otherwise."""
    if hasattr(policy, "make_generator"):
        return policy.make_generator(seed)
    if type(policy).__module__.startswith("hybrid_planner.policies") or hasattr(policy, "device"):
        try:
            import torch
        except ImportError:
            return None
        return torch.Generator().manual_seed(int(seed))
    return rng_from(int(seed))


def load_default_policy():
    """The shipped :data:`DEFAULT_POLICY`, or :class:`PolicyNotAvailableError` saying why not."""
    try:
        from .policies import load_policy
    except ImportError as exc:
        raise PolicyNotAvailableError(
            f"no shipped diffusion policy is installed yet (hybrid_planner.policies: {exc}); pass "
            f"Planner(policy=...) — e.g. LinearInterpolationPolicy() — to plan without one") from None
    try:
        return load_policy(DEFAULT_POLICY)
    except (FileNotFoundError, ImportError, OSError) as exc:
        raise PolicyNotAvailableError(
            f"the default policy {DEFAULT_POLICY!r} is not available ({exc}); pass Planner(policy=...) — e.g. "
            f"LinearInterpolationPolicy() — to plan without one") from None


def _certificate_status(cert: Certificate) -> str:
    if cert.certified:
        return "certified"
    if not cert.collision_free:
        return "uncertified_collision"
    if not cert.within_limits:
        return "uncertified_limits"
    return "uncertified_target"


class Planner:
    """Propose, forecast, refine, certify.

    Args:
        policy: a proposal source with ``sample(history, n, generator)`` (see the module docstring);
            None loads the shipped :data:`DEFAULT_POLICY` (raises :class:`PolicyNotAvailableError`
            when none is installed).
        refine: True (default :class:`~hybrid_planner.refine.RefineConfig`), False (certify only), or
            a ``RefineConfig``.
        forecast: ``"static"``, ``"constant_velocity"``, ``"library"``, ``"oracle"`` (needs
            ``Observation.ghost_future``) or a :class:`~hybrid_planner.forecast.Forecast`.
        n_samples: proposals drawn per call; they are refined in order until one is certified.
        seed: the policy's sampling seed (the same observation gives the same plan).
        target_mode: ``"pose"`` (the QP reaches the target pose, linearised; a blocked end gets a
            collision-aware IK goal inside the refinement) or ``"ik"`` (collision-aware IK against the
            obstacles at the last step, seeded at the proposal's end; the QP's last step equals it).
        static_obstacles: (N, 4) world spheres that never move (added to the ghost), or None.
        hold_steps: steps after the phase (>= 0) during which the plan's last configuration must stay
            clear of the forecast ghost: the arm waits there until the next phase's first plan moves it
            (:func:`~hybrid_planner.forecast.with_terminal_hold`). The oracle needs ``ghost_future``
            rows after the phase for it; missing rows repeat the last one given.
        history_steps: up to this many rows of ``Observation.joints_before`` (0..3) are prepended to
            the refinement's fixed prefix while fewer than 3 steps of the phase were executed, so the
            velocity, acceleration and jerk rows that span the phase handover are measured from where
            the arm really came from instead of from rest. The refine result and certificate then
            cover those rows too (``PlanResult.history_rows`` says how many); ``q`` never does.
        forecast_kwargs: settings for a forecast given by name.
        robot, spheres: the robot and its sphere model (default the Panda's).
    """

    def __init__(self, policy=None, refine: bool | RefineConfig = True, forecast: str | Forecast = "static", *,
                 n_samples: int = 1, seed: int = 0, target_mode: str = "pose", static_obstacles=None,
                 hold_steps: int = 1, history_steps: int = 3, forecast_kwargs: dict | None = None, robot=None,
                 spheres=None):
        self.policy = load_default_policy() if policy is None else policy
        if not hasattr(self.policy, "sample"):
            raise InputError("policy", f"expected an object with sample(history, n, generator), got {type(policy).__name__}")
        if isinstance(refine, RefineConfig):
            cfg, self.refine_enabled = refine, True
        elif isinstance(refine, (bool, np.bool_)):
            cfg, self.refine_enabled = RefineConfig(), bool(refine)
        else:
            raise InputError("refine", f"expected True, False or a RefineConfig, got {type(refine).__name__}")
        self.refine_config = cfg
        if isinstance(forecast, str):
            check_choice("forecast", forecast, FORECAST_NAMES)
        elif not isinstance(forecast, Forecast):
            raise InputError("forecast", f"expected a forecast name or a Forecast, got {type(forecast).__name__}")
        self.forecast = forecast
        self.forecast_kwargs = dict(forecast_kwargs or {})
        self._forecast_obj = None if forecast == "oracle" else make_forecast(forecast, **self.forecast_kwargs)
        self.n_samples = check_positive_int("n_samples", n_samples)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise OutOfRangeError("seed", f"expected an integer, got {seed!r}")
        self.seed = int(seed)
        self.target_mode = check_choice("target_mode", target_mode, ("pose", "ik"))
        if isinstance(hold_steps, bool) or not isinstance(hold_steps, (int, np.integer)) or not 0 <= hold_steps <= 34:
            raise OutOfRangeError("hold_steps", f"expected an integer in [0, 34], got {hold_steps!r}")
        self.hold_steps = int(hold_steps)
        if isinstance(history_steps, bool) or not isinstance(history_steps, (int, np.integer)) or not 0 <= history_steps <= 3:
            raise OutOfRangeError("history_steps", f"expected an integer in [0, 3], got {history_steps!r}")
        self.history_steps = int(history_steps)
        self.static_obstacles = None
        if static_obstacles is not None:
            so = as_array("static_obstacles", static_obstacles, (None, 4))
            if np.any(so[:, 3] < 0):
                raise OutOfRangeError("static_obstacles", "radii must be >= 0 m")
            self.static_obstacles = so.copy()
        self.refiner: Refiner = get_refiner(cfg, robot, spheres)

    def reset(self) -> None:
        """Nothing to reset: a plan depends only on its observation (kept for executors that call it)."""

    # ------------------------------------------------------------------ pieces
    def _proposals(self, obs: Observation, timings: dict) -> np.ndarray:
        t0 = time.perf_counter()
        out = self.policy.sample(obs.history.copy(), self.n_samples, _generator_for(self.policy, self.seed))
        elapsed = time.perf_counter() - t0
        joints = getattr(out, "joints", out)
        props = np.asarray(joints, dtype=float)
        if props.ndim == 2:
            props = props[None]
        if props.shape[1:] != (STEPS_PER_PHASE, N_JOINTS):
            raise ShapeError("policy.sample", f"expected (n, {STEPS_PER_PHASE}, 7) joints, got {props.shape}")
        ik_s = float(getattr(out, "ik_time_s", 0.0) or 0.0)
        ik_s += float(getattr(self.policy, "last_timings", {}).get("ik_s", 0.0)) if not hasattr(out, "ik_time_s") else 0.0
        diff_s = getattr(out, "sample_time_s", None)
        timings["diffusion_s"] = float(diff_s) if diff_s is not None else max(0.0, elapsed - ik_s)
        timings["ik_s"] += ik_s
        return props

    def _obstacles(self, obs: Observation) -> np.ndarray:
        if self.forecast == "oracle":
            if obs.ghost_future is None:
                raise InputError("forecast", "the oracle forecast needs Observation.ghost_future (evaluation only)")
            truth = obs.ghost_future
            need = STEPS_PER_PHASE + self.hold_steps
            if truth.shape[0] < need:  # documented: the ghost is taken to stay where the truth ends
                truth = np.concatenate([truth, np.repeat(truth[-1:], need - truth.shape[0], axis=0)])
            f = make_forecast("oracle", truth=truth)
        else:
            f = self._forecast_obj
        before = obs.ghost_before if (obs.ghost_before is not None and self.forecast != "oracle") else None
        if before is not None and before.shape[0]:  # the forecast sees the steps before the phase too
            k = before.shape[0]
            seen = np.concatenate([before, obs.ghost_spheres])
            ghost = f(seen, STEPS_PER_PHASE + self.hold_steps + k)[k:]
        else:
            ghost = f(obs.ghost_spheres, STEPS_PER_PHASE + self.hold_steps)
        ghost = with_terminal_hold(ghost, STEPS_PER_PHASE)
        if self.static_obstacles is not None and self.static_obstacles.shape[0]:
            st = np.broadcast_to(self.static_obstacles, (STEPS_PER_PHASE,) + self.static_obstacles.shape)
            ghost = np.concatenate([ghost, st], axis=1)
        return ghost

    # ------------------------------------------------------------------ plan
    def plan(self, obs: Observation) -> PlanResult:
        """Plan the rest of the phase from ``obs`` (an :class:`Observation`)."""
        if not isinstance(obs, Observation):
            raise InputError("obs", f"expected an Observation, got {type(obs).__name__}")
        t_start = time.perf_counter()
        timings = {"diffusion_s": 0.0, "ik_s": 0.0, "forecast_s": 0.0, "refine_s": 0.0, "total_s": 0.0}
        props = self._proposals(obs, timings)
        t0 = time.perf_counter()
        obstacles = self._obstacles(obs)
        timings["forecast_s"] = time.perf_counter() - t0
        lim = self.refiner.robot.limits
        n_fixed = obs.t + 1
        hist = self._history(obs)
        h = hist.shape[0]
        # the refinement sees the history rows first (fixed; their obstacle rows are never checked)
        obst_x = np.concatenate([np.repeat(obstacles[:1], h, axis=0), obstacles]) if h else obstacles
        executed = np.vstack([hist, obs.joints]) if h else obs.joints
        best = None
        for k, p in enumerate(props):
            prop = p.copy()
            prop[:n_fixed] = obs.joints
            if not np.all(np.isfinite(prop)):
                continue
            clipped = bool(np.any(prop < lim.q_min) or np.any(prop > lim.q_max))
            if clipped:  # explicit, reported: diffusion outputs may overshoot a limit by a hair
                prop = np.clip(prop, lim.q_min, lim.q_max)
            prop_x = np.vstack([hist, prop]) if h else prop
            if n_fixed == STEPS_PER_PHASE:  # nothing left to plan
                t0 = time.perf_counter()
                cert = self.refiner.certify(prop_x, obst_x, n_fixed=h + n_fixed - 1, target_pose=obs.target)
                timings["refine_s"] += time.perf_counter() - t0
                cand = (prop, prop, None, cert, _certificate_status(cert), "the phase is over; nothing to plan", k, clipped)
            elif self.refine_enabled:
                goal_q = None
                if self.target_mode == "ik":
                    from .ik import solve_ik

                    t0 = time.perf_counter()
                    ik = solve_ik(obs.target, seed_q=prop[-1], seed=self.seed, robot=self.refiner.robot,
                                  sphere_model=self.refiner.spheres, obstacle_spheres=obstacles[-1])
                    if not ik.success:  # no collision-free goal: the closest IK solution, honestly certified
                        ik = solve_ik(obs.target, seed_q=prop[-1], seed=self.seed, robot=self.refiner.robot)
                    timings["ik_s"] += time.perf_counter() - t0
                    goal_q = ik.q
                t0 = time.perf_counter()
                rr = self.refiner.refine(prop_x, obst_x, q_executed=executed, target_pose=obs.target, goal_q=goal_q)
                cert = rr.certificate
                timings["refine_s"] += time.perf_counter() - t0
                cand = (rr.q[h:], prop, rr, cert, rr.status, rr.message, k, clipped)
            else:
                t0 = time.perf_counter()
                cert = self.refiner.certify(prop_x, obst_x, n_fixed=h + n_fixed, target_pose=obs.target)
                timings["refine_s"] += time.perf_counter() - t0
                cand = (prop, prop, None, cert, _certificate_status(cert),
                        "unrefined proposal: " + ("; ".join(cert.reasons) or "certified"), k, clipped)
            if best is None or cand[3].rank() < best[3].rank():
                best = cand
            if cand[3].certified:
                break
        timings["total_s"] = time.perf_counter() - t_start
        if best is None:
            q = np.vstack([obs.joints, np.repeat(obs.joints[-1:], STEPS_PER_PHASE - n_fixed, axis=0)])
            return PlanResult(q, "proposal_failed", False, "the policy returned no finite proposal", None, None, None,
                              timings, obstacles)
        q, prop, rr, cert, status, message, k, clipped = best
        return PlanResult(np.array(q, copy=True), status, bool(cert.certified), message, prop, rr, cert, timings,
                          obstacles, k, clipped, h)

    def _history(self, obs: Observation) -> np.ndarray:
        """(h, 7) rows of ``obs.joints_before`` that the refinement prepends (h = 0 when none apply)."""
        jb = obs.joints_before
        h = 0 if jb is None else max(0, min(self.history_steps, 3 - obs.t, jb.shape[0]))
        return jb[jb.shape[0] - h:] if h else np.zeros((0, N_JOINTS))


_DEFAULT_PLANNER: Planner | None = None


def plan(obs: Observation) -> PlanResult:
    """Plan with the shipped default policy (:data:`DEFAULT_POLICY`), refinement on, static forecast.

    Raises:
        PolicyNotAvailableError: no shipped diffusion policy is installed yet.
    """
    global _DEFAULT_PLANNER
    if _DEFAULT_PLANNER is None:
        _DEFAULT_PLANNER = Planner(policy=None, refine=True, forecast="static")
    return _DEFAULT_PLANNER.plan(obs)

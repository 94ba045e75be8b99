"""The public planner: observation in, a (34, 7) joint plan and an honest report out.

::

    from hybrid_planner import plan, Planner, Observation

    obs = Observation.from_parts(joints=q_seen, target=target, ghost_spheres=ghost_seen)
    res = plan(obs)           # linear proposal, refinement, "auto" forecast, 90 ms deadline
    print(res)                # a one-screen summary; res.q, res.status, res.certified, res.timings, ...
    print(res.certificate.assumption)   # what "certified" assumes about the other arm

    planner = Planner(policy=LinearInterpolationPolicy(), refine=RefineConfig(margin_m=0.02),
                      forecast="constant_velocity")
    res = planner.plan(obs)

Pipeline of :meth:`Planner.plan`: the policy proposes ``n_samples`` whole-phase trajectories
from the (34, 509) history; the rows already executed are replaced by the measured joints; a
forecast completes the ghost's future; each proposal is refined (or, with ``refine=False``,
only certified) until one is certified, within the deadline; when nothing safe was found the plan
is a verified stopping trajectory; the best is returned with its certificate, the assumption the
certificate holds under, and the stricter reachable-set flag. Every flag comes from
:func:`hybrid_planner.refine.certify` or :mod:`hybrid_planner.reachability`, never from a solver.

A policy is a :class:`~hybrid_planner.policy_api.Policy`: ``sample(history, n, generator)`` returning
a :class:`~hybrid_planner.policy_api.Proposal` — ``(n, 34, 7)`` joints with the policy's own
``sample_time_s`` and ``ik_time_s`` (a plain ``(n, 34, 7)`` ndarray is accepted too, its time then
counted as sampling) — and ``uses_torch`` (default False), which says whether its generator is a
``torch.Generator`` or a ``numpy.random.Generator``. The observation is
:class:`hybrid_planner.observation.Observation`, exported here.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from ._validate import as_array, check_cap, check_choice, check_int_in, check_positive_int, check_seconds
from .columns import N_SPHERES
from .contingency import Contingency, plan_contingency
from .errors import HybridPlannerError, InputError, OutOfRangeError, ShapeError
from .forecast import (
    PLANNER_FORECASTS,
    STRAIGHT_LINES,
    BoundedForecast,
    CommittedPlanForecast,
    Forecast,
    make_forecast,
    with_terminal_hold,
)
from .monitor import MonitorResult
from .observation import Observation, split_history
from .policy_api import POLICY_NAMES, Policy, Proposal, as_proposal, make_generator, policy_uses_torch, proposal_joints
from .refinement.budget import StepCosts
from .refinement.certificate import Certificate, SafetyAssumption, _target_error
from .refinement.config import RefineConfig, RefineResult
from .refinement.scp import Refiner, get_refiner
from .robot import HOME_Q, RobotModel
from .robot.limits import N_JOINTS, STEPS_PER_PHASE
from .robot.spheres import SphereModel, load_sphere_model

if TYPE_CHECKING:
    from .reachability import ReachableCheck
    from .robot.ik import IKConfig

__all__ = ["Observation", "Planner", "PlanResult", "LinearInterpolationPolicy", "PolicyNotAvailableError", "plan",
           "Policy", "Proposal", "DEFAULT_POLICY", "POLICY_NAMES", "DEFAULT_DEADLINE_S", "DEFAULT_HORIZON_STEPS",
           "PLAN_STATUSES", "MonitorResult", "DEFAULT_RESUME_S"]

#: The proposal :func:`plan` uses, chosen by measurement on the validation half (docs/refinement.md →
#: The real-time default): ``"linear"`` (an IK goal + a minimum-jerk joint path) kept every
#: validation episode collision-free within the deadline, the shipped joint transformer 90 %: its
#: 25–30 ms of sampling leave the refinement too little of the 90 ms. ``Planner(policy="joint-transformer")``
#: (or any name of :data:`POLICY_NAMES`) plans with a learned proposal.
DEFAULT_POLICY = "linear"
# POLICY_NAMES (the names ``Planner(policy=...)`` accepts) is owned by hybrid_planner.policy_api.

#: Statuses of a :class:`PlanResult`: the refinement's (see
#: :data:`~hybrid_planner.refine.REFINE_STATUSES`), or for unrefined plans the certificate's verdict
#: (``certified``, ``uncertified_collision``, ``uncertified_limits``, ``uncertified_target``),
#: ``fallback_stop`` (no safe plan was found in time; the plan is a verified stopping trajectory:
#: collision-free against the forecast and within the limits, target not reached), or
#: ``proposal_failed`` (the policy returned no finite proposal).
PLAN_STATUSES = ("certified", "uncertified_collision", "uncertified_limits", "uncertified_target", "infeasible",
                 "solver_failed", "fallback_stop", "proposal_failed")

#: :class:`Planner`'s default wall-clock budget per call (s). Chosen on the validation sets
#: (docs/refinement.md → The real-time default): now that the deadline is a hard bound, 90 ms keeps
#: p99 of the closed-loop calls under 100 ms (session 6: 13 against 21 colliding episodes of 450 for 80 ms).
DEFAULT_DEADLINE_S = 0.09
#: :class:`Planner`'s default receding horizon (steps): clearance is enforced and certified over the
#: next 0.8 s — what the executor runs before its next replan (every 8 steps); it must not be shorter
#: than the replan period. Chosen on the validation half (8, 10, 12, 16 steps measured).
DEFAULT_HORIZON_STEPS = 8
#: A receding horizon that would leave this many steps of the phase or fewer unchecked reaches the
#: phase's end instead (:func:`covered_until`).
END_TAIL_STEPS = 1
#: Of the budget, this much is kept for the stopping trajectory (s).
STOP_RESERVE_S = 0.012
#: The refinement always gets at least this long (s), even when sampling and forecasting already used
#: the budget (a machine under load): returning an unrefined proposal or a stop on every call would
#: make no progress. A call may then overrun its deadline by about this much.
MIN_REFINE_S = 0.015
#: :meth:`Planner.prepare_next`'s default budget (s): planning the next call's contingency while the
#: arm runs this call's plan (0.8 s until the next replan).
DEFAULT_AHEAD_S = 0.25
#: Of the budget of a call with a stop planned for it (:meth:`Planner.prepare_next`), this much is kept
#: back from the search to re-check that stop and mend it when the forecast moved (s; tuned on the
#: validation sets, docs/refinement.md).
PLANNED_STOP_RESERVE_S = 0.025
#: :meth:`Planner.resume`'s default budget (s): one try, between two replans, for a plan that
#: takes a stopped (or short) phase on to its target. Shorter than the deadline: the running plan stays
#: safe while the try fails, so the try may be cut short (tuned on the validation sets, docs/refinement.md
#: → Session 12).
DEFAULT_RESUME_S = 0.075
#: A :meth:`Planner.resume` try that finds a safe plan that does not reach the target either returns it
#: only when its end is at least this much closer to the target position (m) than the running plan's.
RESUME_GAIN_M = 0.01
#: How far past the deadline (s) refining the planned stop clear may run, on the rare call where the search
#: found nothing safe and the call's forecast moved into the stop planned for it (its one way left to a
#: verified stop). Tuned on the validation sets (docs/refinement.md → Session 9): colliding episodes of the
#: fresh rotate_180 / fresh validation sets 4 / 1 -> 1 / 1 of 200, plan ms p99 unchanged, max 93 -> 134 ms.
MEND_EXTENSION_S = 0.04
#: On a call with no stop planned for it (a phase start; a call after an unsafe plan), the stop is
#: verified *before* the search, and refined when braking (at rest: holding) is not clear of the
#: forecast, within this many seconds (s), which by default extend the call's deadline
#: (``stop_first_extends``). Tuned on the validation sets (docs/refinement.md → Session 10): on the 13
#: validation episodes with an unsafe call, replayed 3 times, colliding 5 -> 1, unsafe calls 22 -> 14.
STOP_FIRST_S = 0.04


class _StageCosts(StepCosts):
    """Running estimates of the stages before the refinement (s per call: ``proposal`` the policy's
    sampling, ``library`` the motion library's forecast), read only under a deadline: a stage whose
    usual cost would end after the refinement's share of the budget is replaced by a cheap one
    (the braking proposal; the ``bounded`` forecast), so ``deadline_s`` bounds the whole call, not only
    the refinement. Priors: measured on a loaded 2-core machine, rounded up; the first calls (or
    :meth:`Planner.warmup`) replace them."""

    PRIORS = {"proposal": 0.005, "library": 0.02}

    def __init__(self) -> None:
        super().__init__()
        self._seen: set[str] = set()

    def note(self, key: str, seconds: float, units: float = 1.0, size: int | None = None) -> None:
        """Record a measurement — except the first of each stage, which carries one-off costs (imports,
        torch's first call, numba's compilation) that would make the stage look too slow for any budget."""
        if key not in self._seen:
            self._seen.add(key)
            return
        super().note(key, seconds, units, size)


class _Candidate(NamedTuple):
    """One refined (or certified) proposal of a :meth:`Planner.plan` call."""

    q: np.ndarray  # (34, 7) rad
    proposal: np.ndarray  # (34, 7) rad, the executed rows filled in
    refine_result: RefineResult | None
    certificate: Certificate
    status: str
    message: str
    proposal_index: int  # among the call's proposals
    clipped: bool


@dataclass
class _Call:
    """What one :meth:`Planner.plan` call works with (``perf_counter`` seconds; ``hard`` / ``soft`` None
    without a deadline; ``until`` the last enforced step in the refinement's rows, history included)."""

    obs: "Observation"
    t_start: float
    hard: float | None
    soft: float | None
    timings: dict
    notes: list
    hist: np.ndarray  # (h, 7) rad, history rows the refinement prepends
    executed: np.ndarray  # (h + t + 1, 7) rad
    proposals: np.ndarray  # (n, 34, 7) rad
    obstacles: np.ndarray  # (34, N, 4) m
    obst_x: np.ndarray  # (h + 34, N, 4) m
    until: int | None
    assumption: SafetyAssumption
    forecast_name: str
    deadline_s: float | None  # this call's budget (the planner's deadline, or a resume try's)
    #: a provably occupied target ends the refinement at its first safe plan (None: the RefineConfig's;
    #: False for a resume try, which refines its approach to its budget)
    settle_blocked: bool | None = None

    @property
    def h(self) -> int:
        return self.hist.shape[0]

    @property
    def n_fixed(self) -> int:
        return self.obs.t + 1


def _check_policy(policy):
    """``policy`` when it has a callable ``sample`` and a valid ``uses_torch`` (else a typed error with a hint)."""
    if isinstance(policy, type) or not callable(getattr(policy, "sample", None)):
        raise _policy_error(policy)
    policy_uses_torch(policy)  # a bad ``uses_torch`` fails here, not in the first plan() call
    return policy


def _check_refine(refine) -> tuple[RefineConfig, bool]:
    """``Planner(refine=...)`` as (config, enabled)."""
    if isinstance(refine, RefineConfig):
        return refine, True
    if isinstance(refine, (bool, np.bool_)):
        return RefineConfig(), bool(refine)
    raise InputError("refine", f"expected True, False or a RefineConfig, got {type(refine).__name__}")


def _check_forecast(forecast, forecast_kwargs) -> tuple:
    """``Planner(forecast=..., forecast_kwargs=...)`` validated: (forecast, a copy of the settings)."""
    if isinstance(forecast, str):
        check_choice("forecast", forecast, PLANNER_FORECASTS)
    elif not isinstance(forecast, Forecast):
        raise InputError("forecast", f"expected a forecast name or a Forecast, got {type(forecast).__name__}")
    if forecast_kwargs is not None and not isinstance(forecast_kwargs, dict):
        raise InputError("forecast_kwargs", f"expected a dict or None, got {type(forecast_kwargs).__name__}")
    kwargs = dict(forecast_kwargs or {})
    if forecast == "auto":
        for key, val in kwargs.items():
            check_choice("forecast_kwargs", key, _AUTO_KEYS)
            if not isinstance(val, dict):
                raise InputError(f"forecast_kwargs[{key!r}]", f"expected a dict of settings, got {type(val).__name__}")
            for setting in val:
                check_choice(f"forecast_kwargs[{key!r}]", setting, _auto_settings(key))
        if "committed" in kwargs:  # validated now, used when a plan is given
            CommittedPlanForecast(np.zeros((1, 1, 4)), **kwargs["committed"])
    return forecast, kwargs


class PolicyNotAvailableError(HybridPlannerError, RuntimeError):
    """No shipped diffusion policy is installed (yet), so :func:`plan` has nothing to propose with."""


# ============================================================================ observation
# Observation lives in hybrid_planner.observation (imported above, exported here).
#: How far ``Observation.panda_spheres`` may be from the planner's sphere model at the joints (m).
PANDA_SPHERES_TOL_M = 1e-4


# ============================================================================ baseline policy
class LinearInterpolationPolicy:
    """A non-learned proposal: IK for the target, then a minimum-jerk joint path from now to it.

    Rows 0..t of a proposal are the executed joints; the rest runs from the current joints to
    the IK goal in ``34 - t`` steps with the minimum-jerk profile (at rest at both ends). The
    IK is seeded with the current joints and deterministic. ``generator`` is ignored: every
    sample is the same. A :class:`~hybrid_planner.policy_api.Policy` (``uses_torch`` False).

    Args:
        ik_config: an :class:`~hybrid_planner.robot.ik.IKConfig` (default ``IKConfig()``).
        seed: the IK's restart seed.
    """

    name = "linear"
    space = "joint"
    uses_torch = False

    def __init__(self, ik_config: IKConfig | None = None, seed: int = 0):
        self.ik_config = ik_config
        self.seed = seed

    def sample(self, history: np.ndarray, n: int = 1, generator: Any = None) -> Proposal:
        """``n`` copies of the proposal for a (34, 509) masked history.

        Returns:
            a :class:`~hybrid_planner.policy_api.Proposal`: joints (n, 34, 7) rad, ``ik_time_s`` the
            IK's seconds, ``sample_time_s`` the rest of the call's, ``extras["ik"]`` the
            :class:`~hybrid_planner.robot.ik.IKResult` of the goal.
        """
        from .robot.ik import solve_ik
        from .smoothness import min_jerk

        t_start = time.perf_counter()
        check_positive_int("n", n)
        p = split_history(history)
        q_now = p.joints[-1]
        t0 = time.perf_counter()
        ik = solve_ik(p.target, seed_q=q_now, config=self.ik_config, seed=self.seed)
        ik_s = time.perf_counter() - t0
        rest = min_jerk(q_now, ik.q, STEPS_PER_PHASE - p.t)
        q = np.repeat(np.vstack([p.joints[:-1], rest])[None], n, axis=0)
        total = time.perf_counter() - t_start
        return Proposal(q, sample_time_s=max(0.0, total - ik_s), ik_time_s=ik_s, extras={"ik": ik})


# ============================================================================ result
@dataclass(frozen=True, eq=False)
class PlanResult:
    """Outcome of :meth:`Planner.plan`.

    Attributes:
        q: (34, 7) rad, the plan (rows 0..t are the executed joints).
        status: one of :data:`PLAN_STATUSES`.
        certified: collision-free with margin against the forecast, within limits, target reached
            (see :class:`~hybrid_planner.refine.Certificate`). It holds under ``certificate.assumption``:
            "safe if the forecast is right".
        message: why, in words.
        proposal: (34, 7) the chosen proposal (after the executed rows were filled in), or None.
        refine_result: the :class:`~hybrid_planner.refine.RefineResult` (None without refinement).
        certificate: the :class:`~hybrid_planner.refine.Certificate` of ``q`` (None if no proposal), with
            its ``assumption`` (the forecast, the steps covered, the margins).
        timings: seconds: ``diffusion_s`` (the policy's sampling), ``ik_s`` (Cartesian proposals,
            the baseline's and the goal's IK), ``forecast_s``, ``refine_s`` (all refinement and
            certification), ``stop_s`` (the stopping trajectory: the contingency re-certified, or a new
            stop), ``total_s``.
        obstacles: (34, N, 4) the obstacles planned against (observed + forecast).
        candidate: index of the chosen proposal among the ``n_samples``.
        proposal_clipped: the chosen proposal had joints outside the position limits and was
            clipped to them (explicitly, before refinement).
        history_rows: rows of ``Observation.joints_before`` the refinement and the certificate saw
            before row 0 (``Planner(history_steps=...)``); ``refine_result.q`` has that many rows more
            than ``q``, and certificate times are shifted by it.
        forecast: the forecast the obstacles came from (``"committed"``, ``"library"``, ``"bounded"``, ...;
            with ``Planner(forecast="auto")`` the one it chose for this observation).
        reachable: the stricter check (:class:`~hybrid_planner.reachability.ReachableCheck`): is the plan
            safe against *anything* the other arm can do within its datasheet limits over the next
            ``Planner(reachable_steps=...)`` steps (sphere model)? Computed on first access (about
            5 ms, not part of the call's latency), then kept; None where it cannot be computed (the
            other arm's placement not recognised, or the check off).
        reachable_safe: ``reachable.safe`` (None where ``reachable`` is None).
        out_of_time: the deadline ended the search; the result is the best found by then.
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
    forecast: str = ""
    out_of_time: bool = False
    _reachable_fn: Callable[[], ReachableCheck | None] | None = field(default=None, repr=False, compare=False)

    @functools.cached_property
    def reachable(self) -> ReachableCheck | None:
        """The :class:`~hybrid_planner.reachability.ReachableCheck` of ``q`` (computed once, on first access)."""
        return None if self._reachable_fn is None else self._reachable_fn()

    @property
    def reachable_safe(self) -> bool | None:
        """Safe against anything the other arm can do within its limits over the checked steps (or None)."""
        r = self.reachable
        return None if r is None else r.safe

    @property
    def safe(self) -> bool:
        """Collision-free against the forecast and within the limits (the target may be missed)."""
        return bool(self.certificate is not None and self.certificate.safe)

    def __str__(self) -> str:
        """A one-screen summary for people (``print(result)``); :meth:`summary` gives the same as a dict."""
        import textwrap

        def yes(b) -> str:
            return "yes" if b else "no"

        c = self.certificate
        lines = [f"PlanResult: {self.status} — {self.q.shape[0]} x {self.q.shape[1]} joint plan"]
        if c is None:
            lines.append("  safe: no, certified: no (no finite proposal to check)")
        else:
            lines.append(f"  certified: {yes(self.certified)} (collision-free with margin, within limits, target reached)")
            lines.append(f"  safe: {yes(self.safe)} (collision-free and within limits; the target may be missed)")
            under, *rest = c.summary_lines()
            lines += textwrap.wrap(under[len("under: "):], 100, initial_indent="  under: ", subsequent_indent="    ")[:4]
            measured = [x for x in rest if not x.startswith("not met: ")]
            lines += ["  " + x for x in measured]
            if c.reasons:
                lines.append("  not met: " + "; ".join(c.reasons)[:200])
        lines.append(f"  forecast: {self.forecast or '-'}")
        if "reachable" in self.__dict__:  # computed already (printing never triggers the check)
            r = self.reachable
            lines.append(f"  reachable_safe: {'-' if r is None else yes(r.safe)} (against anything the other arm can "
                         f"do within its limits)")
        else:
            lines.append("  reachable_safe: not computed yet (result.reachable_safe checks it, about 5 ms)")
        order = ("diffusion_s", "ik_s", "forecast_s", "refine_s", "stop_s")
        stages = [k for k in order if k in self.timings] + [k for k in self.timings if k not in order + ("total_s",)]
        lines.append("  time (ms): " + ", ".join(f"{k[:-2] if k.endswith('_s') else k} {self.timings[k] * 1e3:.1f}"
                                                 for k in stages)
                     + (f"; total {self.timings['total_s'] * 1e3:.1f}" if "total_s" in self.timings else ""))
        lines.append(f"  out of time: {yes(self.out_of_time)}"
                     + ("; proposal clipped to the joint limits" if self.proposal_clipped else ""))
        lines += textwrap.wrap(self.message, 100, initial_indent="  message: ", subsequent_indent="    ")[:2]
        return "\n".join(lines)

    def summary(self) -> dict:
        return {"status": self.status, "certified": self.certified, "safe": self.safe, "message": self.message,
                "forecast": self.forecast, "reachable_safe": self.reachable_safe, "out_of_time": self.out_of_time,
                "assumption": None if self.certificate is None or self.certificate.assumption is None
                else str(self.certificate.assumption),
                "timings": dict(self.timings), "candidate": self.candidate, "proposal_clipped": self.proposal_clipped,
                "refine": None if self.refine_result is None else self.refine_result.summary()}


# ============================================================================ planner
@functools.lru_cache(maxsize=1)
def _threadpool_controller():
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def _blas_threads(n: int | None):
    """A context in which BLAS runs on ``n`` threads (restored after); a no-op for None."""
    import contextlib

    if n is None:
        return contextlib.nullcontext()
    return _threadpool_controller().limit(limits=int(n), user_api="blas")


class _TorchThreads:
    """Within the block torch runs on ``n`` threads (restored after); a no-op without torch or n None."""

    def __init__(self, n: int | None):
        self.n = n
        self._torch = None
        self._before = None

    def __enter__(self):
        import sys

        torch = sys.modules.get("torch")
        if self.n is not None and torch is not None:
            self._torch, self._before = torch, torch.get_num_threads()
            if self._before != self.n:
                torch.set_num_threads(self.n)
        return self

    def __exit__(self, *exc):
        if self._torch is not None and self._before != self.n:
            self._torch.set_num_threads(self._before)


def load_named_policy(name: str) -> Policy:
    """The proposal source called ``name`` (one of :data:`POLICY_NAMES`): ``"linear"`` is a
    :class:`LinearInterpolationPolicy`, the others are shipped diffusion checkpoints
    (:func:`hybrid_planner.policies.load_policy`; :class:`PolicyNotAvailableError` says why one is not available)."""
    if name not in POLICY_NAMES:
        raise _policy_error(name)
    if name == "linear":
        return LinearInterpolationPolicy()
    try:
        from .policies import load_policy
    except ImportError as exc:
        raise PolicyNotAvailableError(
            f"the diffusion policies need torch (hybrid_planner.policies: {exc}); pip install 'hybrid-planner[torch]', "
            f"or plan with policy='linear'") from None
    try:
        return load_policy(name)
    except (FileNotFoundError, ImportError, OSError) as exc:
        raise PolicyNotAvailableError(
            f"the policy {name!r} is not available ({exc}); plan with policy='linear' or another of {POLICY_NAMES}") from None


_POLICY_HINT = ("or pass a policy object: LinearInterpolationPolicy(), a checkpoint of your own with "
                "hybrid_planner.policies.load_policy(name, path=FOLDER), or any object with "
                "sample(history, n, generator) returning a hybrid_planner.policy_api.Proposal or (n, 34, 7) joints "
                "(a hybrid_planner.policy_api.Policy)")


def _policy_error(policy) -> InputError:
    """The error for a ``policy`` that :class:`Planner` cannot use: the valid names and a hint."""
    import difflib
    from pathlib import Path

    from .errors import UnknownNameError

    names = ", ".join(map(repr, POLICY_NAMES))
    if isinstance(policy, str):
        close = difflib.get_close_matches(policy.lower().replace("_", "-").replace(" ", "-"), POLICY_NAMES, n=1)
        if close and close[0] != policy:
            hint = f"did you mean {close[0]!r}? "
        elif policy.endswith((".safetensors", ".json", ".pt")) or Path(policy).exists():
            return UnknownNameError("policy", f"{policy!r} is not a policy name (valid names: {names}); to plan with a "
                                              f"checkpoint folder, pass hybrid_planner.policies.load_policy(name, "
                                              f"path={policy!r})")
        else:
            hint = ""
        return UnknownNameError("policy", f"unknown policy {policy!r}; valid names: {names}; {hint}{_POLICY_HINT}")
    if isinstance(policy, type):
        return InputError("policy", f"got the class {policy.__name__}, not an instance: pass {policy.__name__}(), "
                                    f"or one of the names {names}")
    return InputError("policy", f"{type(policy).__name__} has no sample(history, n, generator); pass one of the names "
                                f"{names}, {_POLICY_HINT}")


def load_default_policy() -> Policy:
    """:data:`DEFAULT_POLICY` (see :func:`load_named_policy`)."""
    return load_named_policy(DEFAULT_POLICY)


def _certificate_status(cert: Certificate) -> str:
    if cert.certified:
        return "certified"
    if not cert.collision_free:
        return "uncertified_collision"
    if not cert.within_limits:
        return "uncertified_limits"
    return "uncertified_target"


def _describe(f, name: str) -> str:
    """The assumption a forecast makes about the other robot, in words (its ``describe()``)."""
    describe = getattr(f, "describe", None)
    return describe() if callable(describe) else f"it moves as the custom forecast {name!r} predicts"


_AUTO_KEYS = ("library", "bounded", "committed")


def _auto_settings(key: str) -> tuple[str, ...]:
    """The settings ``Planner(forecast="auto", forecast_kwargs={key: {...}})`` accepts for ``key``."""
    import dataclasses

    from .motion_library import MotionLibraryForecast

    cls = {"library": MotionLibraryForecast, "bounded": BoundedForecast, "committed": CommittedPlanForecast}[key]
    names = tuple(f.name for f in dataclasses.fields(cls) if f.init and f.name not in ("library", "plan"))
    return names + (("hold_out_split",) if key == "library" else ())


class Planner:
    """Propose, forecast, refine, certify — within a deadline.

    Args:
        policy: a :class:`~hybrid_planner.policy_api.Policy` (``sample(history, n, generator)`` returning
            a :class:`~hybrid_planner.policy_api.Proposal` or an ``(n, 34, 7)`` ndarray; ``uses_torch``,
            default False; see the module docstring), a name of :data:`POLICY_NAMES`
            (``"linear"``, ``"joint-transformer"``, ...), or None for
            :data:`DEFAULT_POLICY` (raises :class:`PolicyNotAvailableError` when a named checkpoint is
            not installed).
        refine: True (default :class:`~hybrid_planner.refine.RefineConfig`), False (certify only), or
            a ``RefineConfig``.
        forecast: ``"auto"`` (default: per call the best the observation allows — ``"committed"`` when
            ``Observation.other_plan`` is given, else ``"library"`` when the other arm stands where the
            shipped recordings of it can be placed, else ``"bounded"``; ``PlanResult.forecast`` says
            which), one of :data:`~hybrid_planner.forecast.FORECAST_NAMES` (``"oracle"`` needs
            ``Observation.ghost_future``, ``"committed"`` needs ``Observation.other_plan``) or a
            :class:`~hybrid_planner.forecast.Forecast`.
        n_samples: proposals drawn per call (in one batched ``sample`` call); they are refined in
            order until one is certified.
        select: ``"order"`` (default: the order drawn) or ``"score"`` (best-of-N: best score first,
            :func:`hybrid_planner.proposal_scoring.score_proposals` against this call's obstacles over
            the receding horizon; ``timings["score_s"]`` its cost). With ``refine=False`` the
            best-scored proposal is certified first and executed unless a later one ranks higher.
        top_k: with ``select="score"``, refine at most this many of the best (None: all, while the
            deadline allows).
        seed: the policy's sampling seed (the same observation gives the same plan, deadline permitting).
        target_mode: ``"pose"`` (the QP reaches the target pose, linearised; a blocked end gets a
            collision-aware IK goal inside the refinement) or ``"ik"`` (collision-aware IK against the
            obstacles at the last step, seeded at the proposal's end; the QP's last step equals it).
        static_obstacles: (N, 4) world spheres that never move (added to the ghost), or None.
        hold_steps: steps after the phase (>= 0) during which the plan's last configuration must stay
            clear of the forecast ghost: the arm waits there until the next phase's first plan moves it
            (:func:`~hybrid_planner.forecast.with_terminal_hold`). The oracle and committed forecasts
            need rows after the phase for it; missing rows repeat the last one given.
        history_steps: up to this many rows of ``Observation.joints_before`` (0..3) are prepended to
            the refinement's fixed prefix while fewer than 3 steps of the phase were executed, so the
            velocity, acceleration and jerk rows that span the phase handover are measured from where
            the arm really came from instead of from rest. The refine result and certificate then
            cover those rows too (``PlanResult.history_rows`` says how many); ``q`` never does.
        forecast_kwargs: settings for a forecast given by name; with ``"auto"``, a dict per forecast it
            may choose (keys ``"library"``, ``"bounded"``, ``"committed"``).
        deadline_s: wall-clock budget of one call (s, in (0, 10]; None: no budget, results then do not
            depend on the machine's speed). Anytime: the refinement returns the best iterate when the
            budget ends (:data:`STOP_RESERVE_S` of it is kept back, and it always gets at least
            :data:`MIN_REFINE_S`); when nothing safe was found, the plan is a verified stopping trajectory
            (status ``"fallback_stop"``). The stages before the refinement are budgeted too: when the
            policy's usual cost would end after the refinement's share, the proposal is the braking
            trajectory instead, and with ``"auto"`` the ``bounded`` forecast replaces the motion library
            when the library's usual cost would (the message says so, ``out_of_time`` is set).
        reachable_steps: steps (0..8) over which ``PlanResult.reachable_safe`` is checked (0: off).
        horizon_steps: receding horizon (1..33, or None for the whole phase): clearance against the
            forecast is enforced and certified from the current step ``t`` to step ``t + horizon_steps``
            only. The plan is replanned every few steps long before its far end is reached, and a
            forecast seconds ahead is a guess; the certificate's assumption states the steps covered.
        torch_threads: torch threads for the policy's sampling (restored afterwards; batch-1 sampling
            is fastest on 1); None leaves torch's setting alone.
        blas_threads: BLAS threads (numpy's OpenBLAS, through ``threadpoolctl``) within a call
            (restored afterwards); None leaves them alone. The motion library's nearest-neighbour
            search is a few small matrix products: on 2 busy cores OpenBLAS's default 2 threads made
            it about 4x slower than 1 (43 vs 11 ms of CPU per call).
        stop_extension_s: seconds (0..1) past the deadline that the verified stop may take when nothing
            safe was found by then (default 0: the deadline is the call's bound; otherwise the bound is
            ``deadline_s + stop_extension_s``, spent only on calls that would otherwise return no safe plan).
        contingency: keep what :meth:`prepare_next` needs to plan the stop the next call may need
            (:mod:`hybrid_planner.contingency`), and let a call that finds nothing safe in time use
            the one planned for it. False: every stop is searched for by the call that needs it.
        planned_stop_reserve_s: on a call with such a planned stop, this much of the deadline (s, 0..1)
            is kept back from the search to re-check the stop and, when this call's forecast has moved
            into it, to refine it (default :data:`PLANNED_STOP_RESERVE_S`; at least the stop reserve
            is always kept). Only with ``planned_stop_first=False``: by default the stop is re-checked
            before the search instead.
        mend_extension_s: seconds (0..1) past the deadline that re-checking the stop :meth:`prepare_next`
            planned and refining it clear may take, on the rare call where the search found nothing safe
            (the refinement runs only where this call's forecast moved into that stop) (the call's one way left to a verified stop; default
            :data:`MEND_EXTENSION_S`, so such a call may take up to ``deadline_s + mend_extension_s``). At
            least ``stop_extension_s``.
        stop_reserve_s: on every call, this much of the deadline (s, 0..1, at most half the deadline)
            is kept back from the search for a stop when nothing safe was found (default None:
            :data:`STOP_RESERVE_S`, at most a quarter of the deadline).
        stop_first_s: on a call under a deadline with no stop planned for it (a phase start, where the
            arm is at rest; a call after an unsafe plan), verify the stop before the search: braking
            (holding) when it is clear of the forecast (a check of a few ms), else refined clear within
            this many seconds (0..1); a call whose search finds nothing safe returns that stop. None: off
            (the stop is searched for after the search; ``planned_stop_first`` is then off too).
            Default :data:`STOP_FIRST_S`.
        stop_first_extends: the time the stop verified first took is added to the call's deadline, so the
            search keeps its whole budget (default; a call with no stop planned for it may then take up to
            ``deadline_s + stop_first_s``, and takes a few ms longer where braking is clear). False: the
            stop comes out of the search's budget.
        planned_stop_first: on a call with a stop planned for it, re-check (and mend) that stop before the
            search as well, within ``stop_first_s`` (extending the deadline likewise), instead of keeping
            ``planned_stop_reserve_s`` back from the search for it afterwards (default True; tuned on the
            validation sets, docs/refinement.md → Session 10: half the fallback stops, mean final error
            7.4–12.0 -> 4.8–5.8 mm, plan ms p99 67 -> 80). False: session 9's reserve and mend extension.
        resume_s: :meth:`resume`'s budget (s, in (0, 1]; default :data:`DEFAULT_RESUME_S`).
        robot, spheres: the robot and its sphere model (default the Panda's).
    """

    def __init__(self, policy: Policy | str | None = None, refine: bool | RefineConfig = True,
                 forecast: str | Forecast = "auto", *,
                 n_samples: int = 1, seed: int = 0, target_mode: str = "pose",
                 static_obstacles: ArrayLike | None = None,
                 hold_steps: int = 1, history_steps: int = 3, forecast_kwargs: dict | None = None,
                 deadline_s: float | None = DEFAULT_DEADLINE_S, reachable_steps: int = 1,
                 horizon_steps: int | None = DEFAULT_HORIZON_STEPS, torch_threads: int | None = 1,
                 blas_threads: int | None = 1, stop_extension_s: float = 0.0, contingency: bool = True,
                 planned_stop_reserve_s: float = PLANNED_STOP_RESERVE_S, stop_reserve_s: float | None = None,
                 mend_extension_s: float = MEND_EXTENSION_S, stop_first_s: float | None = STOP_FIRST_S,
                 stop_first_extends: bool = True, planned_stop_first: bool = True,
                 robot: RobotModel | None = None, spheres: SphereModel | None = None, select: str = "order",
                 top_k: int | None = None, resume_s: float = DEFAULT_RESUME_S):
        t_init = time.perf_counter()
        self.policy = _check_policy(load_default_policy() if policy is None
                                    else load_named_policy(policy) if isinstance(policy, str) else policy)
        cfg, self.refine_enabled = _check_refine(refine)
        self.refine_config = cfg
        self.forecast, self.forecast_kwargs = _check_forecast(forecast, forecast_kwargs)
        self._forecast_obj = (None if forecast in ("oracle", "committed", "auto")
                              else make_forecast(forecast, **self.forecast_kwargs))
        self._library = None  # "auto": the motion-library forecast (False: no recordings installed)
        self._bounded = BoundedForecast(**self.forecast_kwargs.get("bounded", {})) if forecast == "auto" else None
        from .policies.config import MAX_SAMPLES

        self.n_samples = check_cap("n_samples", check_positive_int("n_samples", n_samples), "MAX_SAMPLES", MAX_SAMPLES,
                                   "proposals per call")
        self.seed = check_int_in("seed", seed, 0, 2**63 - 1)
        self.select = check_choice("select", select, ("order", "score"))  # proposal_scoring.SELECT_MODES
        self.top_k = None if top_k is None else check_positive_int("top_k", top_k)
        self.target_mode = check_choice("target_mode", target_mode, ("pose", "ik"))
        self.hold_steps = check_int_in("hold_steps", hold_steps, 0, 34)
        self.history_steps = check_int_in("history_steps", history_steps, 0, 3)
        self.deadline_s = None if deadline_s is None else check_seconds("deadline_s", deadline_s, 0.0, 10.0, lo_open=True,
                                                                        note=" or None (no deadline)")
        self.reachable_steps = check_int_in("reachable_steps", reachable_steps, 0, 8, " (0: off)")
        self.horizon_steps = None if horizon_steps is None else check_int_in(
            "horizon_steps", horizon_steps, 1, STEPS_PER_PHASE - 1, " or None (the whole phase)")
        self.torch_threads = None if torch_threads is None else check_positive_int("torch_threads", torch_threads)
        self.blas_threads = None if blas_threads is None else check_positive_int("blas_threads", blas_threads)
        self.stop_extension_s = check_seconds("stop_extension_s", stop_extension_s, 0.0, 1.0)
        if not isinstance(contingency, bool):
            raise InputError("contingency", f"expected True or False, got {contingency!r}")
        self.contingency = contingency
        self.planned_stop_reserve_s = check_seconds("planned_stop_reserve_s", planned_stop_reserve_s, 0.0, 1.0)
        self.mend_extension_s = check_seconds("mend_extension_s", mend_extension_s, 0.0, 1.0)
        self.stop_reserve_s = None if stop_reserve_s is None else check_seconds(
            "stop_reserve_s", stop_reserve_s, 0.0, 1.0, note=" or None (the default)")
        self.stop_first_s = None if stop_first_s is None else check_seconds(
            "stop_first_s", stop_first_s, 0.0, 1.0, note=" or None (off)")
        if not isinstance(stop_first_extends, bool):
            raise InputError("stop_first_extends", f"expected True or False, got {stop_first_extends!r}")
        self.stop_first_extends = stop_first_extends
        if not isinstance(planned_stop_first, bool):
            raise InputError("planned_stop_first", f"expected True or False, got {planned_stop_first!r}")
        self.planned_stop_first = planned_stop_first
        self.resume_s = check_seconds("resume_s", resume_s, 0.0, 1.0, lo_open=True)
        self._contingency: Contingency | None = None  # the stop prepare_next() planned, for the next call
        #: what prepare_next() plans it from: (hist, plan q, t, target, obstacles)
        self._pending: tuple[np.ndarray, np.ndarray, int, np.ndarray, np.ndarray] | None = None
        self.static_obstacles: np.ndarray | None = None
        if static_obstacles is not None:
            so = as_array("static_obstacles", static_obstacles, (None, 4))
            if np.any(so[:, 3] < 0):
                raise OutOfRangeError("static_obstacles", "radii must be >= 0 m")
            self.static_obstacles = so.copy()
        self.refiner: Refiner = get_refiner(cfg, robot, spheres)
        self._arc: np.ndarray | None = None
        self._ghost_seed: np.ndarray | None = None  # the other arm's last joint estimate: a seed for the next fit
        self._stage_costs = _StageCosts()
        if forecast == "auto":  # build the library now (about 1 s), so that no plan() call pays for it
            self._library_forecast()
        #: seconds this constructor took (loading the policy, building the motion library); see warmup()
        self.init_s = time.perf_counter() - t_init
        #: what :meth:`warmup` measured (None until it ran)
        self.warmup_timings: dict | None = None

    def reset(self) -> None:
        """Start of a phase (the evaluation's :class:`~hybrid_planner.evaluation.planners.PlannerAdapter`
        calls it before each one): forget the contingency the last call planned (:mod:`hybrid_planner.contingency`).
        A plan depends on its observation and, only through that contingency, on the previous call of
        the same phase."""
        self._contingency = self._pending = None

    def warmup(self, obs: Observation | None = None) -> dict:
        """Pay the cold start now instead of in the first :meth:`plan` call, and say what it cost.

        The constructor already loaded the policy and built the motion library (``init_s``); this
        plans once — compiling the refinement's numba kernels (several seconds without numba's cache),
        and running the policy's first, slow sample — and runs the reachable-set check once
        (compiled on first use). Results do not change: a plan depends only on its observation.

        Args:
            obs: the observation to plan once (default: a small one built here, the arm and the other
                Panda at home, ``mirror_x`` 1 m away, a target in the pick area).

        Returns:
            seconds (also kept as ``self.warmup_timings``): ``init_s`` (the constructor), ``plan_s``
            (the first plan), ``reachable_s`` (the first reachable-set check), ``total_s`` (their sum:
            the cold cost a first ``plan()`` would otherwise have hidden).
        """
        t0 = time.perf_counter()
        if obs is None:
            from .scenes import get_scene, sample_target

            area = get_scene("collision_avoidance").pick_area
            target = sample_target(area, np.random.default_rng(0))
            obs = Observation.from_state(HOME_Q, target, HOME_Q, placement="mirror_x", robot=self.refiner.robot)
            if self.forecast in ("oracle", "committed"):  # the forecasts that need the other arm's future
                still = np.repeat(obs.ghost_spheres[-1:], STEPS_PER_PHASE + self.hold_steps, axis=0)
                obs = replace(obs, ghost_future=still) if self.forecast == "oracle" else replace(obs, other_plan=still)
        elif not isinstance(obs, Observation):
            raise InputError("obs", f"expected an Observation or None, got {type(obs).__name__}")
        from .refinement._kernels import warm_kernels

        warm_kernels()  # both narrowphase kernels: which one a call needs depends on its obstacles
        seed, contingency, pending = self._ghost_seed, self._contingency, self._pending
        res = self.plan(obs)
        t2 = time.perf_counter()
        _ = res.reachable
        t3 = time.perf_counter()
        self._ghost_seed, self._contingency, self._pending = seed, contingency, pending  # the warm-up leaves no trace in later plans
        out = {"init_s": self.init_s, "plan_s": t2 - t0, "reachable_s": t3 - t2, "total_s": self.init_s + t3 - t0}
        self.warmup_timings = out
        return dict(out)

    # ------------------------------------------------------------------ pieces
    def _proposals(self, obs: Observation, timings: dict) -> np.ndarray:
        """(n_samples, 34, 7) rad proposals of the policy for ``obs``; its ``sample_time_s`` and
        ``ik_time_s`` go to ``timings["diffusion_s"]`` / ``timings["ik_s"]`` (unknown: the call's wall
        time less the IK's, and 0)."""
        t0 = time.perf_counter()
        with _TorchThreads(self.torch_threads):
            out = self.policy.sample(obs.history.copy(), self.n_samples, make_generator(self.policy, self.seed))
        elapsed = time.perf_counter() - t0
        proposal = as_proposal(out)
        props = proposal_joints(proposal)
        ik_s = proposal.ik_time_s or 0.0
        sample_s = proposal.sample_time_s
        timings["diffusion_s"] = sample_s if sample_s is not None else max(0.0, elapsed - ik_s)
        timings["ik_s"] += ik_s
        return props

    def _proposals_in_time(self, obs: Observation, timings: dict, executed: np.ndarray, h: int,
                           until_t) -> tuple[np.ndarray, str | None]:
        """The policy's proposals, or — when its usual cost would end after ``until_t`` (perf_counter
        s; None: no budget) — the braking proposal (:func:`~hybrid_planner.refinement.stopping.braking_proposal`
        from ``executed``, its ``h`` history rows dropped) and a note saying so."""
        if until_t is not None and time.perf_counter() + self._stage_costs("proposal") > until_t:
            from .refinement.stopping import braking_proposal

            cfg = self.refiner.config
            stop = braking_proposal(executed, h + STEPS_PER_PHASE, cfg.limits, cfg.dt)[h:]
            return stop[None], (f"the policy was not run: its usual {self._stage_costs('proposal') * 1e3:.0f} ms "
                                f"do not fit the deadline, so the proposal brakes along the current motion")
        t0 = time.perf_counter()
        props = self._proposals(obs, timings)
        self._stage_costs.note("proposal", time.perf_counter() - t0)
        return props, None

    def _library_forecast(self):
        """The motion-library forecast for ``"auto"`` (built once; None where no recordings are installed)."""
        if self._library is None:
            from .motion_library import MotionLibraryForecast

            try:
                self._library = MotionLibraryForecast.default(**self.forecast_kwargs.get("library", {}))
            except (FileNotFoundError, ImportError, OSError):
                self._library = False
        return self._library or None

    def _placement(self, observed_now) -> np.ndarray | None:
        """(4, 4) placement of the other arm if it is recognised (explicit library setting or detected), else None."""
        from .motion_library import detect_placement
        from .robot.mesh_distance import placement_matrix

        kw = self.forecast_kwargs.get("library", {}) if self.forecast == "auto" else self.forecast_kwargs
        placement, x_offset = kw.get("placement", "auto"), float(kw.get("x_offset", 1.0))
        if not (isinstance(placement, str) and placement == "auto"):
            return placement_matrix(placement, x_offset)
        if observed_now.shape[0] != N_SPHERES:
            return None
        name = detect_placement(observed_now, x_offset=x_offset)
        return None if name is None else placement_matrix(name, x_offset)

    def _choose_forecast(self, obs: Observation, until_t=None, notes: list | None = None):
        """The forecast for this call and its name. ``until_t`` (perf_counter s, or None): with ``"auto"``,
        the motion library is replaced by the ``bounded`` forecast when its usual cost would end after
        it, and ``notes`` gets a line saying so."""
        need = STEPS_PER_PHASE + self.hold_steps
        if self.forecast == "oracle":
            if obs.ghost_future is None:
                raise InputError("forecast", "the oracle forecast needs Observation.ghost_future (evaluation only)")
            return make_forecast("oracle", truth=_pad_rows(obs.ghost_future, need)), "oracle"
        if self.forecast == "committed" or (self.forecast == "auto" and obs.other_plan is not None):
            if obs.other_plan is None:
                raise InputError("forecast", "the committed forecast needs Observation.other_plan (the other arm's plan)")
            kw = self.forecast_kwargs.get("committed", {}) if self.forecast == "auto" else self.forecast_kwargs
            return make_forecast("committed", truth=_pad_rows(obs.other_plan, need), **kw), "committed"
        if self.forecast == "auto":
            lib = self._library_forecast()
            if lib is None:
                return self._bounded, "bounded"
            # the budget first: the library's estimate includes recognising the other arm's placement
            if until_t is not None and time.perf_counter() + self._stage_costs("library") > until_t:
                if notes is not None:
                    notes.append(f"the bounded forecast instead of the motion library: its usual "
                                 f"{self._stage_costs('library') * 1e3:.0f} ms do not fit the deadline")
                return self._bounded, "bounded"
            if self._placement(obs.ghost_spheres[-1]) is not None:
                return lib, "library"
            return self._bounded, "bounded"
        f = self._forecast_obj
        return f, getattr(f, "name", type(f).__name__)

    def _obstacles(self, obs: Observation, until_t=None, notes: list | None = None) -> tuple[np.ndarray, Forecast, str]:
        """(34, N, 4) obstacles of this call (observed rows, forecast, terminal hold, static spheres),
        the forecast and its name (``until_t``, ``notes``: see :meth:`_choose_forecast`)."""
        t0 = time.perf_counter()
        f, name = self._choose_forecast(obs, until_t, notes)
        before = obs.ghost_before if (obs.ghost_before is not None and name not in ("oracle", "committed")) else None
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
        if name == "library":
            self._stage_costs.note("library", time.perf_counter() - t0)
        return ghost, f, name

    @staticmethod
    def _with_history_rows(obstacles: np.ndarray, h: int) -> np.ndarray:
        """``obstacles`` (34, N, 4) with ``h`` rows in front for the history rows the refinement sees first
        (fixed; their obstacle rows are never checked): the first row repeated."""
        return np.concatenate([np.repeat(obstacles[:1], h, axis=0), obstacles]) if h else obstacles

    def _until(self, t: int) -> int | None:
        """The last phase step whose clearance is enforced (None: the phase's last, with its hold)."""
        return covered_until(t, self.horizon_steps)

    def _assumption(self, f, name: str, t: int) -> SafetyAssumption:
        cfg = self.refiner.config
        until = self._until(t)
        return SafetyAssumption(name, _describe(f, name), t, STEPS_PER_PHASE - 1 if until is None else until,
                                self.hold_steps if until is None else 0, cfg.margin_m, cfg.path_margin_m,
                                getattr(f, "between_steps", STRAIGHT_LINES))

    def _reachable_covers(self, obs: Observation) -> np.ndarray | None:
        """(k, N, 4) covers of everything the other arm can reach within its datasheet limits over the
        next ``reachable_steps`` steps (:func:`~hybrid_planner.reachability.reachable_covers`), or None
        where they cannot be computed (no recognised placement, or spheres no configuration explains)."""
        from .reachability import JOINT_FIT_TOLERANCE_M, joints_from_spheres, reachable_covers

        k = min(self.reachable_steps, STEPS_PER_PHASE - 1 - obs.t)
        if k < 1 or obs.ghost_spheres.shape[1] != N_SPHERES:
            return None
        M = self._placement(obs.ghost_spheres[-1])
        if M is None:
            return None
        # the previous call's estimate only seeds the fit (the fit is verified by its residual)
        seeds = None if self._ghost_seed is None else np.vstack([self._ghost_seed, HOME_Q])
        q_now, res = joints_from_spheres(obs.ghost_spheres[-1], M, seeds=seeds)
        if res > JOINT_FIT_TOLERANCE_M and seeds is not None:
            q_now, res = joints_from_spheres(obs.ghost_spheres[-1], M)
        if res > JOINT_FIT_TOLERANCE_M:
            return None
        self._ghost_seed = q_now
        prev = obs.ghost_spheres[-2] if obs.t >= 1 else (obs.ghost_before[-1] if obs.ghost_before is not None
                                                         and obs.ghost_before.shape[0] else None)
        q_before: np.ndarray | None = None
        if prev is not None:
            q_before, res_b = joints_from_spheres(prev, M, seeds=q_now[None])
            if res_b > JOINT_FIT_TOLERANCE_M:
                q_before = None  # velocity unknown: the velocity limit alone bounds the motion
        if self._arc is None:
            from .refinement.geometry import arc_length_coefficients

            self._arc = arc_length_coefficients(self.refiner.robot, load_sphere_model("panda"))
        covers = reachable_covers(q_now, q_before, k, M, arc=self._arc)
        if self.static_obstacles is not None and self.static_obstacles.shape[0]:
            covers = np.concatenate([covers, np.broadcast_to(self.static_obstacles, (k,) + self.static_obstacles.shape)],
                                    axis=1)
        return covers

    def _reachable(self, obs: Observation, q: np.ndarray):
        """The :class:`~hybrid_planner.reachability.ReachableCheck` of plan ``q (34, 7)``, or None."""
        from .reachability import ReachableCheck, reachable_check

        t0 = time.perf_counter()
        covers = self._reachable_covers(obs)
        if covers is None:
            return None
        safe, lb = reachable_check(self.refiner.geometry, q, obs.t + 1, covers)
        k = covers.shape[0]
        return ReachableCheck(safe, k, lb, f"the other arm is the shipped Panda (sphere model), placed as recognised, "
                                           f"within its datasheet velocity, acceleration and position limits, over "
                                           f"steps {obs.t}..{obs.t + k}", time.perf_counter() - t0)

    def _stop(self, call: "_Call", deadline, start: np.ndarray | None = None):
        """A stopping trajectory refined with no target from ``start`` ((h + 34, 7) rad, history rows
        first; default: braking along the current motion), and its certificate against the target
        (honestly: a stop never reaches it)."""
        if start is None:
            from .refinement.stopping import braking_proposal

            cfg = self.refiner.config
            start = braking_proposal(call.executed, call.h + STEPS_PER_PHASE, cfg.limits, cfg.dt)
        lim = self.refiner.robot.limits  # measured rows may be a hair past a joint stop (the simulator's): the
        start = np.clip(start, lim.q_min, lim.q_max)  # search clips its proposals the same way (_candidate)
        rr = self.refiner.refine(start, call.obst_x, q_executed=call.executed, deadline=deadline,
                                 collision_horizon=call.until)
        cert = self.refiner.certify(rr.q, call.obst_x, n_fixed=call.executed.shape[0], target_pose=call.obs.target,
                                    collision_horizon=call.until, deadline=deadline)
        return rr, cert

    # ------------------------------------------------------------------ plan
    def plan(self, obs: Observation) -> PlanResult:
        """Plan the rest of the phase from ``obs`` (an :class:`Observation`)."""
        if not isinstance(obs, Observation):
            raise InputError("obs", f"expected an Observation, got {type(obs).__name__}")
        with _blas_threads(self.blas_threads):
            return self._plan(obs)

    def _plan(self, obs: Observation) -> PlanResult:
        call = self._prepare(obs, time.perf_counter())
        planned = self._applicable_contingency(obs)
        early = None  # planned_stop_first: the planned stop verified (mended) before the search
        if (planned is not None and self.planned_stop_first and self.stop_first_s is not None and self.refine_enabled
                and call.soft is not None and call.hard is not None):
            t0 = time.perf_counter()
            early = self._verify_planned(call, planned, min(call.soft, t0 + self.stop_first_s))
            self._extend(call, time.perf_counter() - t0)
        elif planned is not None and call.soft is not None and call.hard is not None:
            # keep time to re-check (and mend) the planned stop
            now_min = min(call.soft, time.perf_counter() + MIN_REFINE_S)  # the refinement's minimum still holds
            call.soft = max(min(call.soft, call.hard - self.planned_stop_reserve_s), now_min)
        first = self._stop_first(call) if planned is None else None
        best, out_of_time = self._search(call)
        if best is None:
            call.timings["total_s"] = time.perf_counter() - call.t_start
            q = np.vstack([obs.joints, np.repeat(obs.joints[-1:], STEPS_PER_PHASE - call.n_fixed, axis=0)])
            return PlanResult(q, "proposal_failed", False, "the policy returned no finite proposal", None, None, None,
                              call.timings, call.obstacles, forecast=call.forecast_name)
        if self.refine_enabled and not best.certificate.safe and call.n_fixed < STEPS_PER_PHASE:
            if first is not None and first[1].safe:
                best = self._stop_candidate(best, first, "verified before the search")
            else:  # the planned stop (verified before the search, or now), else a new stop
                best = (self._planned_candidate(best, planned, early) if early is not None and planned is not None
                        else self._planned_stop(call, best, planned))
                if not best.certificate.safe and (call.hard is None
                                                  or time.perf_counter() < call.hard + self.stop_extension_s):
                    # (with no time left a stop could not be checked: none); warm-started from the first try
                    best = self._fallback_stop(call, best, None if first is None else first[0].q)
        self._keep_for_contingency(call, best)
        return self._result(call, best, out_of_time)

    def _prepare(self, obs: Observation, t_start: float, deadline_s: float | None = None,
                 resume_try: bool = False) -> "_Call":
        """Everything a call needs before its proposals are refined: budget, history, proposals, obstacles.

        ``deadline_s`` replaces the planner's own for this call (None: ``self.deadline_s``). A
        :meth:`resume` try (``resume_try``) keeps none of it back for a stopping trajectory (it plans no
        stop) and never settles on a provably occupied target (getting closer is what it is for)."""
        self._check_panda_spheres(obs)
        hard: float | None = None
        soft: float | None = None
        deadline = self.deadline_s if deadline_s is None else deadline_s
        if deadline is not None:
            hard = t_start + deadline
            keep = (min(STOP_RESERVE_S, 0.25 * deadline) if self.stop_reserve_s is None
                    else min(self.stop_reserve_s, 0.5 * deadline))
            soft = hard if resume_try else hard - keep
        timings = {"diffusion_s": 0.0, "ik_s": 0.0, "forecast_s": 0.0, "refine_s": 0.0, "stop_s": 0.0,
                   "total_s": 0.0}
        hist = self._history(obs)
        h = hist.shape[0]
        executed = np.vstack([hist, obs.joints]) if h else obs.joints
        props, skipped = self._proposals_in_time(obs, timings, executed, h, soft)
        notes = [] if skipped is None else [skipped]
        t0 = time.perf_counter()
        obstacles, f, fname = self._obstacles(obs, soft, notes)
        timings["forecast_s"] = time.perf_counter() - t0
        obst_x = self._with_history_rows(obstacles, h)
        until = self._until(obs.t)
        if soft is not None and hard is not None:  # (both set, or neither)
            soft = min(max(soft, time.perf_counter() + MIN_REFINE_S), hard)
        return _Call(obs, t_start, hard, soft, timings, notes, hist, executed, props, obstacles, obst_x,
                     None if until is None else h + until, self._assumption(f, fname, obs.t), fname, deadline,
                     False if resume_try else None)

    def _search(self, call: "_Call") -> tuple["_Candidate | None", bool]:
        """The proposals refined (or certified) in order until one is certified or the budget ends:
        the best candidate by certificate rank, and whether the deadline cut the search."""
        best, out_of_time = None, False
        for i, k in enumerate(self._order(call)):
            p = call.proposals[k]
            if i and call.soft is not None and time.perf_counter() >= call.soft:
                return best, True
            cand = self._candidate(call, k, p)
            if cand is None:
                continue
            out_of_time = out_of_time or bool(cand.refine_result is not None and cand.refine_result.out_of_time)
            if best is None or cand.certificate.rank() < best.certificate.rank():
                best = cand
            if cand.certificate.certified:
                break
        return best, out_of_time

    def _order(self, call: "_Call") -> list[int]:
        """The proposals' indices in the order :meth:`_search` tries them: as drawn, or (``select="score"``)
        best score first (:mod:`hybrid_planner.proposal_scoring`), cut to ``top_k``."""
        n = call.proposals.shape[0]
        if self.select == "order" or n == 1:
            return list(range(n))
        from .proposal_scoring import score_proposals, with_executed

        t0 = time.perf_counter()
        q, _ = with_executed(call.proposals, call.executed, call.h, self.refiner.robot.limits)
        sc = score_proposals(self.refiner.geometry, q, call.obst_x, n_fixed=call.h + call.n_fixed,
                             target_pose=call.obs.target, config=self.refiner.config, until=call.until)
        call.timings["score_s"] = time.perf_counter() - t0
        return [int(k) for k in sc.top(self.top_k)]

    def _candidate(self, call: "_Call", k: int, p: np.ndarray) -> "_Candidate | None":
        """Proposal ``k`` with the executed rows filled in, refined (or only certified); None if not finite."""
        obs, lim = call.obs, self.refiner.robot.limits
        prop = p.copy()
        prop[:call.n_fixed] = obs.joints
        if not np.all(np.isfinite(prop)):
            return None
        clipped = bool(np.any(prop < lim.q_min) or np.any(prop > lim.q_max))
        if clipped:  # explicit, reported: diffusion outputs may overshoot a limit by a hair
            prop = np.clip(prop, lim.q_min, lim.q_max)
        prop_x = np.vstack([call.hist, prop]) if call.h else prop
        t0 = time.perf_counter()
        if call.n_fixed == STEPS_PER_PHASE:  # nothing left to plan
            cert = self.refiner.certify(prop_x, call.obst_x, n_fixed=call.h + call.n_fixed - 1, target_pose=obs.target)
            call.timings["refine_s"] += time.perf_counter() - t0
            return _Candidate(prop, prop, None, cert, _certificate_status(cert), "the phase is over; nothing to plan",
                              k, clipped)
        if not self.refine_enabled:
            cert = self.refiner.certify(prop_x, call.obst_x, n_fixed=call.h + call.n_fixed, target_pose=obs.target,
                                        collision_horizon=call.until)
            call.timings["refine_s"] += time.perf_counter() - t0
            return _Candidate(prop, prop, None, cert, _certificate_status(cert),
                              "unrefined proposal: " + ("; ".join(cert.reasons) or "certified"), k, clipped)
        goal_q = self._ik_goal(call, prop) if self.target_mode == "ik" else None
        t0 = time.perf_counter()
        rr = self.refiner.refine(prop_x, call.obst_x, q_executed=call.executed, target_pose=obs.target, goal_q=goal_q,
                                 deadline=call.soft, collision_horizon=call.until,
                                 stop_when_blocked_safe=call.settle_blocked)
        call.timings["refine_s"] += time.perf_counter() - t0
        rr_cert = rr.certificate
        assert rr_cert is not None  # a refinement's result always carries its certificate
        return _Candidate(rr.q[call.h:], prop, rr, rr_cert, rr.status, rr.message, k, clipped)

    def _ik_goal(self, call: "_Call", prop: np.ndarray) -> np.ndarray:
        """``target_mode="ik"``: a collision-aware IK goal seeded at the proposal's end (the closest IK
        solution when none is collision-free; the certificate then says so)."""
        from .robot.ik import solve_ik

        t0 = time.perf_counter()
        obs = call.obs
        ik = solve_ik(obs.target, seed_q=prop[-1], seed=self.seed, robot=self.refiner.robot,
                      sphere_model=self.refiner.spheres, obstacle_spheres=call.obstacles[-1], deadline=call.soft)
        if not ik.success:
            ik = solve_ik(obs.target, seed_q=prop[-1], seed=self.seed, robot=self.refiner.robot, deadline=call.soft)
        call.timings["ik_s"] += time.perf_counter() - t0
        return ik.q

    def _stop_first(self, call: "_Call") -> "tuple[RefineResult, Certificate] | None":
        """``stop_first_s``: on a call under a deadline with nothing planned for it, the stop verified (and,
        when braking is not clear, refined) before the search, within ``stop_first_s`` of the budget."""
        if (self.stop_first_s is None or not self.refine_enabled or call.hard is None or call.soft is None
                or call.n_fixed >= STEPS_PER_PHASE):
            return None
        t0 = time.perf_counter()
        out = self._stop(call, min(call.soft, t0 + self.stop_first_s))
        spent = time.perf_counter() - t0
        call.timings["stop_s"] += spent
        self._extend(call, spent)
        return out

    def _extend(self, call: "_Call", spent: float) -> None:
        """``stop_first_extends``: the call's deadline moved by ``spent`` (s), the time a stop verified before the
        search took, so that the search keeps its budget (the call may end up to ``stop_first_s`` late)."""
        if self.stop_first_extends and call.soft is not None and call.hard is not None:
            call.soft += spent
            call.hard += spent

    def _stop_candidate(self, best: "_Candidate", stop: "tuple[RefineResult, Certificate]", how: str) -> "_Candidate":
        """``best`` replaced by the verified stop ``stop`` (status ``fallback_stop``)."""
        rr_s, cert_s = stop
        h = rr_s.q.shape[0] - STEPS_PER_PHASE
        return best._replace(q=rr_s.q[h:], refine_result=rr_s, certificate=cert_s, status="fallback_stop",
                             message=f"no safe plan found ({best.status}: {best.message}); stopping: braking along "
                                     f"the current motion within the limits, clear of the forecast ({how})")

    def _fallback_stop(self, call: "_Call", best: "_Candidate", start: np.ndarray | None = None) -> "_Candidate":
        """Nothing safe in time: brake along the current motion and hold, verified against the forecast
        (refined from ``start`` ((h + 34, 7) rad) when given, else from braking); the stop replaces
        ``best`` when it is safe, or when it ranks higher (honestly labelled)."""
        t0 = time.perf_counter()
        rr_s, cert_s = self._stop(call, None if call.hard is None else call.hard + self.stop_extension_s, start)
        call.timings["stop_s"] += time.perf_counter() - t0
        if cert_s.safe:
            return self._stop_candidate(best, (rr_s, cert_s), "after the search")
        if cert_s.rank() < best.certificate.rank():
            return best._replace(q=rr_s.q[call.h:], refine_result=rr_s, certificate=cert_s,
                                 status=_certificate_status(cert_s),
                                 message="no safe plan and no safe stop found; the stopping trajectory is the least "
                                         "bad: " + "; ".join(cert_s.reasons))
        return best

    def _applicable_contingency(self, obs: Observation) -> Contingency | None:
        """The stop :meth:`prepare_next` planned for this call, if it applies to ``obs`` (same phase, the
        replan step it was planned for, the plan followed)."""
        c = self._contingency
        if not self.contingency or c is None or not c.applies(obs.t, obs.target, obs.joints):
            return None
        return c

    def _planned_stop(self, call: "_Call", best: "_Candidate", planned: Contingency | None) -> "_Candidate":
        """``best`` replaced by the stop planned for this call when, re-certified against this call's
        forecast, it is safe — a check of a few ms, where a new stop is a search; when the forecast has
        moved into it, the planned stop is refined against this forecast first (a warm start: it is
        usually close)."""
        if planned is None:
            return best
        # the re-check and the mend may run mend_extension_s past the deadline (at least stop_extension_s)
        end = None if call.hard is None else call.hard + max(self.stop_extension_s, self.mend_extension_s)
        return self._planned_candidate(best, planned, self._verify_planned(call, planned, end))

    def _verify_planned(self, call: "_Call", planned: Contingency,
                        end: float | None) -> "tuple[np.ndarray, RefineResult | None, Certificate, str]":
        """The planned stop re-certified against this call's forecast, and refined from it (mended) when it is
        not safe and ``end`` allows: ``(q (34, 7), refine result or None, certificate, how)``."""
        t0 = time.perf_counter()
        q = planned.q.copy()
        q[:call.n_fixed] = call.obs.joints
        qx = np.vstack([call.hist, q]) if call.h else q
        cert = self.refiner.certify(qx, call.obst_x, n_fixed=call.h + call.n_fixed, target_pose=call.obs.target,
                                    collision_horizon=call.until, deadline=end)
        rr: RefineResult | None = None
        how = "re-verified"
        if not cert.safe and (end is None or time.perf_counter() < end):
            rr, cert = self._stop(call, end, start=qx)  # mended: the same stop refinement, warm-started
            q, how = rr.q[call.h:], "refined"
        call.timings["stop_s"] += time.perf_counter() - t0
        return q, rr, cert, how

    @staticmethod
    def _planned_candidate(best: "_Candidate", planned: Contingency,
                           verified: "tuple[np.ndarray, RefineResult | None, Certificate, str]") -> "_Candidate":
        """``best`` replaced by the verified planned stop when it is safe."""
        q, rr, cert, how = verified
        if not cert.safe:
            return best
        return best._replace(q=q, refine_result=rr, certificate=cert, status="fallback_stop",
                             message=f"no safe plan found ({best.status}: {best.message}); stopping as planned at "
                                     f"step {planned.t_made}: braking from step {planned.t_from} along the last plan, "
                                     f"{how} clear of this call's forecast")

    def _keep_for_contingency(self, call: "_Call", best: "_Candidate") -> None:
        """Remember what :meth:`prepare_next` needs to plan this plan's contingency (nothing when the plan
        is not safe: a stop continuing an unsafe plan helps no one)."""
        self._contingency = None
        self._pending = None
        if self.contingency and self.refine_enabled and self.horizon_steps is not None and best.certificate.safe:
            self._pending = (call.hist, np.array(best.q, copy=True), call.obs.t, call.obs.target, call.obst_x)

    @property
    def next_stop(self) -> Contingency | None:
        """The stop :meth:`prepare_next` planned for the next call (a
        :class:`~hybrid_planner.contingency.Contingency`), or None."""
        return self._contingency

    def prepare_next(self, budget_s: float | None = DEFAULT_AHEAD_S) -> float:
        """Plan the stop the next :meth:`plan` call may need, while the arm executes this call's plan.

        A plan is certified until the next replan, ``horizon_steps`` ahead; this plans the
        **contingency** from there (:mod:`hybrid_planner.contingency`: brake along the plan from step
        ``t + horizon_steps``, refined to stay clear of the forecast when braking straight does not).
        The next call of the same phase that finds nothing safe within its deadline re-certifies it
        against its own forecast (a check of a few milliseconds, where a new stop is a search of up to
        several times the deadline) and returns it as its ``fallback_stop`` when it is clear.

        Call it between :meth:`plan` calls, in the time the executor spends running the plan (the
        evaluation's executor does, after it timed the plan call); a loop that never calls it plans
        every stop in the call that needs it, as with ``Planner(contingency=False)``.

        Args:
            budget_s: seconds it may take (in (0, 10]; None: no bound). Default :data:`DEFAULT_AHEAD_S`,
                well inside the 0.8 s the executor runs between replans.

        Returns:
            the seconds it took (0 when there was nothing to plan).
        """
        budget = None if budget_s is None else check_seconds("budget_s", budget_s, 0.0, 10.0, lo_open=True,
                                                             note=" or None (no bound)")
        pending, self._pending = self._pending, None
        if pending is None:
            return 0.0
        t0 = time.perf_counter()
        hist, q, t, target, obst_x = pending
        assert self.horizon_steps is not None  # _keep_for_contingency keeps nothing to plan without a horizon
        self._contingency = plan_contingency(self.refiner, hist, q, t, self.horizon_steps, target, obst_x,
                                             None if budget is None else t0 + budget)
        return time.perf_counter() - t0

    def monitor(self, obs: Observation, plan: PlanResult) -> MonitorResult:
        """Is ``plan`` — made by this planner at an earlier step of the same phase and executed up to
        ``obs.t`` — still clear of the other arm under a forecast made from ``obs``?

        The rest of the steps that ``plan.certificate`` covers (``obs.t`` to its
        ``assumption.last_step``, with the terminal hold where it reached the phase's end) are checked
        against the obstacles this planner would plan against now, with the same margins; rows
        ``0..obs.t`` of the plan are replaced by ``obs.joints`` (what was executed). One forecast and one
        certificate, no search (:mod:`hybrid_planner.monitor`). A loop that replans every few steps calls
        it at the steps between and replans at once when ``clear`` is False.

        Raises:
            InputError: ``obs`` is not an Observation, or ``plan`` is not a PlanResult with a certificate.
            OutOfRangeError: ``obs.t`` is before the step the plan was made at.
            ShapeError: ``plan.q`` is not (34, 7).
        """
        if not isinstance(obs, Observation):
            raise InputError("obs", f"expected an Observation, got {type(obs).__name__}")
        if not isinstance(plan, PlanResult) or plan.certificate is None:
            raise InputError("plan", "expected a PlanResult with a certificate (a plan of Planner.plan with refinement)"
                             if isinstance(plan, PlanResult) else f"expected a PlanResult, got {type(plan).__name__}")
        q = as_array("plan.q", plan.q, (STEPS_PER_PHASE, N_JOINTS)).copy()
        a = plan.certificate.assumption
        last = STEPS_PER_PHASE - 1 if a is None else int(a.last_step)
        if a is not None and obs.t < a.first_step:
            raise OutOfRangeError("obs.t", f"the plan was made at step {a.first_step}; its monitor needs an "
                                           f"observation of that step or later, got step {obs.t}")
        cfg = self.refiner.config
        t0 = time.perf_counter()
        if last <= obs.t:  # the certificate covered nothing beyond this step: nothing to re-check
            return MonitorResult(True, obs.t, last, float("inf"), "", cfg.margin_m, cfg.path_margin_m,
                                 {"forecast_s": 0.0, "check_s": 0.0, "total_s": 0.0})
        with _blas_threads(self.blas_threads):
            self._check_panda_spheres(obs)
            hist = self._history(obs)
            h = hist.shape[0]
            obstacles, _, fname = self._obstacles(obs)
            t1 = time.perf_counter()
            obst_x = self._with_history_rows(obstacles, h)
            q[:obs.t + 1] = obs.joints
            qx = np.vstack([hist, q]) if h else q
            whole = last >= STEPS_PER_PHASE - 1 and (a is None or a.hold_steps >= self.hold_steps)
            cert = self.refiner.certify(qx, obst_x, n_fixed=h + obs.t + 1,
                                        collision_horizon=None if whole else h + last)
        t2 = time.perf_counter()
        return MonitorResult(bool(cert.collision_free), obs.t, last, float(cert.min_clearance_m), fname,
                             cfg.margin_m, cfg.path_margin_m,
                             {"forecast_s": t1 - t0, "check_s": t2 - t1, "total_s": t2 - t0})

    def resume(self, obs: Observation, plan: PlanResult, budget_s: float | None = None) -> PlanResult | None:
        """Between two replans, one try to take a phase that ``plan`` does not finish on to its target.

        A plan that is safe but not certified — a verified stop (``fallback_stop``) or a path that stops
        short of an occupied target (``uncertified_target``) — keeps the arm clear, and the loop keeps
        executing it while :meth:`monitor` finds it clear; but it never reaches the target, and the next
        replan on the executor's grid may come too late to get there before the phase ends. A loop calls
        this at the steps between: the same search as :meth:`plan` from ``obs``, within ``budget_s``,
        without the stopping fallbacks (the running plan is the fallback). A certified plan is returned;
        so is a safe one that still stops short, when its end is at least :data:`RESUME_GAIN_M` closer to
        the target position than the running plan's (a stop that creeps on as the other arm clears the way).

        Args:
            obs: the observation of this step (the running plan executed up to ``obs.t``).
            plan: the running plan (a :class:`PlanResult` of this planner, not certified).
            budget_s: seconds the try may take, in (0, 1] (a call may overrun it by about
                :data:`MIN_REFINE_S`); None: the planner's ``resume_s``.

        Returns:
            the new plan when it is certified, or safe and closer as above (execute it instead; its
            certificate states its assumption as after :meth:`plan`, and the planner remembers it as the
            last plan), else None: keep executing ``plan`` — the planner's state is left as it was.

        Raises:
            InputError: ``obs`` is not an Observation, or ``plan`` is not a PlanResult.
            OutOfRangeError: ``budget_s`` outside (0, 1]; ``obs.t`` before the step the plan was made at.
        """
        if not isinstance(obs, Observation):
            raise InputError("obs", f"expected an Observation, got {type(obs).__name__}")
        if not isinstance(plan, PlanResult):
            raise InputError("plan", f"expected a PlanResult, got {type(plan).__name__}")
        budget = check_seconds("budget_s", self.resume_s if budget_s is None else budget_s, 0.0, 1.0, lo_open=True)
        a = None if plan.certificate is None else plan.certificate.assumption
        if a is not None and obs.t < a.first_step:
            raise OutOfRangeError("obs.t", f"the plan was made at step {a.first_step}; resuming it needs an "
                                           f"observation of that step or later, got step {obs.t}")
        if plan.certified or not self.refine_enabled or obs.t >= STEPS_PER_PHASE - 1:
            return None  # nothing to resume (a certified plan reaches its target), or nothing left to plan
        with _blas_threads(self.blas_threads):
            call = self._prepare(obs, time.perf_counter(), deadline_s=budget, resume_try=True)
            best, out_of_time = self._search(call)
            if best is None or not best.certificate.safe:
                return None
            if not best.certificate.certified:  # safe and short: worth switching to only when it gets closer
                robot = self.refiner.robot
                now, _ = _target_error(robot, np.asarray(plan.q)[-1], obs.target)
                new, _ = _target_error(robot, best.q[-1], obs.target)
                if not new <= now - RESUME_GAIN_M:
                    return None
            self._keep_for_contingency(call, best)
            return self._result(call, best, out_of_time)

    def _result(self, call: "_Call", best: "_Candidate", out_of_time: bool) -> PlanResult:
        """The :class:`PlanResult` of the chosen candidate, its certificate stating the call's assumption."""
        cert = replace(best.certificate, assumption=call.assumption)
        reach_fn = None
        if self.reachable_steps and call.n_fixed < STEPS_PER_PHASE:  # a report, computed when asked for
            reach_fn = functools.partial(self._reachable, call.obs, np.array(best.q, copy=True))
        call.timings["total_s"] = time.perf_counter() - call.t_start
        message = best.message
        if out_of_time:
            message += (" (RefineConfig.max_time_s reached)" if call.deadline_s is None
                        else f" (deadline {call.deadline_s * 1e3:g} ms reached)")
        if call.notes:
            out_of_time = True
            message += "; " + "; ".join(call.notes)
        return PlanResult(np.array(best.q, copy=True), best.status, bool(cert.certified), message, best.proposal,
                          best.refine_result, cert, call.timings, call.obstacles, best.proposal_index, best.clipped,
                          call.h, call.forecast_name, bool(out_of_time), reach_fn)

    def _check_panda_spheres(self, obs: Observation) -> None:
        """``obs.panda_spheres`` must be this planner's sphere model at ``obs.joints`` (the policy reads them)."""
        from .robot.fast_kinematics import compiled_sphere_positions

        fk = compiled_sphere_positions(self.refiner.robot, self.refiner.spheres, obs.joints)
        if fk.shape != obs.panda_spheres.shape:
            raise ShapeError("panda_spheres", f"expected {fk.shape} (the planner's sphere model at the joints), got "
                                              f"{obs.panda_spheres.shape}")
        d = np.abs(fk - obs.panda_spheres).max(axis=(1, 2))
        if d.max() > PANDA_SPHERES_TOL_M:
            k = int(np.argmax(d))
            raise InputError("panda_spheres", f"row {k} is {d[k] * 1e3:.2f} mm from the planner's sphere model at "
                                              f"joints[{k}] (allowed {PANDA_SPHERES_TOL_M * 1e3:g} mm): the joints "
                                              f"and the spheres contradict")

    def _history(self, obs: Observation) -> np.ndarray:
        """(h, 7) rows of ``obs.joints_before`` that the refinement prepends (h = 0 when none apply)."""
        jb = obs.joints_before
        h = 0 if jb is None else max(0, min(self.history_steps, 3 - obs.t, jb.shape[0]))
        return jb[jb.shape[0] - h:] if jb is not None and h else np.zeros((0, N_JOINTS))


def covered_until(t: int, horizon_steps: int | None) -> int | None:
    """The last phase step a plan made at step ``t`` certifies with a receding horizon of ``horizon_steps``
    (None: the phase's last step and the terminal hold).

    ``t + horizon_steps``, except where that would leave at most :data:`END_TAIL_STEPS` steps of the
    phase unchecked: a later call could move the arm by that few steps only, too little to mend a last
    configuration that runs into the other arm, so the plan is checked to the phase's end (session 12:
    a plan made at step 24 certified 24–32 and jumped, in its unchecked last step, into a configuration
    the forecast already occupied; docs/refinement.md)."""
    if horizon_steps is None or t + horizon_steps >= STEPS_PER_PHASE - 1 - END_TAIL_STEPS:
        return None
    return t + horizon_steps


def _pad_rows(arr: np.ndarray, need: int) -> np.ndarray:
    """``arr (R, N, 4)`` with its last row repeated up to ``need`` rows (documented: the other robot is
    taken to stay where the given rows end)."""
    if arr.shape[0] >= need:
        return arr
    return np.concatenate([arr, np.repeat(arr[-1:], need - arr.shape[0], axis=0)])


_DEFAULT_PLANNER: Planner | None = None


def plan(obs: Observation) -> PlanResult:
    """Plan with the default: :data:`DEFAULT_POLICY`, refinement on, the ``"auto"`` forecast
    (the other arm's committed plan when given, else the motion library of its recordings, else the
    bounded forecast), a :data:`DEFAULT_DEADLINE_S` deadline with a verified stop as the fallback.

    Raises:
        PolicyNotAvailableError: no shipped diffusion policy is installed yet.
    """
    global _DEFAULT_PLANNER
    if _DEFAULT_PLANNER is None:
        _DEFAULT_PLANNER = Planner()
    return _DEFAULT_PLANNER.plan(obs)

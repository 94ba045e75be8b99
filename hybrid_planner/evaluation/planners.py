"""Planners the executor can run: thin adapters with ``plan(observation) -> result``.

* :class:`ReferencePlanner` — the expert reference: plays the episode's ground-truth expert
  joints (the dataset's, or the synthetic episode's), so the row shows what executing the
  expert's trajectories in PyBullet gives (tracking error, collisions after tracking).
* :class:`PlannerAdapter` — a :class:`hybrid_planner.planner.Planner` (a policy, raw or refined
  with a forecast), fed the executor's observation as it is (an
  :class:`~hybrid_planner.evaluation.executor.ExecutorObservation` is an
  :class:`~hybrid_planner.observation.Observation`), with labels for the report.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np

from ..errors import InputError
from ..forecast import PLANNER_FORECASTS
from ..policies import MODEL_NAMES
from ..policy_api import POLICY_NAMES

if TYPE_CHECKING:
    from ..planner import Planner, PlanResult
    from ..policy_api import Policy
    from ..refinement.config import RefineConfig
    from ..robot.spheres import SphereModel
    from .episodes import EvalEpisode
    from .executor import ExecutorObservation

__all__ = ["SimplePlan", "ReferencePlanner", "PlannerAdapter", "Unavailable", "make_planner", "config_name",
           "MODELS", "MODEL_CHOICES", "FORECASTS", "set_torch_threads"]

#: The four diffusion policies (thesis names: joint-/Cartesian-space U-Net and transformer):
#: :data:`hybrid_planner.policies.MODEL_NAMES`.
MODELS: tuple[str, ...] = tuple(MODEL_NAMES)
#: What ``make_planner`` accepts: the expert reference, then :data:`hybrid_planner.planner.POLICY_NAMES`
#: (the non-learned baseline and the policies).
MODEL_CHOICES: tuple[str, ...] = ("expert",) + tuple(POLICY_NAMES)
#: The refinement's forecasts of the ghost (``auto``: the Planner's default choice per call):
#: :data:`hybrid_planner.forecast.PLANNER_FORECASTS` but ``committed``, which needs the other arm's
#: committed plan — the evaluation's ghost replays a recording and commits to none.
FORECASTS: tuple[str, ...] = tuple(f for f in PLANNER_FORECASTS if f != "committed")


class Unavailable(Exception):
    """A configuration cannot run here: no shipped checkpoint for its model, or the expert reference
    asked to be refined."""


def config_name(model: str, refine: bool, forecast: str | None, *, blend: bool = True, replan_every: int = 8,
                blend_smooth: bool = False, deadline_s: float | None | str = "default",
                horizon_steps: int | None | str = "default") -> str:
    """The label of a configuration: ``model``, ``model+refine(forecast)``, ``...+noblend`` (no blending),
    ``...+blendall`` (blend every replan, as the thesis), ``...+replan1``; a refined configuration
    whose deadline or horizon differ from the Planner's defaults says so: ``...+nodeadline``,
    ``...+deadline120ms``, ``...+fullhorizon``, ``...+horizon8``."""
    from ..planner import DEFAULT_DEADLINE_S, DEFAULT_HORIZON_STEPS

    name = model if not refine else f"{model}+refine({forecast})"
    if refine and deadline_s != "default" and deadline_s != DEFAULT_DEADLINE_S:
        # a number here (a string other than "default" fails in the product, as it always did)
        name += "+nodeadline" if deadline_s is None else f"+deadline{round(cast(float, deadline_s) * 1e3)}ms"
    if refine and horizon_steps != "default" and horizon_steps != DEFAULT_HORIZON_STEPS:
        name += "+fullhorizon" if horizon_steps is None else f"+horizon{horizon_steps}"
    if not blend:
        name += "+noblend"
    elif blend_smooth:
        name += "+blendall"
    if replan_every != 8:
        name += f"+replan{replan_every}"
    return name


@dataclass(frozen=True, eq=False)
class SimplePlan:
    """A plan result: ``q (34, 7)`` rad, ``timings`` (s), optional ``proposal``, ``status``, ``certified``."""

    q: np.ndarray
    timings: dict = field(default_factory=dict)
    proposal: np.ndarray | None = None
    status: str = ""
    certified: bool | None = None


class ReferencePlanner:
    """Plays the episode's expert trajectory (``EvalEpisode.reference_q``) — the reference row."""

    name = "expert"
    refine = False
    forecast = None

    def __init__(self) -> None:
        self._q: np.ndarray | None = None

    def begin_phase(self, episode: EvalEpisode, phase: int) -> None:
        if episode.reference_q is None:
            raise InputError("episode", f"episode {episode.episode_id} has no reference (expert) trajectory")
        self._q = np.asarray(episode.reference_q[phase], dtype=float)

    def plan(self, observation: ExecutorObservation) -> SimplePlan:
        t0 = time.perf_counter()
        if self._q is None:
            raise InputError("planner", "begin_phase() was not called")
        return SimplePlan(q=self._q.copy(), timings={"total_s": time.perf_counter() - t0}, status="reference")


class PlannerAdapter:
    """Feeds the executor's :class:`~hybrid_planner.evaluation.executor.ExecutorObservation` (an
    :class:`~hybrid_planner.observation.Observation`, validated once by the executor) to a
    :class:`hybrid_planner.planner.Planner` and hands back its ``PlanResult``.

    Args:
        planner: the Planner, or anything with its ``plan(Observation)`` and ``reset()`` (called at
            the start of every phase); its ``monitor`` (:meth:`Planner.monitor
            <hybrid_planner.planner.Planner.monitor>`) and ``resume`` (:meth:`Planner.resume
            <hybrid_planner.planner.Planner.resume>`), where it has them and ``refine`` is set, are the
            adapter's too (a raw proposal's certificate is a verdict, not a claim to keep watching).
        name, refine, forecast: labels for the report.

    Raises:
        InputError: ``planner`` lacks ``plan`` or ``reset``.
    """

    def __init__(self, planner: Planner, name: str, refine: bool, forecast: str | None):
        for method in ("plan", "reset"):
            if not callable(getattr(planner, method, None)):
                raise InputError("planner", f"{type(planner).__name__} has no {method}(); expected a "
                                            f"hybrid_planner.planner.Planner (plan(Observation) and reset())")
        self.planner = planner
        self.name, self.refine, self.forecast = name, bool(refine), forecast
        if self.refine and callable(getattr(planner, "monitor", None)):  # the executor looks for it
            self.monitor = planner.monitor  # (EvalConfig.monitor); a raw proposal's certificate claims nothing
        if self.refine and callable(getattr(planner, "resume", None)):
            self.resume = planner.resume  # (EvalConfig.resume)

    def begin_phase(self, episode: EvalEpisode, phase: int) -> None:
        """The executor's phase start: :meth:`Planner.reset <hybrid_planner.planner.Planner.reset>`."""
        self.planner.reset()

    def plan(self, observation: ExecutorObservation) -> PlanResult:
        """The planner's ``PlanResult`` for ``observation`` (an ``ExecutorObservation``, passed as it is)."""
        return self.planner.plan(observation)

    def prepare_next(self) -> float:
        """The planner's :meth:`~hybrid_planner.planner.Planner.prepare_next` (seconds; 0 for a planner without one)."""
        ahead = getattr(self.planner, "prepare_next", None)
        return float(ahead()) if callable(ahead) else 0.0


def set_torch_threads(n: int | None) -> None:
    """``torch.set_num_threads(n)`` if torch is installed (batch-1 sampling is fastest on one thread,
    see docs/policies.md); ``None`` leaves torch alone."""
    if n is None:
        return
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(int(n))


def make_planner(model: str, *, refine: bool = False, forecast: str | None = None, seed: int = 0,
                 refine_config: RefineConfig | None = None, sphere_model: SphereModel | None = None,
                 ghost_placement: str = "mirror_x", ghost_x_offset: float = 1.0,
                 planner_kwargs: dict | None = None) -> ReferencePlanner | PlannerAdapter:
    """The planner of one configuration.

    Args:
        model: one of :data:`MODEL_CHOICES`.
        refine: refine every proposal with the QP (:mod:`hybrid_planner.refine`).
        forecast: one of :data:`FORECASTS` when refining.
        seed: the policy's sampling seed.
        refine_config: a :class:`~hybrid_planner.refine.RefineConfig` (default: the Planner's).
        sphere_model: the :class:`~hybrid_planner.robot.spheres.SphereModel` the Planner refines and
            certifies the arm with (default the shipped one); the evaluation passes the episodes'
            model, so that planner, observations and the sphere metric agree.
        ghost_placement, ghost_x_offset: where the episodes place the ghost (the ``library`` forecast
            places its recordings the same way; ``auto`` detects it, as a user's planner does).
        planner_kwargs: further :class:`~hybrid_planner.planner.Planner` settings (``deadline_s``,
            ``horizon_steps``, ``reachable_steps``, ...); default the Planner's own.

    Raises:
        Unavailable: the configuration cannot run here, with the reason (e.g. no shipped checkpoint).
    """
    from .._validate import check_choice

    check_choice("model", model, MODEL_CHOICES)
    if refine:  # a None forecast is refused there too, with the same message
        check_choice("forecast", cast(str, forecast), FORECASTS)
    if model == "expert":
        if refine:
            raise Unavailable("the expert reference plays recorded trajectories; it is not refined")
        return ReferencePlanner()
    from ..planner import LinearInterpolationPolicy, Planner
    from ..policies import load_policy

    policy: Policy
    if model == "linear":
        policy = LinearInterpolationPolicy()
    else:
        try:
            policy = load_policy(model)
        except FileNotFoundError:  # CheckpointNotShippedError: the name is valid, no checkpoint is shipped
            raise Unavailable("no shipped checkpoint") from None
    kw = dict(planner_kwargs or {})
    if not refine:  # an unrefined proposal is certified only: nothing to bound, stop or check strictly
        kw.setdefault("deadline_s", None)
    fk = kw.pop("forecast_kwargs", None)
    if fk is None and forecast == "library":
        fk = {"placement": ghost_placement, "x_offset": float(ghost_x_offset)}
    planner = Planner(policy=policy, refine=refine_config if (refine and refine_config is not None) else bool(refine),
                      forecast=forecast or "static", seed=int(seed), spheres=sphere_model, forecast_kwargs=fk, **kw)
    return PlannerAdapter(planner, name=model, refine=refine, forecast=forecast if refine else None)

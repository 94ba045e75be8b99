"""Planners the executor can run: thin adapters with ``plan(observation) -> result``.

* :class:`ReferencePlanner` — the expert reference: plays the episode's ground-truth expert
  joints (the dataset's, or the synthetic episode's), so the row shows what executing the
  expert's trajectories in PyBullet gives (tracking error, collisions after tracking).
* :class:`PlannerAdapter` — a :class:`hybrid_planner.planner.Planner` (a policy, raw or refined
  with a forecast), fed the executor's observation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

__all__ = ["SimplePlan", "ReferencePlanner", "PlannerAdapter"]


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

    def __init__(self):
        self._q = None

    def begin_phase(self, episode, phase: int) -> None:
        if episode.reference_q is None:
            raise InputError("episode", f"episode {episode.episode_id} has no reference (expert) trajectory")
        self._q = np.asarray(episode.reference_q[phase], dtype=float)

    def plan(self, observation) -> SimplePlan:
        t0 = time.perf_counter()
        if self._q is None:
            raise InputError("planner", "begin_phase() was not called")
        return SimplePlan(q=self._q.copy(), timings={"total_s": time.perf_counter() - t0}, status="reference")


class PlannerAdapter:
    """Feeds the executor's :class:`~hybrid_planner.evaluation.executor.ExecutorObservation` to a
    :class:`hybrid_planner.planner.Planner` and hands back its ``PlanResult``.

    Args:
        planner: the Planner (anything with ``plan(Observation)``).
        name, refine, forecast: labels for the report.
    """

    def __init__(self, planner, name: str, refine: bool, forecast: str | None):
        self.planner = planner
        self.name, self.refine, self.forecast = name, bool(refine), forecast

    def begin_phase(self, episode, phase: int) -> None:
        if hasattr(self.planner, "reset"):
            try:
                self.planner.reset()
            except TypeError:
                pass

    def plan(self, observation):
        return self.planner.plan(to_planner_observation(observation))


def to_planner_observation(obs):
    """The :class:`hybrid_planner.planner.Observation` for an executor observation."""
    from ..planner import Observation

    return Observation.from_history(obs.history, ghost_future=obs.ghost_future, velocity=obs.velocity)

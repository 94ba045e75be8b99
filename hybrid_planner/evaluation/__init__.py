"""Closed-loop evaluation in PyBullet (thesis section 4.2): executor, metrics, run files, figures.

.. code-block:: python

    from hybrid_planner.evaluation import EvalConfig, load_eval_episodes, run_config, ReferencePlanner

    episodes, source = load_eval_episodes(5)                # or load_episode_set("validation")
    result = run_config("expert", ReferencePlanner(), episodes, EvalConfig(), out_dir="runs/eval")
    print(result.summary["success_rate"], result.summary["pos_err_cm"]["avg"])

See ``docs/evaluation.md`` (the run-file format is documented there).
"""

from .config import GHOST_DISPLAYS, EvalConfig
from .episodes import (
    EPISODE_SETS,
    FRESH_SETS,
    EvalEpisode,
    episodes_from_dataset,
    load_episode_set,
    load_eval_episodes,
    synthetic_episodes,
    validation_test_split,
)
from .executor import EpisodeRecord, Executor, ExecutorObservation, PhaseRecord, PlanCall, blend_command
from .metrics import EpisodeMetrics, SubstepCollision, episode_metrics, link_reach, summarize
from .planners import PlannerAdapter, ReferencePlanner, SimplePlan

__all__ = [
    "EvalConfig", "GHOST_DISPLAYS", "EvalEpisode", "episodes_from_dataset", "load_eval_episodes",
    "load_episode_set", "EPISODE_SETS", "FRESH_SETS", "validation_test_split", "SubstepCollision", "link_reach",
    "synthetic_episodes", "Executor", "ExecutorObservation", "EpisodeRecord", "PhaseRecord", "PlanCall",
    "blend_command", "EpisodeMetrics", "episode_metrics", "summarize", "ReferencePlanner", "PlannerAdapter",
    "SimplePlan", "RunResult", "run_config", "save_run", "load_run",
]


def __getattr__(name):  # run.py imports lazily (it pulls in the mesh checker)
    if name in ("RunResult", "run_config", "save_run", "load_run"):
        from . import run

        return getattr(run, name)
    raise AttributeError(name)

"""Many two-arm episodes, every mode on the same seeded episodes, in worker processes: one table.

:func:`run_experiment` draws episode ``i``'s tasks with seed ``seed + i``
(:func:`~hybrid_planner.two_arm.tasks.sample_two_arm_tasks`), runs it in each mode of ``modes``
(``coordinated``, ``sequential``, ``independent``: the baselines in the same run), scores it
(:func:`~hybrid_planner.two_arm.metrics.episode_metrics`) and summarises each mode
(:func:`~hybrid_planner.two_arm.metrics.summarize`), with the issue's targets checked.
Each worker keeps one warm :class:`~hybrid_planner.two_arm.coordinator.TwoArmPlanner` per mode and
runs BLAS, OpenMP and numba on one thread.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence

from .._validate import check_int_in
from ..errors import InputError
from .coordinator import MODES

__all__ = ["run_experiment", "TARGETS", "check_targets"]

#: The issue's targets (issue 18).
TARGETS = {"arm_collision_episodes": 0, "min_episodes": 500, "throughput_ratio": 1.6, "round_ms_median": 80.0,
           "round_ms_p99": 200.0}

_WORKER: dict = {}


def _init_worker(config_kwargs: dict) -> None:
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ.setdefault(k, "1")
    _WORKER["kwargs"] = dict(config_kwargs)
    _WORKER["planners"] = {}


def _planner(mode: str):
    from .coordinator import TwoArmConfig, TwoArmPlanner

    p = _WORKER["planners"].get(mode)
    if p is None:
        p = TwoArmPlanner(TwoArmConfig(mode=mode, **_WORKER["kwargs"]))
        p.warmup()
        _WORKER["planners"][mode] = p
    return p


def _run_one(job: tuple) -> list:
    from .metrics import episode_metrics
    from .runner import run_episode
    from .tasks import sample_two_arm_tasks

    i, seed, modes, mesh = job
    tasks = sample_two_arm_tasks(seed, episode_id=i)
    out = []
    for mode in modes:
        rec = run_episode(tasks, planner=_planner(mode))
        m = episode_metrics(rec, mesh=mesh).to_dict()
        m["seed"], m["wall_s"] = seed, rec.wall_s
        out.append(m)
    return out


def check_targets(summary: dict) -> dict:
    """``{target: (value, met)}`` for the coordinated mode of a :func:`run_experiment` result."""
    c, s = summary.get("coordinated"), summary.get("sequential")
    if c is None:
        return {}
    out = {"0 arm-arm collisions": (c["arm_collision_episodes"], c["arm_collision_episodes"] == 0),
           f">= {TARGETS['min_episodes']} episodes": (c["episodes"], c["episodes"] >= TARGETS["min_episodes"]),
           "no deadlock (every episode finishes)": (c["episodes"] - c["finished_episodes"],
                                                    c["finished_episodes"] == c["episodes"]),
           f"replan round median <= {TARGETS['round_ms_median']:g} ms": (c["round_ms_median"],
                                                                       c["round_ms_median"] <= TARGETS["round_ms_median"]),
           f"replan round p99 <= {TARGETS['round_ms_p99']:g} ms": (c["round_ms_p99"],
                                                                  c["round_ms_p99"] <= TARGETS["round_ms_p99"])}
    if s is not None and s["throughput_per_min"] > 0:
        r = c["throughput_per_min"] / s["throughput_per_min"]
        out[f"throughput >= {TARGETS['throughput_ratio']:g}x sequential"] = (r, r >= TARGETS["throughput_ratio"])
    return out


def run_experiment(episodes: int = 10, *, modes: Sequence[str] = MODES, seed: int = 0, workers: int = 1,
                   mesh: bool = True, config_kwargs: dict | None = None,
                   progress: Callable[[int, int], object] | None = None) -> dict:
    """Run ``episodes`` seeded two-arm episodes in every mode of ``modes``.

    Args:
        episodes: how many (>= 1).  seed: episode ``i`` uses seed ``seed + i``.
        workers: processes (>= 1; 1 runs here).  mesh: run the exact-mesh checks.
        config_kwargs: :class:`~hybrid_planner.two_arm.coordinator.TwoArmConfig` settings (besides ``mode``).
        progress: called with (episodes done, episodes) after each episode.

    Returns:
        ``{"summary": {mode: row}, "targets": check_targets(...), "episodes": [per-episode dicts],
        "settings": {...}}``.
    """
    from .metrics import summarize

    n = check_int_in("episodes", episodes, 1, 100_000)
    w = check_int_in("workers", workers, 1, 64)
    modes = tuple(modes)
    for m in modes:
        if m not in MODES:
            raise InputError("modes", f"unknown mode {m!r}; valid: {', '.join(MODES)}")
    kwargs = dict(config_kwargs or {})
    jobs = [(i, int(seed) + i, modes, bool(mesh)) for i in range(n)]
    t0 = time.perf_counter()
    rows: list = []
    if w == 1:
        _init_worker(kwargs)
        for k, job in enumerate(jobs):
            rows.extend(_run_one(job))
            if progress is not None:
                progress(k + 1, n)
        _WORKER.clear()
    else:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        with ctx.Pool(w, initializer=_init_worker, initargs=(kwargs,)) as pool:
            for k, res in enumerate(pool.imap(_run_one, jobs)):
                rows.extend(res)
                if progress is not None:
                    progress(k + 1, n)
    summary = {m: summarize([r for r in rows if r["mode"] == m]) for m in modes}
    return {"summary": summary, "targets": {k: list(v) for k, v in check_targets(summary).items()},
            "episodes": rows, "settings": {"episodes": n, "seed": int(seed), "workers": w, "modes": list(modes),
                                           "mesh": bool(mesh), "config": kwargs,
                                           "wall_s": time.perf_counter() - t0}}

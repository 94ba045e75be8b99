"""Adapters: an :class:`~hybrid_planner.viz.episode.EpisodeView` from a dataset episode or a run file.

* :func:`from_dataset` — an episode of ``load_dataset("collision_avoidance")`` (the expert's
  motion beside the moving ghost; the expert's path is the ground truth) or of the ghost dataset
  (a lone Panda with the bar and the random sphere).
* :func:`from_run` — an episode of an evaluation run file (``<name>.json`` + ``<name>.npz``,
  :func:`hybrid_planner.evaluation.load_run`): the executed motion, every replan's proposal and
  (refined) plan shown from the step it was made until the next, and the dataset's ground truth.

Both take ``phase`` (``None`` for the whole episode, or ``"pick"``, ``"place"``, ``"retract"``,
or 0, 1, 2) to show one phase only.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import numpy as np

from .._validate import check_choice
from ..errors import InputError, OutOfRangeError, UnknownNameError
from ..robot.limits import N_JOINTS, STEPS_PER_PHASE
from .episode import EpisodeView, PathSegment, ee_points

if TYPE_CHECKING:
    from ..datasets.storage import Dataset
    from ..evaluation.run import RunResult

__all__ = ["from_dataset", "from_run", "PHASE_CHOICES", "phase_index"]

_PHASES = ("pick", "place", "retract")
#: What ``phase`` may be.
PHASE_CHOICES: tuple[str, ...] = ("all",) + _PHASES


def phase_index(phase: str | int | None) -> int | None:
    """``None`` / ``"all"`` -> None; ``"pick"``/``"place"``/``"retract"`` or 0/1/2 -> 0/1/2."""
    if phase is None or phase == "all":
        return None
    if isinstance(phase, str):
        return _PHASES.index(check_choice("phase", phase, PHASE_CHOICES))
    if isinstance(phase, bool) or not isinstance(phase, (int, np.integer)) or not 0 <= phase < 3:
        raise OutOfRangeError("phase", f"expected 'all', 'pick', 'place', 'retract' or 0, 1, 2, got {phase!r}")
    return int(phase)


def _window(ph: int | None, T: int = STEPS_PER_PHASE) -> slice:
    return slice(0, 3 * T) if ph is None else slice(ph * T, (ph + 1) * T)


def _areas(pick, place) -> dict:
    out = {}
    for name, a in (("pick", pick), ("place", place)):
        a = np.asarray(a, dtype=float)
        if a.shape == (4,) and np.all(np.isfinite(a)) and a[0] < a[1] and a[2] < a[3]:
            out[name] = a
    return out


def _targets(targets: np.ndarray, ph: int | None, T: int) -> tuple[np.ndarray, np.ndarray]:
    if ph is None:
        return targets, np.arange(3) * T
    return targets[ph:ph + 1], np.array([0])


# ============================================================================ datasets
def from_dataset(name: str = "collision_avoidance", episode: int = 0, *, phase: str | int | None = None,
                 directory: str | os.PathLike | None = None, path: str | os.PathLike | None = None,
                 dataset: Dataset | None = None) -> EpisodeView:
    """A dataset episode as an :class:`EpisodeView`.

    Args:
        name: ``"collision_avoidance"`` or ``"ghost"``.
        episode: episode index; out of range raises :class:`~hybrid_planner.errors.OutOfRangeError`
            naming the valid range.
        phase: ``None``/``"all"`` or one phase.
        directory, path: where the dataset file is (default: the shipped one); a missing file
            raises :class:`~hybrid_planner.errors.InputError` saying how to generate it.
        dataset: an already loaded :class:`~hybrid_planner.datasets.Dataset` (then name/path are ignored).
    """
    from ..datasets import load_dataset

    ds = dataset if dataset is not None else load_dataset(name, directory, path=path)
    ep, _ = ds._check_ep(episode)
    ph = phase_index(phase)
    T = int(ds.arrays["q"].shape[2])
    win = _window(ph, T)
    q_all = ds.arrays["q"][ep].astype(np.float64).reshape(-1, N_JOINTS)
    q = q_all[win]
    targets, target_steps = _targets(np.asarray(ds.arrays["targets"][ep], dtype=float), ph, T)
    phases = (np.arange(3 * T) // T + 1)[win]
    info = {"dataset": ds.name, "episode": ep}
    kw: dict = {}
    if ds.name == "collision_avoidance":
        from ..evaluation.episodes import place_ghost

        gep, off = int(ds.arrays["ghost_episode"][ep]), int(ds.arrays["ghost_offset"][ep])
        ghost = ds.ghost_source
        recorded = ghost.arrays["q"][gep].astype(np.float64).reshape(-1, N_JOINTS)
        shown, spheres = place_ghost(recorded, off, ds.placement)
        kw.update(ghost_spheres=spheres[win], ghost_q=shown[win], ghost_placement=ds.placement)
        split = "eval" if "split" in ds.arrays and int(ds.arrays["split"][ep]) == 1 else "train"
        info.update(split=split, ghost_episode=gep, ghost_offset=off, ghost=ds.placement)
    else:
        obstacles = ds.static_obstacles(ep)
        if len(obstacles):
            kw["obstacles"] = obstacles
        scene = (ds.meta.get("config") or {}).get("scene")
        if scene:
            from ..scenes import BoxObstacle, Scene

            boxes = {ob.name: (np.asarray(ob.center), 2 * np.asarray(ob.half_extents))
                     for ob in Scene.from_dict(scene).static_obstacles if isinstance(ob, BoxObstacle)}
            kw["boxes"] = boxes
    title = f"{ds.name} dataset, episode {ep}" + ("" if ph is None else f", {_PHASES[ph]}")
    return EpisodeView(q=q, targets=targets, target_steps=target_steps, phases=phases,
                       paths={"ground_truth": [PathSegment(ee_points(q), label="expert")]},
                       areas=_areas(ds.arrays["pick_area"][ep], ds.arrays["place_area"][ep]),
                       title=title, info=info, **kw)


# ============================================================================ run files
def _finite_rows(a: np.ndarray) -> bool:
    return a.size > 0 and bool(np.all(np.isfinite(a)))


def from_run(path: str | os.PathLike, episode: int | None = None, *, phase: str | int | None = None,
             run: RunResult | None = None) -> EpisodeView:
    """An episode of an evaluation run file as an :class:`EpisodeView`.

    Args:
        path: the run's ``.json`` (or its stem / ``.npz``); a missing file raises
            :class:`~hybrid_planner.errors.InputError`.
        episode: the episode id (dataset episode number, as in the run's ``episode_ids``);
            default the run's first; an id the run does not hold raises
            :class:`~hybrid_planner.errors.UnknownNameError` listing the ids it holds.
        phase: ``None``/``"all"`` or one phase.
        run: an already loaded :class:`~hybrid_planner.evaluation.RunResult` (then ``path`` is ignored).
    """
    if run is None:
        from ..evaluation.run import load_run

        if path is None:
            raise InputError("path", "expected a run file path (the .json written by the evaluation)")
        run = load_run(path)
    A = run.arrays
    ids = [int(v) for v in A["episode_ids"]]
    if not ids:
        raise InputError("run", f"run {run.name!r} holds no episodes")
    if episode is None:
        e = 0
    else:
        if isinstance(episode, bool) or not isinstance(episode, (int, np.integer)) or int(episode) not in ids:
            shown = ", ".join(map(str, ids[:30])) + (" ..." if len(ids) > 30 else "")
            raise UnknownNameError("episode", f"run {run.name!r} has no episode {episode!r}; its episodes: {shown}")
        e = ids.index(int(episode))
    ph = phase_index(phase)
    T = int(A["q"].shape[2])
    win = _window(ph, T)
    q = np.asarray(A["q"][e], dtype=float).reshape(-1, N_JOINTS)[win]
    targets, target_steps = _targets(np.asarray(A["targets"][e], dtype=float), ph, T)
    phases = (np.arange(3 * T) // T + 1)[win]
    offset = 0 if ph is None else ph * T  # episode step of the window's first step
    phase_range = range(3) if ph is None else [ph]
    paths: dict[str, list[PathSegment]] = {"executed": [PathSegment(ee_points(q), label="executed")]}
    ref = np.asarray(A.get("reference_q", np.full((3, T, N_JOINTS), np.nan))[e], dtype=float)
    gt = [PathSegment(ee_points(ref[p])) for p in phase_range if _finite_rows(ref[p])]
    if gt:
        paths["ground_truth"] = gt
    steps = np.asarray(A.get("plan_steps", []), dtype=int)
    plans, props = A.get("plans"), A.get("proposals")
    # with refinement the plans are refined and the proposals are the model's raw output;
    # without it the executed plans are the proposals themselves
    sources = [("refined", plans), ("proposal", props)] if run.refine else [("proposal", plans)]
    for p in phase_range:
        for k, s in enumerate(steps):
            start = p * T + int(s) - offset
            for kind, arr in sources:
                if arr is None:
                    continue
                rows = np.asarray(arr[e, p, k], dtype=float)[int(s):]
                if _finite_rows(rows):
                    paths.setdefault(kind, []).append(PathSegment(ee_points(rows), start_step=start,
                                                                  label=f"{kind} at step {int(s)} of {_PHASES[p]}"))
    placement = getattr(run.config, "ghost_placement", "mirror_x")
    kw: dict = {}
    if "ghost_spheres" in A:
        gs = np.asarray(A["ghost_spheres"][e], dtype=float)
        kw["ghost_spheres"] = gs.reshape((-1,) + gs.shape[-2:])[win]
    if "ghost_q" in A:
        kw["ghost_q"] = np.asarray(A["ghost_q"][e], dtype=float).reshape(-1, N_JOINTS)[win]
    label = run.name + ("" if ph is None else f", {_PHASES[ph]}")
    info = {"run": run.name, "episode": ids[e], "model": run.model, "refine": run.refine}
    if run.forecast:
        info["forecast"] = run.forecast
    if "sphere_collides" in A:
        info["collided phases"] = int(np.sum(np.asarray(A["sphere_collides"][e])[list(phase_range)]))
    dt = float(getattr(run.config, "dt", 0.1))
    return EpisodeView(q=q, dt=dt, targets=targets, target_steps=target_steps, phases=phases, paths=paths,
                       ghost_placement=placement,
                       areas=_areas(A["pick_area"][e], A["place_area"][e]) if "pick_area" in A else {},
                       title=f"{label}: episode {ids[e]}", info=info, **kw)

"""Evaluation episodes: what the simulated robot is asked to do and what moves beside it.

An :class:`EvalEpisode` holds, for the three phases (pick, place, retract), the target poses,
the ghost Panda's recorded joints shown at each step and its placed world spheres, and the
expert's ground-truth joints when known. Two sources:

* :func:`episodes_from_dataset` — the collision-avoidance dataset's evaluation split
  (``load_dataset("collision_avoidance")``); the ghost comes from the ghost dataset with the
  episode's ghost episode and time offset, placed by ``EvalConfig.ghost_placement``.
* :func:`synthetic_episodes` — built on the fly from the scenes, IK and the expert optimiser,
  for tests and for machines without the dataset files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validate import as_array, check_choice, check_positive_int, rng_from
from ..errors import InputError, OutOfRangeError, ShapeError
from ..limits import N_JOINTS, STEPS_PER_PHASE

__all__ = ["PHASES", "EvalEpisode", "episodes_from_dataset", "synthetic_episodes", "place_ghost",
           "load_eval_episodes"]

#: Phase names in order.
PHASES = ("pick", "place", "retract")
_T = STEPS_PER_PHASE


@dataclass(frozen=True, eq=False)
class EvalEpisode:
    """One evaluation episode (3 phases x 34 steps).

    Attributes:
        episode_id: index in its source (dataset episode number, or synthetic index).
        q_start: (7,) rad, where the robot starts (the dataset's start, ``HOME_Q``).
        targets: (3, 7) target pose per phase (x, y, z, w, i, j, k).
        ghost_q: (3, 34, 7) rad, the ghost's *recorded* joints shown at each step (before placement).
        ghost_spheres: (3, 34, 61, 4) m, the ghost's world spheres at each step (placed).
        placement, x_offset: how the recording is placed (:func:`~hybrid_planner.mesh_distance.apply_placement`).
        reference_q: (3, 34, 7) rad, the expert's ground-truth joints, or None.
        pick_area, place_area: (4,) (x_min, x_max, y_min, y_max) m.
        ghost_episode, ghost_offset: the ghost recording and its delay in steps.
        source: ``"dataset"`` or ``"synthetic"``.
        sphere_model: the :class:`~hybrid_planner.spheres.SphereModel` the episode's spheres come from
            (a dataset's own, recorded in its metadata; None: the shipped ``load_sphere_model("panda")``).
            The executor's observations and the sphere-collision metric use it for both robots.
    """

    episode_id: int
    q_start: np.ndarray
    targets: np.ndarray
    ghost_q: np.ndarray
    ghost_spheres: np.ndarray
    placement: str
    x_offset: float
    reference_q: np.ndarray | None
    pick_area: np.ndarray
    place_area: np.ndarray
    ghost_episode: int = -1
    ghost_offset: int = 0
    source: str = "dataset"
    sphere_model: object = None

    def __post_init__(self):
        object.__setattr__(self, "q_start", as_array("q_start", self.q_start, (N_JOINTS,)).copy())
        object.__setattr__(self, "targets", as_array("targets", self.targets, (3, 7)).copy())
        gq = as_array("ghost_q", self.ghost_q, (3, None, N_JOINTS)).copy()
        object.__setattr__(self, "ghost_q", gq)
        gs = as_array("ghost_spheres", self.ghost_spheres, (3, gq.shape[1], None, 4)).copy()
        object.__setattr__(self, "ghost_spheres", gs)
        if self.reference_q is not None:
            object.__setattr__(self, "reference_q", as_array("reference_q", self.reference_q, gq.shape).copy())
        object.__setattr__(self, "pick_area", as_array("pick_area", self.pick_area, (4,)).copy())
        object.__setattr__(self, "place_area", as_array("place_area", self.place_area, (4,)).copy())

    @property
    def steps_per_phase(self) -> int:
        return int(self.ghost_q.shape[1])


def place_ghost(recorded_q: np.ndarray, offset: int, placement: str, x_offset: float = 1.0,
                robot=None, sphere_model=None) -> tuple[np.ndarray, np.ndarray]:
    """The ghost as seen at our global steps 0..N-1 of an episode.

    Args:
        recorded_q: (N, 7) rad, the ghost's recorded episode (N = 102: pick, place, retract).
        offset: its delay in steps (:func:`~hybrid_planner.scenes.ghost_step_index`).
        placement, x_offset: as in :func:`~hybrid_planner.mesh_distance.apply_placement`.

    Returns:
        ``(ghost_q (N, 7) rad recorded joints shown, ghost_spheres (N, 61, 4) m placed)``.
    """
    from ..mesh_distance import apply_placement_spheres
    from ..robot import load_panda
    from ..scenes import ghost_step_index
    from ..spheres import load_sphere_model, sphere_positions

    rq = as_array("recorded_q", recorded_q, (None, N_JOINTS))
    robot = robot or load_panda()
    sphere_model = sphere_model or load_sphere_model("panda")
    idx = ghost_step_index(np.arange(rq.shape[0]), int(offset), rq.shape[0])
    shown = rq[idx]
    rec = sphere_positions(robot, sphere_model, rq, check_limits=False)
    return shown, apply_placement_spheres(rec, placement, x_offset)[idx]


def episodes_from_dataset(dataset=None, *, split: str = "eval", indices=None, limit: int | None = None,
                          config=None) -> list[EvalEpisode]:
    """Evaluation episodes from the collision-avoidance dataset.

    Args:
        dataset: a loaded :class:`~hybrid_planner.datasets.storage.Dataset` (default
            ``load_dataset("collision_avoidance")``).
        split: ``"eval"`` (101 episodes at full size) or ``"train"``.
        indices: positions within the split to take (default: all, in order).
        limit: at most this many episodes (the first ones).
        config: :class:`~hybrid_planner.evaluation.config.EvalConfig` (ghost placement).
    """
    from .config import EvalConfig

    if dataset is None:
        from ..datasets.storage import load_dataset

        dataset = load_dataset("collision_avoidance")
    if getattr(dataset, "name", None) != "collision_avoidance":
        raise InputError("dataset", f"expected the collision_avoidance dataset, got {getattr(dataset, 'name', dataset)!r}")
    cfg = config or EvalConfig()
    check_choice("split", split, ("train", "eval"))
    eps = np.asarray(dataset.split(split))
    if indices is not None:
        sel = np.asarray(indices, dtype=int)
        if sel.size and (sel.min() < 0 or sel.max() >= len(eps)):
            raise OutOfRangeError("indices", f"positions must lie in [0, {len(eps) - 1}] of the {split} split")
        eps = eps[sel]
    if limit is not None:
        eps = eps[:check_positive_int("limit", limit)]
    ghost = dataset.ghost_source
    sm = getattr(dataset, "sphere_model", None)
    ghost_q_all = ghost.arrays["q"].astype(np.float64).reshape(ghost.episodes, -1, N_JOINTS)
    q_all = dataset.arrays["q"].astype(np.float64)
    T = q_all.shape[2]
    out = []
    for ep in eps:
        ep = int(ep)
        gep, off = int(dataset.arrays["ghost_episode"][ep]), int(dataset.arrays["ghost_offset"][ep])
        shown, spheres = place_ghost(ghost_q_all[gep], off, cfg.ghost_placement, cfg.ghost_x_offset,
                                     sphere_model=sm)
        out.append(EvalEpisode(
            episode_id=ep, q_start=q_all[ep, 0, 0], targets=dataset.arrays["targets"][ep],
            ghost_q=shown.reshape(3, T, N_JOINTS), ghost_spheres=spheres.reshape((3, T) + spheres.shape[1:]),
            placement=cfg.ghost_placement, x_offset=cfg.ghost_x_offset, reference_q=q_all[ep],
            pick_area=dataset.arrays["pick_area"][ep], place_area=dataset.arrays["place_area"][ep],
            ghost_episode=gep, ghost_offset=off, source="dataset", sphere_model=sm))
    return out


def synthetic_episodes(n: int, seed=0, *, config=None, max_tries: int = 6) -> list[EvalEpisode]:
    """``n`` episodes built on the fly: a ghost recording planned by the expert in the
    ghost-recording scene's areas (without its static obstacles), a random time offset, and
    the actuated Panda's targets and expert plans (``time_indexed`` against the placed ghost)
    in the collision-avoidance scene. Deterministic for ``seed``; a few seconds per episode.
    """
    from ..expert import plan_phase
    from ..robot import HOME_Q, load_panda
    from ..scenes import (COLLISION_AVOIDANCE_SCENE, GHOST_RECORDING_SCENE, home_ee_pose, sample_ghost_offset,
                          sample_target)
    from ..spheres import load_sphere_model
    from .config import EvalConfig

    n = check_positive_int("n", n)
    cfg = config or EvalConfig()
    rng = rng_from(seed)
    robot, spheres = load_panda(), load_sphere_model("panda")
    home = np.array(HOME_Q)
    retract = home_ee_pose(robot, home)
    out = []
    attempts = 0
    while len(out) < n:
        attempts += 1
        if attempts > n * max_tries:
            raise InputError("n", f"could only build {len(out)} of {n} synthetic episodes in {attempts - 1} attempts")
        # --- the ghost recording (pick, place, retract of a lone Panda)
        gq, q0 = [], home.copy()
        for ph in range(3):
            area = GHOST_RECORDING_SCENE.pick_area if ph == 0 else GHOST_RECORDING_SCENE.place_area
            tgt = retract if ph == 2 else sample_target(area, rng, GHOST_RECORDING_SCENE.yaw_range)
            r = plan_phase(q0, tgt, seed=rng, ik_seed_q=home if ph == 2 else q0, robot=robot, sphere_model=spheres)
            if not r.success:
                break
            gq.append(r.q)
            q0 = r.q[-1]
        if len(gq) < 3:
            continue
        offset = sample_ghost_offset(COLLISION_AVOIDANCE_SCENE, rng)
        shown, placed = place_ghost(np.concatenate(gq), offset, cfg.ghost_placement, cfg.ghost_x_offset,
                                    robot, spheres)
        shown, placed = shown.reshape(3, _T, N_JOINTS), placed.reshape((3, _T) + placed.shape[1:])
        # --- the actuated Panda's episode, planned by the expert against the moving ghost
        qs, targets, q0 = [], [], home.copy()
        for ph in range(3):
            area = COLLISION_AVOIDANCE_SCENE.pick_area if ph == 0 else COLLISION_AVOIDANCE_SCENE.place_area
            for _ in range(max_tries):
                tgt = retract if ph == 2 else sample_target(area, rng, COLLISION_AVOIDANCE_SCENE.yaw_range)
                r = plan_phase(q0, tgt, moving_obstacles=placed[ph], obstacle_mode="time_indexed", seed=rng,
                               ik_seed_q=home if ph == 2 else q0, robot=robot, sphere_model=spheres)
                if r.success:
                    break
                if ph == 2:
                    break
            if not r.success:
                break
            qs.append(r.q)
            targets.append(tgt)
            q0 = r.q[-1]
        if len(qs) < 3:
            continue
        pa, pl = COLLISION_AVOIDANCE_SCENE.pick_area, COLLISION_AVOIDANCE_SCENE.place_area
        out.append(EvalEpisode(
            episode_id=len(out), q_start=home, targets=np.stack(targets), ghost_q=shown, ghost_spheres=placed,
            placement=cfg.ghost_placement, x_offset=cfg.ghost_x_offset, reference_q=np.stack(qs),
            pick_area=pa.as_array(), place_area=pl.as_array(), ghost_episode=-1, ghost_offset=offset,
            source="synthetic"))
    return out


def load_eval_episodes(n: int | None = None, *, seed=0, config=None, prefer: str = "dataset") -> tuple[list[EvalEpisode], str]:
    """Episodes for an evaluation run and where they came from.

    ``prefer="dataset"`` takes the first ``n`` (default all) evaluation episodes of the shipped
    collision-avoidance dataset, or — when no dataset file is installed — ``n`` (default 2)
    synthetic ones. ``prefer="synthetic"`` always builds them. Returns ``(episodes, source)``.
    """
    check_choice("prefer", prefer, ("dataset", "synthetic"))
    if prefer == "dataset":
        try:
            from ..datasets.storage import load_dataset

            ds = load_dataset("collision_avoidance")
        except (ImportError, InputError, FileNotFoundError):
            ds = None
        if ds is not None:
            eps = episodes_from_dataset(ds, limit=n, config=config)
            return eps, f"dataset {ds.path} (eval split, {len(ds.split('eval'))} episodes; {len(eps)} used)"
    eps = synthetic_episodes(n or 2, seed, config=config)
    return eps, f"synthetic ({len(eps)} episodes from scenes + IK + expert, seed {seed})"

"""Evaluation episodes: what the simulated robot is asked to do and what moves beside it.

An :class:`EvalEpisode` holds, for the three phases (pick, place, retract), the target poses,
the ghost Panda's recorded joints shown at each step and its placed world spheres, and the
expert's ground-truth joints when known. Two sources:

* :func:`episodes_from_dataset` — the collision-avoidance dataset's evaluation split
  (``load_dataset("collision_avoidance")``); the ghost comes from the ghost dataset with the
  episode's ghost episode and time offset, placed by ``EvalConfig.ghost_placement``.
* :func:`synthetic_episodes` — built on the fly from the scenes, IK and the expert optimiser,
  for tests and for machines without the dataset files.

**Episode sets** (:func:`load_episode_set`, ``docs/evaluation.md`` → Protocol): ``"validation"``
and ``"test"`` split the dataset's 101 eval episodes by a fixed rule (:func:`validation_test_split`);
``"eval"`` is all of them; ``"fresh"`` and ``"fresh_rotate180"`` are synthetic episodes from unseen
seeds (:data:`FRESH_SETS`) with freshly generated ghost recordings, cached on disk.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validate import as_array, check_choice, check_positive_int, rng_from
from ..errors import InputError, OutOfRangeError, ShapeError, UnknownNameError
from ..robot.limits import N_JOINTS, STEPS_PER_PHASE

if TYPE_CHECKING:
    import os
    from pathlib import Path

    from ..datasets.storage import Dataset
    from ..robot.model import RobotModel
    from ..robot.spheres import SphereModel
    from .config import EvalConfig

__all__ = ["PHASES", "EvalEpisode", "episodes_from_dataset", "synthetic_episodes", "place_ghost",
           "load_eval_episodes", "EPISODE_SETS", "FRESH_SETS", "FreshSet", "SPLIT_RULE", "validation_test_split",
           "load_episode_set", "fresh_episodes", "episode_cache_dir", "fresh_code_version", "UnknownEpisodeSetError"]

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
        placement, x_offset: how the recording is placed (:func:`~hybrid_planner.robot.mesh_distance.apply_placement`).
        reference_q: (3, 34, 7) rad, the expert's ground-truth joints, or None.
        pick_area, place_area: (4,) (x_min, x_max, y_min, y_max) m.
        ghost_episode, ghost_offset: the ghost recording and its delay in steps.
        source: ``"dataset"`` or ``"synthetic"``.
        sphere_model: the :class:`~hybrid_planner.robot.spheres.SphereModel` the episode's spheres come from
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
    sphere_model: SphereModel | None = None

    def __post_init__(self) -> None:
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
                robot: RobotModel | None = None,
                sphere_model: SphereModel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The ghost as seen at our global steps 0..N-1 of an episode.

    Args:
        recorded_q: (N, 7) rad, the ghost's recorded episode (N = 102: pick, place, retract).
        offset: its delay in steps (:func:`~hybrid_planner.scenes.ghost_step_index`).
        placement, x_offset: as in :func:`~hybrid_planner.robot.mesh_distance.apply_placement`.

    Returns:
        ``(ghost_q (N, 7) rad recorded joints shown, ghost_spheres (N, 61, 4) m placed)``.
    """
    from ..robot import load_panda
    from ..robot.mesh_distance import apply_placement_spheres
    from ..robot.sphere_kinematics import sphere_positions
    from ..robot.spheres import load_sphere_model
    from ..scenes import ghost_step_index

    rq = as_array("recorded_q", recorded_q, (None, N_JOINTS))
    robot = robot or load_panda()
    sphere_model = sphere_model or load_sphere_model("panda")
    idx = ghost_step_index(np.arange(rq.shape[0]), int(offset), rq.shape[0])
    shown = rq[idx]
    rec = sphere_positions(robot, sphere_model, rq, check_limits=False)
    return shown, apply_placement_spheres(rec, placement, x_offset)[idx]


def episodes_from_dataset(dataset: Dataset | None = None, *, split: str = "eval",
                          indices: Sequence[int] | np.ndarray | None = None, limit: int | None = None,
                          config: EvalConfig | None = None) -> list[EvalEpisode]:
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
    out: list[EvalEpisode] = []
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


def synthetic_episodes(n: int, seed: int | np.random.Generator | None = 0, *, config: EvalConfig | None = None,
                       max_tries: int = 6) -> list[EvalEpisode]:
    """``n`` episodes built on the fly: a ghost recording planned by the expert in the
    ghost-recording scene's areas (without its static obstacles), a random time offset, and
    the actuated Panda's targets and expert plans (``time_indexed`` against the placed ghost)
    in the collision-avoidance scene. Deterministic for ``seed``; a few seconds per episode.
    """
    from ..expert import plan_phase
    from ..robot import HOME_Q, load_panda
    from ..robot.spheres import load_sphere_model
    from ..scenes import (
        COLLISION_AVOIDANCE_SCENE,
        GHOST_RECORDING_SCENE,
        home_ee_pose,
        sample_ghost_offset,
        sample_target,
    )
    from .config import EvalConfig

    n = check_positive_int("n", n)
    cfg = config or EvalConfig()
    rng = rng_from(seed)
    robot, spheres = load_panda(), load_sphere_model("panda")
    home = np.array(HOME_Q)
    retract = home_ee_pose(robot, home)
    out: list[EvalEpisode] = []
    attempts = 0
    while len(out) < n:
        attempts += 1
        if attempts > n * max_tries:
            raise InputError("n", f"could only build {len(out)} of {n} synthetic episodes in {attempts - 1} attempts")
        # --- the ghost recording (pick, place, retract of a lone Panda)
        gq: list[np.ndarray] = []
        q0 = home.copy()
        for ph in range(3):
            area = GHOST_RECORDING_SCENE.pick_area if ph == 0 else GHOST_RECORDING_SCENE.place_area
            tgt = retract if ph == 2 else sample_target(area, rng, GHOST_RECORDING_SCENE.yaw_range)
            r = plan_phase(q0, tgt, seed=rng, ik_seed_q=home if ph == 2 else q0, robot=robot, sphere_model=spheres)
            if not r.success:
                break
            assert r.q is not None  # a successful plan has its joints
            gq.append(r.q)
            q0 = r.q[-1]
        if len(gq) < 3:
            continue
        offset = sample_ghost_offset(COLLISION_AVOIDANCE_SCENE, rng)
        shown, placed = place_ghost(np.concatenate(gq), offset, cfg.ghost_placement, cfg.ghost_x_offset,
                                    robot, spheres)
        shown, placed = shown.reshape(3, _T, N_JOINTS), placed.reshape((3, _T) + placed.shape[1:])
        # --- the actuated Panda's episode, planned by the expert against the moving ghost
        qs: list[np.ndarray] = []
        targets: list[np.ndarray] = []
        q0 = home.copy()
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
            assert r.q is not None  # a successful plan has its joints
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


def load_eval_episodes(n: int | None = None, *, seed: int | np.random.Generator | None = 0,
                       config: EvalConfig | None = None, prefer: str = "dataset") -> tuple[list[EvalEpisode], str]:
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


# ============================================================================ episode sets (the protocol)
#: Names accepted by :func:`load_episode_set`.
EPISODE_SETS = ("validation", "test", "eval", "fresh", "fresh_rotate180", "fresh_validation",
                "fresh_validation_rotate180")

#: The validation/test rule's key: eval episode ``e`` goes by ``sha256(f"{SPLIT_RULE}:{e}")``.
SPLIT_RULE = "hybrid_planner/eval-split/v1"


class UnknownEpisodeSetError(UnknownNameError):
    """An episode set name that :func:`load_episode_set` does not know."""


@dataclass(frozen=True)
class FreshSet:
    """A set of fresh synthetic episodes: its seed (episode ``i`` is built from
    ``numpy.random.default_rng([seed, i])``), ghost placement and default size."""

    seed: int
    placement: str
    n: int = 50


#: The fresh sets. Their seeds are used nowhere else (tests use 0..12 and 1234, the CLI's default is 0).
FRESH_SETS: dict[str, FreshSet] = {
    "fresh": FreshSet(seed=1_300_001, placement="mirror_x"),
    "fresh_rotate180": FreshSet(seed=1_300_002, placement="rotate_180"),
    # fresh *validation* sets: settings may be tuned here (they share nothing with the sets above)
    "fresh_validation": FreshSet(seed=1_300_011, placement="mirror_x", n=60),
    "fresh_validation_rotate180": FreshSet(seed=1_300_012, placement="rotate_180", n=40),
}


def validation_test_split(episode_ids: Sequence[int] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions of the validation and the test half of the eval split.

    The rule: sort the eval episodes by ``sha256(f"{SPLIT_RULE}:{episode_id}")`` (hex digest); the
    first ``floor(E / 2)`` are validation, the rest test (101 -> 50 validation, 51 test). It depends
    on the episode ids only (no random generator, so no numpy version can change it).

    Args:
        episode_ids: (E,) the eval split's dataset episode ids, in split order.

    Returns:
        ``(validation (E // 2,), test (E - E // 2,))`` positions into ``episode_ids``, each ascending.
    """
    import hashlib

    ids = np.asarray(episode_ids)
    if ids.ndim != 1 or ids.size < 2 or not np.issubdtype(ids.dtype, np.integer):
        raise ShapeError("episode_ids", f"expected (E >= 2,) integer episode ids, got shape {ids.shape} {ids.dtype}")
    if len(np.unique(ids)) != len(ids):
        raise InputError("episode_ids", "must be distinct")
    keys = [hashlib.sha256(f"{SPLIT_RULE}:{int(e)}".encode()).hexdigest() for e in ids]
    order = sorted(range(len(ids)), key=lambda i: keys[i])
    h = len(ids) // 2
    return np.sort(np.array(order[:h], dtype=int)), np.sort(np.array(order[h:], dtype=int))


def episode_cache_dir(cache_dir: str | os.PathLike | None = None) -> Path:
    """Where generated episode sets are kept: ``cache_dir``, else ``$HYBRID_PLANNER_CACHE/episode_sets``,
    else ``~/.cache/hybrid_planner/episode_sets``."""
    import os
    from pathlib import Path

    if cache_dir is not None:
        return Path(cache_dir)
    root = os.environ.get("HYBRID_PLANNER_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "hybrid_planner") / "episode_sets"


#: The sources that decide what :func:`synthetic_episodes` builds (relative to the package).
_GENERATION_SOURCES = ("expert", "solvers", "scenes.py", "ik.py", "robot.py", "spheres.py", "collision.py",
                       "mesh_distance.py", "limits.py", "smoothness.py", "pose.py", "_validate.py",
                       "data/panda_spheres.json")


def fresh_code_version() -> str:
    """Short hash of the code that generates fresh episodes: the package's generation sources
    (expert, solvers, scenes, IK, robot, spheres, ...), the source of :func:`synthetic_episodes` and
    :func:`place_ghost`, and the versions of numpy, pinocchio and the solvers. A cached set made by
    other code is not reused."""
    import hashlib
    import inspect
    from importlib import metadata
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for rel in _GENERATION_SOURCES:
        p = root / rel
        files = sorted(p.rglob("*.py")) if p.is_dir() else [p]
        for f in files:
            if f.is_file():
                h.update(f.relative_to(root).as_posix().encode())
                h.update(f.read_bytes())
    for fn in (synthetic_episodes, place_ghost):
        h.update(inspect.getsource(fn).encode())
    for dist in ("numpy", "pin", "piqp", "osqp", "casadi"):
        try:
            h.update(f"{dist}={metadata.version(dist)}".encode())
        except metadata.PackageNotFoundError:
            h.update(f"{dist}=none".encode())
    return h.hexdigest()[:12]


_EPISODE_ARRAYS = ("q_start", "targets", "ghost_q", "ghost_spheres", "reference_q", "pick_area", "place_area")


def _save_episodes(path, episodes: list, meta: dict) -> None:
    import json

    from .._atomic import atomic_open

    arrays: dict[str, Any] = {k: np.stack([getattr(ep, k) for ep in episodes]) for k in _EPISODE_ARRAYS}
    arrays["episode_id"] = np.array([ep.episode_id for ep in episodes], dtype=np.int64)
    arrays["ghost_offset"] = np.array([ep.ghost_offset for ep in episodes], dtype=np.int64)
    arrays["meta"] = np.array(json.dumps(meta, sort_keys=True))
    with atomic_open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)


def _load_episodes(path, meta: dict) -> list | None:
    """The cached episodes, or None when the file is unreadable or was made for other settings."""
    import json

    try:
        with np.load(path, allow_pickle=False) as z:
            if json.loads(str(z["meta"])) != meta:
                return None
            a = {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError):
        return None
    return [EvalEpisode(episode_id=int(a["episode_id"][i]), q_start=a["q_start"][i], targets=a["targets"][i],
                        ghost_q=a["ghost_q"][i], ghost_spheres=a["ghost_spheres"][i], placement=meta["placement"],
                        x_offset=meta["x_offset"], reference_q=a["reference_q"][i], pick_area=a["pick_area"][i],
                        place_area=a["place_area"][i], ghost_episode=-1, ghost_offset=int(a["ghost_offset"][i]),
                        source="synthetic")
            for i in range(len(a["episode_id"]))]


def _progress_line(name: str, i: int, n: int, t0: float, stream=None) -> None:
    import sys
    import time

    stream = stream or sys.stderr
    el = time.perf_counter() - t0
    eta = el / max(i, 1) * (n - i)
    bar = "#" * int(20 * i / n) + "." * (20 - int(20 * i / n))
    stream.write(f"\r  {name}: generating [{bar}] {i}/{n}  {el:6.1f} s, ~{eta:5.0f} s left ")
    if i == n:
        stream.write("\n")
    stream.flush()


def fresh_episodes(name: str, n: int | None = None, *, config: EvalConfig | None = None,
                   cache_dir: str | os.PathLike | None = None, use_cache: bool = True,
                   progress: bool = False) -> list[EvalEpisode]:
    """The fresh set ``name`` (a key of :data:`FRESH_SETS`): ``n`` (default the set's 50) synthetic
    episodes, episode ``i`` built by :func:`synthetic_episodes` from ``default_rng([seed, i])`` with
    the set's placement (so the first ``n`` of a larger set are the same episodes), ids ``0..n-1``.

    Generated once (a few seconds per episode) and cached in :func:`episode_cache_dir` under a file
    keyed by (set, seed, n, placement, x offset, :func:`fresh_code_version`), written atomically.
    ``config``: an :class:`~hybrid_planner.evaluation.config.EvalConfig` whose ``ghost_placement`` must
    be the set's (default: ``EvalConfig(ghost_placement=<the set's>)``). ``progress``: a progress line on stderr.
    """
    import dataclasses
    import hashlib
    import json
    import time

    from .config import EvalConfig

    if name not in FRESH_SETS:
        raise UnknownEpisodeSetError("name", f"unknown fresh set {name!r}; fresh sets: {', '.join(FRESH_SETS)}")
    spec = FRESH_SETS[name]
    n = spec.n if n is None else check_positive_int("n", n)
    cfg = config or EvalConfig(ghost_placement=spec.placement)
    if not isinstance(cfg, EvalConfig):
        raise InputError("config", f"expected an EvalConfig, got {type(cfg).__name__}")
    if cfg.ghost_placement != spec.placement:
        raise OutOfRangeError("config.ghost_placement", f"the {name!r} set is placed by {spec.placement!r}, "
                                                        f"the config says {cfg.ghost_placement!r}")
    meta = {"set": name, "seed": spec.seed, "n": n, "placement": spec.placement, "x_offset": float(cfg.ghost_x_offset),
            "code": fresh_code_version()}
    key = hashlib.sha256(json.dumps(meta, sort_keys=True).encode()).hexdigest()[:12]
    path = episode_cache_dir(cache_dir) / f"{name}_seed{spec.seed}_n{n}_{key}.npz"
    if use_cache and path.is_file():
        eps = _load_episodes(path, meta)
        if eps is not None:
            return eps
    out: list[EvalEpisode] = []
    t0 = time.perf_counter()
    for i in range(n):
        ep = synthetic_episodes(1, np.random.default_rng([spec.seed, i]), config=cfg)[0]
        out.append(dataclasses.replace(ep, episode_id=i))
        if progress:
            _progress_line(name, i + 1, n, t0)
    if use_cache:
        _save_episodes(path, out, meta)
    return out


def load_episode_set(name: str, n: int | None = None, config: EvalConfig | None = None, *,
                     cache_dir: str | os.PathLike | None = None, dataset: Dataset | None = None,
                     progress: bool = False) -> tuple[list[EvalEpisode], str]:
    """The episodes of a named set and a description of where they came from.

    Args:
        name: one of :data:`EPISODE_SETS` — ``"validation"`` (50 of the dataset's eval split: tune
            here), ``"test"`` (the other 51: report only), ``"eval"`` (all 101), ``"fresh"`` (50
            synthetic episodes from an unseen seed, ``mirror_x``), ``"fresh_rotate180"`` (50,
            ``rotate_180``); see ``docs/evaluation.md`` → Protocol.
        n: the first ``n`` of the set (default all; fresh sets: that many are generated).
        config: :class:`~hybrid_planner.evaluation.config.EvalConfig` (the ghost placement; a fresh set
            needs its own placement, which is the default there).
        cache_dir: for the fresh sets (:func:`episode_cache_dir`).
        dataset: a loaded collision-avoidance dataset (default ``load_dataset("collision_avoidance")``).
        progress: a progress line while a fresh set is generated.

    Returns:
        ``(episodes, description)``.
    """
    if not isinstance(name, str) or name not in EPISODE_SETS:
        raise UnknownEpisodeSetError("name", f"unknown episode set {name!r}; valid names: {', '.join(EPISODE_SETS)}")
    if n is not None:
        n = check_positive_int("n", n)
    if name in FRESH_SETS:
        spec = FRESH_SETS[name]
        eps = fresh_episodes(name, n, config=config, cache_dir=cache_dir, progress=progress)
        return eps, (f"fresh set {name!r} ({len(eps)} synthetic episodes from scenes + IK + expert with fresh ghost "
                     f"recordings, seed {spec.seed}, placement {spec.placement})")
    if dataset is None:
        from ..datasets.storage import load_dataset

        dataset = load_dataset("collision_avoidance")
    ids = np.asarray(dataset.split("eval"))
    if name == "eval":
        pos = np.arange(len(ids))
    else:
        val, test = validation_test_split(ids)
        pos = val if name == "validation" else test
    if n is not None:
        if n > len(pos):
            raise OutOfRangeError("n", f"the {name!r} set has {len(pos)} episodes, asked for {n}")
        pos = pos[:n]
    eps = episodes_from_dataset(dataset, indices=pos, config=config)
    rule = "" if name == "eval" else f", {name} half by {SPLIT_RULE!r}"
    return eps, f"dataset {dataset.path} (eval split{rule}: {len(pos)} of {len(ids)} episodes)"

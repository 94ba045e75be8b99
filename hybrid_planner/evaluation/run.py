"""Run one configuration over episodes and write its run file (JSON + compressed npz).

A **run file** is two files in one folder, ``<name>.json`` and ``<name>.npz``; the format is
documented in ``docs/evaluation.md`` (the Meshcat viewer reads it). Writes are atomic. A run
whose JSON already exists with the same name, settings, episodes, planner and code fingerprints
is loaded instead of re-run (``resume=True``), so an interrupted comparison picks up where it stopped.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import HybridPlannerError, InputError, ShapeError
from ..robot.limits import N_JOINTS
from .config import EvalConfig
from .episodes import EvalEpisode
from .metrics import EpisodeMetrics, episode_metrics, link_reach, summarize, upgrade_summary

if TYPE_CHECKING:
    from ..cluster import RayConfig
    from ..robot.mesh_distance import MeshDistanceChecker
    from ..robot.model import RobotModel
    from .executor import EpisodeRecord, Executor, PlannerLike
    from .metrics import LinkReach

__all__ = ["RUN_FORMAT", "RunResult", "run_config", "save_run", "load_run", "run_arrays", "safe_name", "metric_tools",
           "episodes_fingerprint", "planner_fingerprint", "code_fingerprint"]

RUN_FORMAT = "hybrid_planner.evaluation.run/1"


@dataclass(eq=False)
class RunResult:
    """One configuration's evaluation.

    Attributes:
        name: file stem / label (e.g. ``"joint-transformer+refine(static)"``).
        model, refine, forecast: what ran (``forecast`` None for raw or the reference).
        config: the :class:`EvalConfig`.
        summary: :func:`~hybrid_planner.evaluation.metrics.summarize` row plus the labels.
        episodes: per-episode metric dicts (:meth:`EpisodeMetrics.to_dict`).
        arrays: the npz arrays (see ``docs/evaluation.md``).
        source: where the episodes came from.
        wall_s: wall time of the run.
        paths: (json, npz) written, or None.
    """

    name: str
    model: str
    refine: bool
    forecast: str | None
    config: EvalConfig
    summary: dict
    episodes: list
    arrays: dict
    source: str = ""
    wall_s: float = 0.0
    paths: tuple | None = None
    extra: dict = field(default_factory=dict)


def safe_name(name: str) -> str:
    """A file-system-safe stem for a configuration label."""
    keep = "".join(c if (c.isalnum() or c in "-_.") else "_" for c in name)
    return keep.strip("_") or "run"


def episodes_fingerprint(episodes: Sequence[EvalEpisode]) -> str:
    """Short hash of what the episodes ask for (start, targets, ghost motion, reference)."""
    import hashlib

    h = hashlib.sha256()
    for ep in episodes:
        for a in (ep.q_start, ep.targets, ep.ghost_q, ep.reference_q if ep.reference_q is not None else np.zeros(0)):
            h.update(np.ascontiguousarray(np.round(np.asarray(a, dtype=np.float64), 6)).tobytes())
        h.update(f"{ep.episode_id}/{ep.ghost_offset}/{ep.placement}/{ep.x_offset}".encode())
    return h.hexdigest()[:12]


def _sphere_sha(episodes) -> str:
    """sha256 of the sphere model the episodes use (the shipped one where they carry none)."""
    import hashlib

    from ..robot.spheres import load_sphere_model

    shas = set()
    for ep in episodes:
        sm = ep.sphere_model or load_sphere_model("panda")
        shas.add(hashlib.sha256(json.dumps(sm.to_dict(), sort_keys=True, default=str).encode()).hexdigest()[:16])
    return ",".join(sorted(shas))


def code_fingerprint() -> str:
    """Short hash of the library's Python sources that decide a run's outcome (everything under
    ``hybrid_planner/`` but the viewer): a run file made by other code is not reused."""
    import hashlib

    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        rel = f.relative_to(root).as_posix()
        if rel.startswith("viz/"):
            continue
        h.update(rel.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:12]


def planner_fingerprint(planner: object) -> str:
    """Short hash identifying a planner's behaviour: its ``fingerprint`` attribute or method if it has
    one, else its type, its config and its policy's checkpoint metadata (when found)."""
    import hashlib

    fp = getattr(planner, "fingerprint", None)
    if callable(fp):
        fp = fp()
    if isinstance(fp, str):
        return fp
    parts = [type(planner).__name__, str(getattr(planner, "name", ""))]
    inner = getattr(planner, "planner", None)
    for obj in (planner, inner, getattr(inner, "policy", None)):
        if obj is None:
            continue
        for attr in ("config", "meta"):
            v = getattr(obj, attr, None)
            if v is not None and not callable(v):
                try:
                    parts.append(json.dumps(v, sort_keys=True, default=str))
                except (TypeError, ValueError):
                    parts.append(repr(v))
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:12]


def run_arrays(records: Sequence[EpisodeRecord], metrics: list[EpisodeMetrics], config: EvalConfig) -> dict:
    """The npz arrays of a run from its episode records and metrics."""
    E, T = len(records), config.steps_per_phase
    K = len(config.plan_steps)
    nan = np.float32(np.nan)
    plans = np.full((E, 3, K, T, N_JOINTS), nan, dtype=np.float32)
    props = np.full_like(plans, nan)
    plan_ms = np.full((E, 3, K), np.nan)
    status = np.full((E, 3, K), "", dtype="<U32")
    certified = np.full((E, 3, K), -1, dtype=np.int8)
    blended = np.zeros((E, 3, K), dtype=bool)
    steps = np.array(config.plan_steps, dtype=np.int64)
    early: list[tuple[int, int, int, float, str, int, bool]] = []  # (episode, phase, step, ms, status, certified, resumed)
    early_q: list[np.ndarray] = []
    monitor_ms: list[float] = []
    monitor_clear: list[bool] = []
    resume_ms: list[float] = []
    resume_found: list[bool] = []
    for e, rec in enumerate(records):
        for ph, prec in enumerate(rec.phases):
            for mon in getattr(prec, "monitors", ()):
                monitor_ms.append(mon.wall_ms)
                monitor_clear.append(mon.clear)
                if np.isfinite(getattr(mon, "resume_ms", float("nan"))):
                    resume_ms.append(mon.resume_ms)
                    resume_found.append(bool(mon.resumed))
            for call in prec.plans:
                if getattr(call, "early", False):  # off the replan grid (EvalConfig.monitor): kept apart
                    early.append((e, ph, call.step, call.wall_ms, call.status[:32],
                                  -1 if call.certified is None else int(call.certified),
                                  bool(getattr(call, "resumed", False))))
                    early_q.append(call.q)
                    continue
                k = int(np.searchsorted(steps, call.step))
                plans[e, ph, k] = call.q
                if call.proposal is not None:
                    props[e, ph, k] = call.proposal
                plan_ms[e, ph, k] = call.wall_ms
                status[e, ph, k] = call.status[:32]
                certified[e, ph, k] = -1 if call.certified is None else int(call.certified)
                blended[e, ph, k] = call.blended
    eps = [r.episode for r in records]
    ref = np.stack([ep.reference_q if ep.reference_q is not None else np.full((3, T, N_JOINTS), np.nan) for ep in eps])
    meshes = [m.mesh for m in metrics if m.mesh is not None]
    mesh_ok = len(meshes) == len(metrics)
    from ..robot import load_panda

    robot = load_panda()
    q = np.stack([r.q for r in records])
    return {
        "episode_ids": np.array([ep.episode_id for ep in eps], dtype=np.int64),
        "q": q,
        "qd": np.stack([np.stack([p.qd for p in r.phases]) for r in records]).astype(np.float32),
        "q_cmd": np.stack([np.stack([p.q_cmd for p in r.phases]) for r in records]),
        "ee_pose": robot.ee_pose(q.reshape(-1, N_JOINTS), check_limits=False).reshape(q.shape[:3] + (7,)),
        "targets": np.stack([ep.targets for ep in eps]),
        "ghost_q": np.stack([ep.ghost_q for ep in eps]).astype(np.float32),
        "ghost_spheres": np.stack([ep.ghost_spheres for ep in eps]).astype(np.float32),
        "reference_q": ref.astype(np.float32),
        "pick_area": np.stack([ep.pick_area for ep in eps]),
        "place_area": np.stack([ep.place_area for ep in eps]),
        "ghost_episode": np.array([ep.ghost_episode for ep in eps], dtype=np.int64),
        "ghost_offset": np.array([ep.ghost_offset for ep in eps], dtype=np.int64),
        "plan_steps": steps,
        "plans": plans,
        "proposals": props,
        "plan_ms": plan_ms,
        "plan_status": status,
        "plan_certified": certified,
        "plan_blended": blended,
        # early replans (EvalConfig.monitor): one row each, [episode index, phase, step]
        "early_index": np.array([r[:3] for r in early], dtype=np.int64).reshape(-1, 3),
        "early_plans": (np.stack(early_q).astype(np.float32) if early_q
                        else np.zeros((0, T, N_JOINTS), dtype=np.float32)),
        "early_ms": np.array([r[3] for r in early], dtype=float),
        "early_status": np.array([r[4] for r in early], dtype="<U32"),
        "early_certified": np.array([r[5] for r in early], dtype=np.int8),
        "early_resumed": np.array([r[6] for r in early], dtype=bool),
        # every planner.resume try (EvalConfig.resume), found or not: its wall ms, and whether it found a plan
        "resume_ms": np.array(resume_ms, dtype=float),
        "resume_found": np.array(resume_found, dtype=bool),
        "monitor_ms": np.array(monitor_ms, dtype=float),
        "monitor_clear": np.array(monitor_clear, dtype=bool),
        "pos_err_m": np.stack([m.pos_err_m for m in metrics]),
        "ang_err_rad": np.stack([m.ang_err_rad for m in metrics]),
        "sphere_collides": np.array([[c.collides for c in m.sphere] for m in metrics]),
        "sphere_first_step": np.array([[c.first_step for c in m.sphere] for m in metrics], dtype=np.int64),
        "sphere_min_dist": np.stack([np.stack([c.min_distance for c in m.sphere]) for m in metrics]),
        "mesh_collides": (np.array([[c.collides for c in ms] for ms in meshes]) if mesh_ok
                          else np.zeros((E, 3), dtype=bool)),
        "mesh_first_step": (np.array([[c.first_step for c in ms] for ms in meshes], dtype=np.int64) if mesh_ok
                            else np.full((E, 3), -1, dtype=np.int64)),
        "mesh_min_dist": (np.stack([np.stack([c.min_distance for c in ms]) for ms in meshes]) if mesh_ok
                          else np.full((E, 3, T), np.nan)),
        **_substep_arrays(records, metrics),
    }


def _substep_arrays(records: Sequence[EpisodeRecord], metrics: list[EpisodeMetrics]) -> dict:
    """The substep arrays of a run (absent where no episode was checked at its substeps): ``q_sub``
    and, per check (``sphere_sub_*``, ``mesh_sub_*``), ``collides``, ``first_step``, ``first_time``,
    ``min_dist`` and ``exact_checks``."""
    out = {}
    qs = [q for r in records if (q := getattr(r, "q_sub", None)) is not None]
    if len(qs) == len(records):
        out["q_sub"] = np.stack(qs).astype(np.float32)
    for key, attr in (("sphere_sub", "sphere_sub"), ("mesh_sub", "mesh_sub")):
        if not all(getattr(m, attr) is not None for m in metrics):
            continue
        cs = [getattr(m, attr) for m in metrics]
        out[f"{key}_collides"] = np.array([[c.collides for c in row] for row in cs])
        out[f"{key}_first_step"] = np.array([[c.first_step for c in row] for row in cs], dtype=np.int64)
        out[f"{key}_first_time"] = np.array([[c.first_time for c in row] for row in cs], dtype=np.float64)
        out[f"{key}_min_dist"] = np.stack([np.stack([c.min_distance for c in row]) for row in cs])
        out[f"{key}_exact_checks"] = np.array([[c.exact_checks for c in row] for row in cs], dtype=np.int64)
    return out


def _meta(result: RunResult, npz_name: str) -> dict:
    cfg = result.config
    return {
        "format": RUN_FORMAT,
        "name": result.name,
        "model": result.model,
        "refine": result.refine,
        "forecast": result.forecast,
        "summary": result.summary,
        "config": cfg.to_dict(),
        "config_fingerprint": cfg.fingerprint(),
        "placement": cfg.ghost_placement,
        "x_offset": cfg.ghost_x_offset,
        "dt": cfg.dt,
        "steps_per_phase": cfg.steps_per_phase,
        "phases": ["pick", "place", "retract"],
        "source": result.source,
        "episodes_fingerprint": result.extra.get("episodes_fingerprint"),
        "sphere_model_sha256": result.extra.get("sphere_model_sha256"),
        "code_fingerprint": result.extra.get("code_fingerprint"),
        "planner_fingerprint": result.extra.get("planner_fingerprint"),
        "episode_ids": [int(v) for v in result.arrays["episode_ids"]],
        "episodes": result.episodes,
        "wall_s": result.wall_s,
        "created_unix": time.time(),
        "arrays": npz_name,
        "extra": result.extra,
    }


def save_run(result: RunResult, out_dir: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``<out_dir>/<safe name>.json`` and ``.npz`` atomically; returns the two paths."""
    from ..datasets.storage import save_npz_atomic, write_json_atomic

    out = Path(out_dir)
    stem = safe_name(result.name)
    npz, js = out / f"{stem}.npz", out / f"{stem}.json"
    save_npz_atomic(npz, **result.arrays)
    write_json_atomic(js, _meta(result, npz.name))
    result.paths = (js, npz)
    return js, npz


#: keys every run file's JSON has (what :func:`load_run` needs), and arrays every ``.npz`` has
_RUN_KEYS = {"format": str, "name": str, "model": str, "refine": bool, "config": dict, "summary": dict,
             "episodes": list, "arrays": str}
_RUN_ARRAYS = ("episode_ids", "q", "targets")


def load_run(path: str | os.PathLike, *, arrays: bool = True) -> RunResult:
    """Load a run file (the ``.json``, or its stem / the ``.npz`` beside it).

    Raises:
        MissingFileError: the ``.json`` (or, with ``arrays``, its ``.npz``) does not exist.
        FileFormatError: the file is not a run file of this format, or is damaged: not JSON, keys
            missing or of the wrong type, settings the evaluation does not know, an ``.npz`` that is
            truncated, not an npz archive, or lacks the arrays of a run. The message names the file
            and what is wrong (``field`` is ``"run"``).
    """
    from ..errors import FileFormatError, MissingFileError

    p = Path(path)
    if p.suffix != ".json":
        p = p.with_suffix(".json")
    if not p.is_file():
        raise MissingFileError("run", p, "no such run file (expected the .json written by the evaluation)")
    try:
        meta = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise FileFormatError("run", p, f"not a readable JSON run file ({type(exc).__name__}: {exc})") from None
    if not isinstance(meta, dict):
        raise FileFormatError("run", p, f"not a run file: the JSON is a {type(meta).__name__}, not an object")
    if meta.get("format") != RUN_FORMAT:
        raise FileFormatError("run", p, f"not a {RUN_FORMAT} file (format {meta.get('format')!r})")
    for key, typ in _RUN_KEYS.items():
        if key not in meta:
            raise FileFormatError("run", p, f"damaged run file: the key {key!r} is missing")
        if not isinstance(meta[key], typ):
            raise FileFormatError("run", p, f"damaged run file: {key!r} is a {type(meta[key]).__name__}, "
                                            f"expected a {typ.__name__}")
    if "forecast" not in meta or not (meta["forecast"] is None or isinstance(meta["forecast"], str)):
        raise FileFormatError("run", p, "damaged run file: 'forecast' is missing or not a string / null")
    npz_name = meta["arrays"]
    if Path(npz_name).name != npz_name or not npz_name.endswith(".npz"):
        raise FileFormatError("run", p, f"damaged run file: 'arrays' must name an .npz beside it, got {npz_name!r}")
    if not all(isinstance(ep, dict) for ep in meta["episodes"]):
        raise FileFormatError("run", p, "damaged run file: 'episodes' must be a list of objects")
    try:
        summary = upgrade_summary(meta["summary"])
        config = EvalConfig.from_dict(meta["config"])
    except (HybridPlannerError, KeyError, TypeError, ValueError) as exc:
        raise FileFormatError("run", p, f"damaged run file: its summary or config cannot be read "
                                        f"({type(exc).__name__}: {exc})") from None
    meta["summary"] = summary
    for ep in meta["episodes"]:
        for k in ("sphere_substep", "mesh_substep", "success_substep", "success_mesh_substep"):
            ep.setdefault(k, None)
    npz = p.parent / npz_name
    data = {}
    if arrays:
        if not npz.is_file():
            raise MissingFileError("run", npz, f"the arrays of the run file {str(p)!r} are missing")
        try:
            with np.load(npz, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except Exception as exc:  # zipfile, zlib, numpy format and OS errors all mean: damaged
            raise FileFormatError("run", npz, f"damaged or not an npz archive of a run ({type(exc).__name__}: "
                                              f"{exc})") from None
        missing = [k for k in _RUN_ARRAYS if k not in data]
        if missing:
            raise FileFormatError("run", npz, f"not the arrays of a run: {', '.join(missing)} missing")
        E = data["episode_ids"].shape[0] if data["episode_ids"].ndim == 1 else -1
        q = data["q"]
        if E < 0 or q.ndim != 4 or q.shape[0] != E or q.shape[-1] != N_JOINTS or data["targets"].shape[:1] != (E,):
            raise FileFormatError("run", npz, f"damaged run arrays: episode_ids {data['episode_ids'].shape}, q "
                                              f"{q.shape} (expected (episodes, 3, steps, {N_JOINTS})), targets "
                                              f"{data['targets'].shape}")
    return RunResult(name=meta["name"], model=meta["model"], refine=meta["refine"], forecast=meta["forecast"],
                     config=config, summary=meta["summary"], episodes=meta["episodes"],
                     arrays=data, source=meta.get("source", ""), wall_s=meta.get("wall_s", 0.0),
                     paths=(p, npz), extra=meta.get("extra", {}))


def _progress(name: str, i: int, n: int, t0: float, stream=None) -> None:
    stream = stream if stream is not None else sys.stderr  # looked up now: sys.stderr may have been replaced
    el = time.perf_counter() - t0
    eta = el / max(i, 1) * (n - i)
    stream.write(f"\r  {name}: episode {i}/{n}  {el:6.1f} s elapsed, ~{eta:5.0f} s left ")
    if i == n:
        stream.write("\n")
    stream.flush()


def metric_tools(cfg: EvalConfig,
                 robot: RobotModel) -> tuple[MeshDistanceChecker | None, tuple[LinkReach, LinkReach] | None]:
    """(exact-mesh checker or None, link reaches for the substep check or None) of ``cfg``."""
    from ..robot.mesh_distance import MeshDistanceChecker

    checker = (MeshDistanceChecker(robot, placement=cfg.ghost_placement, x_offset=cfg.ghost_x_offset,
                                   geometry=cfg.mesh_geometry, check_limits=False) if cfg.mesh_check else None)
    reach = None
    if checker is not None and cfg.substep_check:
        reach = (link_reach(checker.robot, checker.links_a.names), link_reach(checker.second, checker.links_b.names))
    return checker, reach


def _run_here(executor, planner, episodes: list[EvalEpisode], cfg: EvalConfig, name: str | None,
              t0: float) -> tuple[list, list[EpisodeMetrics]]:
    """Execute the episodes one after the other in this process: (records, metrics)."""
    from ..robot import load_panda
    from .executor import Executor

    own = executor is None
    ex = executor or Executor(cfg)
    robot = load_panda()
    checker, reach = metric_tools(cfg, robot)
    records, metrics = [], []
    try:
        for i, ep in enumerate(episodes):
            rec = ex.run_episode(planner, ep)
            records.append(rec)
            metrics.append(episode_metrics(rec, config=cfg, robot=robot, mesh_checker=checker, reach=reach))
            if name is not None:
                _progress(name, i + 1, len(episodes), t0)
    finally:
        if own:
            ex.close()
    return records, metrics


@dataclass(frozen=True)
class _Given:
    """A planner factory that hands out a planner built by the caller (sent to the workers pickled)."""

    planner: object

    def __call__(self):
        return self.planner


class _RayEvalWorker:
    """A Ray worker's planner, PyBullet executor and metric checkers for one run (built once per worker)."""

    def __init__(self, planner_factory, config: EvalConfig):
        from ..robot import load_panda
        from .executor import Executor

        self.config = config
        self.planner = planner_factory()
        self.executor = Executor(config)
        self.robot = load_panda()
        self.checker, self.reach = metric_tools(config, self.robot)

    def run(self, episode: EvalEpisode) -> tuple:
        rec = self.executor.run_episode(self.planner, episode)
        m = episode_metrics(rec, config=self.config, robot=self.robot, mesh_checker=self.checker, reach=self.reach)
        return rec.phases, rec.wall_s, m  # the driver has the episode

    def close(self) -> None:
        self.executor.close()


def _ray_episode_task(token: str, planner_factory, config: EvalConfig, episode: EvalEpisode) -> tuple:
    """One episode on a Ray worker: (phase records, wall s, metrics)."""
    from ..cluster import worker_cached

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    return worker_cached("eval", token, lambda: _RayEvalWorker(planner_factory, config)).run(episode)


def _run_on_ray(cluster: RayConfig, planner_factory, episodes: list[EvalEpisode], cfg: EvalConfig, name: str | None,
                t0: float) -> tuple[list, list[EpisodeMetrics], dict]:
    """Execute the episodes as Ray tasks, one each (:func:`hybrid_planner.cluster.map_tasks`): (records,
    metrics, where they ran)."""
    import uuid

    from ..cluster import map_tasks, ray_session
    from .executor import EpisodeRecord

    progress = None if name is None else (lambda i, n: _progress(name, i, n, t0))
    with ray_session(cluster) as session:
        where = {"backend": "ray", **session.describe()}
        outs = map_tasks(session, _ray_episode_task, episodes, shared=(uuid.uuid4().hex, planner_factory, cfg),
                         label=lambda i: f"episode {episodes[i].episode_id}", progress=progress)
    records = [EpisodeRecord(episode=ep, phases=phases, wall_s=wall) for ep, (phases, wall, _) in zip(episodes, outs)]
    return records, [m for _, _, m in outs], where


def run_config(name: str, planner: PlannerLike, episodes: list[EvalEpisode], config: EvalConfig | None = None, *,
               model: str | None = None, refine: bool | None = None, forecast: str | None = None,
               out_dir: str | os.PathLike | None = None, resume: bool = True, progress: bool = True,
               source: str = "", executor: Executor | None = None, cluster: RayConfig | None = None,
               planner_factory: Callable[[], PlannerLike] | None = None) -> RunResult:
    """Execute ``episodes`` with ``planner`` in PyBullet, compute the metrics, write the run file.

    Args:
        name: the configuration's label (file stem after :func:`safe_name`).
        planner: anything with ``plan(observation)`` (see :mod:`hybrid_planner.evaluation.executor`).
        episodes: :class:`EvalEpisode` list.
        config: :class:`EvalConfig`.
        model, refine, forecast: labels (default: the planner's ``name`` / ``refine`` / ``forecast``).
        out_dir: where to write the run file (None: nothing written).
        resume: load an existing run file with the same name, settings and episodes instead of running.
        progress: print progress to stderr.
        executor: reuse an :class:`~hybrid_planner.evaluation.executor.Executor` (its config must be ``config``).
        cluster: a :class:`hybrid_planner.cluster.RayConfig`: run one episode per Ray task (the ``cluster``
            extra) instead of here; the run file is the same (``extra["backend"]`` says where it ran).
        planner_factory: with ``cluster``: a picklable callable with no arguments that builds the planner
            on each worker (default: ``planner`` itself is sent to the workers).
    """
    cfg = config or EvalConfig()
    if not episodes:
        raise ShapeError("episodes", "need at least one episode")
    model = model if model is not None else getattr(planner, "name", type(planner).__name__)
    refine = bool(refine if refine is not None else getattr(planner, "refine", False))
    forecast = forecast if forecast is not None else getattr(planner, "forecast", None)
    ids = [int(ep.episode_id) for ep in episodes]
    keys: dict[str, Any] = {"episodes_fingerprint": episodes_fingerprint(episodes),
                            "planner_fingerprint": planner_fingerprint(planner),
                            "sphere_model_sha256": _sphere_sha(episodes), "code_fingerprint": code_fingerprint()}
    if out_dir is not None and resume:
        js = Path(out_dir) / f"{safe_name(name)}.json"
        if js.is_file():
            try:
                old = load_run(js)
                meta = json.loads(js.read_text())
                if (meta.get("config_fingerprint") == cfg.fingerprint() and meta.get("episode_ids") == ids
                        and all(meta.get(k) == v for k, v in keys.items())):
                    if progress:
                        print(f"  {name}: loaded {js} (same settings and episodes)", file=sys.stderr)
                    return old
            except (InputError, KeyError, ValueError, OSError):
                pass
    if cluster is not None and executor is not None:
        raise InputError("executor", "runs the episodes here; it cannot be combined with cluster=")
    placements = {ep.placement for ep in episodes} | {cfg.ghost_placement}
    if len(placements) != 1:
        raise InputError("episodes", f"episodes placed with {sorted(placements)} but the config says "
                                     f"{cfg.ghost_placement!r}")
    t0 = time.perf_counter()
    if cluster is not None:
        records, metrics, keys["backend"] = _run_on_ray(cluster, planner_factory or _Given(planner), episodes, cfg,
                                                        name if progress else None, t0)
    else:
        records, metrics = _run_here(executor, planner, episodes, cfg, name if progress else None, t0)
    summary = {"name": name, "model": model, "refine": refine, "forecast": forecast, **summarize(metrics)}
    result = RunResult(name=name, model=model, refine=refine, forecast=forecast, config=cfg, summary=summary,
                       episodes=[m.to_dict() for m in metrics], arrays=run_arrays(records, metrics, cfg),
                       source=source, wall_s=time.perf_counter() - t0, extra=dict(keys))
    if out_dir is not None:
        save_run(result, out_dir)
    return result

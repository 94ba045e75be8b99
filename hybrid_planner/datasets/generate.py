"""Generating the two datasets with the expert, in resumable, atomically written chunks.

Work is split into *attempts* (one candidate episode each) grouped in chunks of
``chunk_size`` attempts. Attempt ``a`` draws all its randomness from
``SeedSequence([seed, dataset_code, a])``, so an attempt's outcome depends neither on the
number of workers nor on interruptions. Each finished chunk is written atomically to
``<work_dir>/<name>/chunk_XXXXX.npz`` (kept episodes + a JSON log of every phase attempt,
failures included); a restart skips the chunks on disk, so an interruption loses at most
the chunks in flight and never duplicates anything. The dataset is the first
``n_episodes`` kept episodes in attempt order (:func:`assemble`). With several workers, a worker's
exception is raised in the parent, and a worker that dies without one (SIGKILL, the out-of-memory
killer, ``os._exit``) raises :class:`~hybrid_planner.errors.WorkerDiedError`; either way every
worker is stopped and rerunning resumes.

Episode (both datasets): start at ``HOME_Q``; pick (target in the pick area), place (target
in the place area), retract (back to the home end-effector pose, IK seeded at ``HOME_Q``);
each phase starts where the previous ended, at rest. A phase that fails (IK, optimiser,
collision) is recorded in the log and its target resampled (``max_phase_attempts`` times;
the retract target is fixed, so only its IK restarts differ); an episode whose phase
cannot be planned is dropped and the next attempt starts afresh. Failed plans are never
written as data.

* **ghost** — :data:`~hybrid_planner.scenes.GHOST_RECORDING_SCENE`: the bar (as spheres of
  ``bar_sphere_radius``) and the random sphere are static obstacles.
* **collision_avoidance** — :data:`~hybrid_planner.scenes.COLLISION_AVOIDANCE_SCENE` (or a
  scene passed in): a ghost episode drawn at random from the ghost dataset, placed opposite
  (``placement``) and delayed by a random offset. Every phase is planned three ways from the
  same start and target: ghost-unaware (no obstacles: the naive plan), ``static_initial`` and
  ``time_indexed``; each is checked against the *moving* ghost at every step and
  ``check_substeps`` interpolated sub-steps. The phase is kept when the plan of
  ``obstacle_mode`` (default ``time_indexed``) succeeded and is collision-free.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import multiprocessing as mp
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validate import check_choice, check_positive_int, check_range
from ..errors import InputError, OutOfRangeError
from ..expert.optimizer import OBSTACLE_MODES, ExpertConfig, min_clearance_profile, plan_phase
from ..robot.limits import N_JOINTS, STEPS_PER_PHASE
from .storage import (
    DATASET_NAMES,
    FORMAT,
    N_PHASES,
    PHASES,
    Dataset,
    dataset_path,
    ghost_fingerprint,
    load_dataset,
    save_npz_atomic,
    write_json_atomic,
)

if TYPE_CHECKING:
    from ..cluster import RayConfig, RaySession
    from ..robot.spheres import SphereModel
    from ..scenes import Scene

__all__ = ["GenerationConfig", "default_config", "run_attempt", "run_chunk", "compute_chunk", "write_chunk",
           "generate", "assemble",
           "chunk_dir", "FULL_SIZES", "GenerationError", "load_chunks", "read_attempt_log"]

#: Thesis sizes.
FULL_SIZES = {"ghost": 2000, "collision_avoidance": 501}
_CODES = {"ghost": 1, "collision_avoidance": 2}


@dataclass(frozen=True)
class GenerationConfig:
    """What to generate (validated; stored with the dataset).

    Attributes:
        name: ``"ghost"`` or ``"collision_avoidance"``.
        n_episodes: kept episodes wanted (>= 1).
        seed: base seed.
        scene: a :class:`~hybrid_planner.scenes.Scene` (default: the dataset's shipped scene).
        expert: :class:`~hybrid_planner.expert.ExpertConfig`.
        obstacle_mode: collision-avoidance: the expert's mode for the kept plan.
        placement: collision-avoidance: ``"mirror_x"`` (thesis) or ``"rotate_180"``; None: the scene's.
        max_phase_attempts: targets tried per phase before the episode is dropped.
        chunk_size: attempts per chunk file.
        check_substeps: samples per step interval of the collision check against the moving ghost.
        check_margin: m, a phase collides when a sphere pair comes closer than this.
        bar_sphere_radius: m, radius of the spheres that cover the bar.
        diagnostics: collision-avoidance: also plan the other obstacle mode (for the statistics); the
            naive (ghost-unaware) plan is always made.
        diagnostics_every: the other mode is planned on attempts ``a % diagnostics_every == 0`` only
            (it costs as much as the kept plan; a quarter of the attempts gives its rejection fraction).
        max_attempts_factor: generation stops with :class:`GenerationError` after
            ``max(chunk_size, max_attempts_factor * n_episodes)`` attempts without enough kept episodes.
        n_eval: collision-avoidance: episodes in the evaluation split.
        split_from: collision-avoidance: the evaluation split is drawn among the first ``split_from``
            episodes exactly as a dataset of that many episodes draws it, and every later episode is
            training; so a larger dataset generated with the same seed keeps the evaluation (and
            validation / test) episodes of the shipped one (``split_from=501``) and only adds training
            episodes. None (default): ``n_episodes``. ``n_eval < split_from <= n_episodes``.
        ghost_dir: folder of the ghost dataset that collision-avoidance episodes use (default shipped).
    """

    name: str
    n_episodes: int
    seed: int = 0
    scene: Scene = None  # type: ignore[assignment]  # None: the dataset's shipped scene, set in __post_init__
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    obstacle_mode: str = "time_indexed"
    placement: str | None = None
    max_phase_attempts: int = 5
    chunk_size: int = 10
    check_substeps: int = 4
    check_margin: float = 0.0
    bar_sphere_radius: float = 0.04
    diagnostics: bool = True
    diagnostics_every: int = 4
    max_attempts_factor: int = 20
    n_eval: int = 101
    split_from: int | None = None
    ghost_dir: str | None = None

    def __post_init__(self):
        from ..scenes import COLLISION_AVOIDANCE_SCENE, GHOST_PLACEMENTS, GHOST_RECORDING_SCENE, Scene

        check_choice("name", self.name, DATASET_NAMES)
        check_positive_int("n_episodes", self.n_episodes)
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise OutOfRangeError("seed", f"expected an integer >= 0, got {self.seed!r}")
        scene = self.scene
        if scene is None:
            scene = GHOST_RECORDING_SCENE if self.name == "ghost" else COLLISION_AVOIDANCE_SCENE
        if not isinstance(scene, Scene):
            raise InputError("scene", f"expected a Scene, got {type(scene).__name__}")
        if self.name == "collision_avoidance":
            placement = self.placement or scene.ghost_placement or "mirror_x"
            check_choice("placement", placement, GHOST_PLACEMENTS)
            if scene.ghost_placement != placement:
                scene = dataclasses.replace(scene, ghost_placement=placement)
            object.__setattr__(self, "placement", placement)
        object.__setattr__(self, "scene", scene)
        if not isinstance(self.expert, ExpertConfig):
            raise InputError("expert", f"expected an ExpertConfig, got {type(self.expert).__name__}")
        check_choice("obstacle_mode", self.obstacle_mode, OBSTACLE_MODES)
        check_positive_int("max_phase_attempts", self.max_phase_attempts)
        check_positive_int("chunk_size", self.chunk_size)
        check_positive_int("diagnostics_every", self.diagnostics_every)
        check_positive_int("max_attempts_factor", self.max_attempts_factor)
        check_positive_int("check_substeps", self.check_substeps)
        check_range("check_margin", self.check_margin, -0.1, 0.5)
        check_range("bar_sphere_radius", self.bar_sphere_radius, 0.005, 0.5)
        if self.name == "collision_avoidance":
            if isinstance(self.n_eval, bool) or not isinstance(self.n_eval, (int, np.integer)) or not 0 <= self.n_eval < self.n_episodes:
                raise OutOfRangeError("n_eval", f"must be an integer in [0, n_episodes - 1 = {self.n_episodes - 1}], got {self.n_eval!r}")
            if self.split_from is not None and (isinstance(self.split_from, bool)
                                                or not isinstance(self.split_from, (int, np.integer))
                                                or not self.n_eval < self.split_from <= self.n_episodes):
                raise OutOfRangeError("split_from", f"must be None or an integer in [n_eval + 1 = {self.n_eval + 1}, "
                                                    f"n_episodes = {self.n_episodes}], got {self.split_from!r}")
        elif self.split_from is not None:
            raise InputError("split_from", "only the collision-avoidance dataset has an evaluation split")

    def to_dict(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if k not in ("scene", "expert")}
        d["scene"] = self.scene.to_dict()
        d["expert"] = self.expert.to_dict()
        return d

    def fingerprint(self) -> str:
        """Hash of everything that changes an attempt's outcome (not n_episodes / n_eval / split_from)."""
        d = self.to_dict()
        for k in ("n_episodes", "n_eval", "split_from", "ghost_dir", "max_attempts_factor"):
            d.pop(k, None)
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def default_config(name: str, n_episodes: int | None = None, **kwargs: Any) -> GenerationConfig:
    """The shipped datasets' configuration (thesis sizes by default)."""
    check_choice("name", name, DATASET_NAMES)
    n = FULL_SIZES[name] if n_episodes is None else n_episodes
    if name == "ghost":
        kwargs.setdefault("chunk_size", 20)
    return GenerationConfig(name=name, n_episodes=n, **kwargs)


def chunk_dir(work_dir: str | os.PathLike, cfg: GenerationConfig) -> Path:
    return Path(work_dir) / cfg.name


# ============================================================================ one attempt
class _Context:
    """Per-process state: models, the ghost dataset, static obstacle spheres."""

    def __init__(self, cfg: GenerationConfig):
        from ..robot import HOME_Q, load_panda
        from ..robot.spheres import load_sphere_model

        self.cfg = cfg
        self.robot = load_panda()
        self.home_q = np.array(cfg.scene.home_q)
        self.HOME_Q = np.array(HOME_Q)
        self.static = cfg.scene.static_obstacle_spheres(cfg.bar_sphere_radius)
        self.ghost: Dataset | None = None
        self.ghost_q: np.ndarray | None = None  # (E, 102, 7) rad, the ghost dataset's joints
        if cfg.name == "collision_avoidance":
            # the ghost's recorded spheres and our own use the model the ghost dataset was made with
            self.ghost = load_dataset("ghost", cfg.ghost_dir)
            self.ghost_q = self.ghost.arrays["q"].astype(np.float64).reshape(self.ghost.episodes, -1, N_JOINTS)
            self.spheres = self.ghost.sphere_model
        else:
            self.spheres = load_sphere_model("panda")
        self.spheres_sha256 = spheres_sha256(self.spheres)
        self._ghost_cache: dict = {}

    def ghost_spheres(self, ghost_episode: int, offset: int) -> np.ndarray:
        """(102, 61, 4) placed ghost spheres seen at our global steps 0..101."""
        from ..robot.sphere_kinematics import sphere_positions
        from ..scenes import ghost_step_index, place_ghost_spheres

        key = ghost_episode
        if key not in self._ghost_cache:
            if len(self._ghost_cache) > 64:
                self._ghost_cache.clear()
            assert self.ghost_q is not None  # only collision-avoidance contexts see a ghost
            rec = sphere_positions(self.robot, self.spheres, self.ghost_q[ghost_episode], check_limits=False)
            self._ghost_cache[key] = place_ghost_spheres(self.cfg.scene, rec)
        rec = self._ghost_cache[key]
        n = self.cfg.scene.n_steps_total
        return rec[ghost_step_index(np.arange(n), offset, rec.shape[0])]


def spheres_sha256(model: SphereModel) -> str:
    """Hash of a sphere model's links, centres and radii (what changes collision results)."""
    h = hashlib.sha256()
    h.update("|".join(model.links).encode())
    h.update(np.ascontiguousarray(model.centers_link, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(model.radii, dtype=np.float64).tobytes())
    return h.hexdigest()


def _rng(cfg: GenerationConfig, attempt: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(cfg.seed), _CODES[cfg.name], int(attempt)]))


def _plan_summary(res, collides: bool | None, clearance: float | None) -> dict:
    return {"status": res.status, "success": bool(res.success), "collides_moving": collides,
            "clearance_moving_m": clearance, "iterations": int(res.iterations),
            "time_ik_s": round(res.time_ik_s, 5), "time_opt_s": round(res.time_opt_s, 5)}


def run_attempt(ctx: _Context, attempt: int) -> dict:
    """Plan one candidate episode. Returns ``{"kept": bool, "log": [...], ...arrays}``."""
    from ..scenes import home_ee_pose, sample_ghost_offset, sample_static_sphere, sample_target

    cfg = ctx.cfg
    scene = cfg.scene
    rng = _rng(cfg, attempt)
    out: dict[str, Any] = {"attempt": int(attempt), "kept": False, "log": []}
    static = ctx.static
    if cfg.name == "ghost":
        sphere = sample_static_sphere(scene, rng) if scene.has_random_sphere else None
        if sphere is not None:
            static = np.concatenate([static, sphere[None]], axis=0)
            out["static_sphere"] = sphere
        ghost = None
    else:
        assert ctx.ghost is not None  # a collision-avoidance context holds the ghost dataset
        gep = int(rng.integers(ctx.ghost.episodes))
        off = sample_ghost_offset(scene, rng)
        out["ghost_episode"], out["ghost_offset"] = gep, off
        ghost = ctx.ghost_spheres(gep, off)
    retract_target = home_ee_pose(ctx.robot, ctx.home_q)
    q_start = ctx.home_q.copy()
    qs, targets = [], []
    T = STEPS_PER_PHASE
    for ph, phase_name in enumerate(PHASES):
        area = scene.pick_area if ph == 0 else scene.place_area
        moving = None if ghost is None else ghost[ph * T:(ph + 1) * T]
        kept_q = None
        for k in range(cfg.max_phase_attempts):
            target = retract_target if ph == 2 else sample_target(area, rng, scene.yaw_range)
            ik_seed = ctx.HOME_Q if ph == 2 else q_start
            entry: dict[str, Any] = {"phase": ph, "try": k}
            if cfg.name == "ghost":
                res = plan_phase(q_start, target, static_obstacles=static if len(static) else None,
                                 config=cfg.expert, ik_seed_q=ik_seed, seed=rng, robot=ctx.robot,
                                 sphere_model=ctx.spheres)
                entry["plan"] = _plan_summary(res, None, None)
                ok = res.success
            else:
                assert moving is not None  # collision avoidance: the ghost moves through every phase
                sub = np.random.default_rng(rng.integers(2**63))  # same IK restarts for every mode
                seed_state = sub.bit_generator.state
                plans = {}
                modes = ["naive", cfg.obstacle_mode]
                if cfg.diagnostics and attempt % cfg.diagnostics_every == 0:
                    modes = ["naive"] + [m for m in OBSTACLE_MODES]
                for mode in modes:
                    g = np.random.default_rng()
                    g.bit_generator.state = seed_state
                    if mode == "naive":
                        r = plan_phase(q_start, target, config=cfg.expert, ik_seed_q=ik_seed, seed=g,
                                       robot=ctx.robot, sphere_model=ctx.spheres)
                    else:
                        r = plan_phase(q_start, target, moving_obstacles=moving, obstacle_mode=mode,
                                       config=cfg.expert, ik_seed_q=ik_seed, seed=g, robot=ctx.robot,
                                       sphere_model=ctx.spheres)
                    coll, clear = None, None
                    if r.q is not None:
                        prof = min_clearance_profile(r.q, moving, substeps=cfg.check_substeps, robot=ctx.robot,
                                                     sphere_model=ctx.spheres)
                        clear = float(prof.min())
                        coll = bool(clear < cfg.check_margin)
                    plans[mode] = (r, coll, clear)
                    entry[mode] = _plan_summary(r, coll, clear)
                res, coll, _ = plans[cfg.obstacle_mode]
                ok = bool(res.success and coll is False)
            entry["kept"] = bool(ok)
            out["log"].append(entry)
            if ok:
                kept_q = res.q
                break
            if res.status == "start_in_collision":
                break  # no other target can help: the start itself is hit
        if kept_q is None:
            out["dropped_at_phase"] = ph
            return out
        qs.append(kept_q)
        targets.append(target)
        q_start = kept_q[-1].copy()
    out["kept"] = True
    out["q"] = np.stack(qs)
    out["targets"] = np.stack(targets)
    return out


def compute_chunk(cfg: GenerationConfig, chunk: int, ctx: _Context | None = None) -> tuple[dict, dict]:
    """Run the attempts of one chunk without writing anything: ``(arrays, meta)`` of its file.

    What :func:`run_chunk` writes; a cluster backend (:mod:`hybrid_planner.cluster`) runs this on a
    worker and writes the result on the driver with :func:`write_chunk`, so workers need no shared
    folder and a killed worker can leave nothing behind."""
    t0 = time.perf_counter()
    ctx = ctx or _Context(cfg)
    results = [run_attempt(ctx, a) for a in range(chunk * cfg.chunk_size, (chunk + 1) * cfg.chunk_size)]
    kept = [r for r in results if r["kept"]]
    E = len(kept)
    arrays = {
        "attempt": np.array([r["attempt"] for r in kept], dtype=np.int64),
        "q": np.array([r["q"] for r in kept], dtype=np.float32).reshape(E, N_PHASES, STEPS_PER_PHASE, N_JOINTS),
        "targets": np.array([r["targets"] for r in kept], dtype=np.float64).reshape(E, N_PHASES, 7),
    }
    if cfg.name == "ghost":
        arrays["static_sphere"] = np.array([r.get("static_sphere", np.zeros(4)) for r in kept]).reshape(E, 4)
    else:
        arrays["ghost_episode"] = np.array([r["ghost_episode"] for r in kept], dtype=np.int64)
        arrays["ghost_offset"] = np.array([r["ghost_offset"] for r in kept], dtype=np.int64)
    wall = time.perf_counter() - t0
    log = [{"attempt": r["attempt"], "kept": r["kept"], "dropped_at_phase": r.get("dropped_at_phase"),
            **({"ghost_episode": r["ghost_episode"], "ghost_offset": r["ghost_offset"]} if "ghost_episode" in r else {}),
            "phases": r["log"]} for r in results]
    meta = {"chunk": chunk, "fingerprint": cfg.fingerprint(), "wall_s": wall, "pid": os.getpid(),
            "spheres_sha256": ctx.spheres_sha256, "log": log}
    return arrays, meta


def write_chunk(cfg: GenerationConfig, work_dir: str | os.PathLike, arrays: dict, meta: dict) -> dict:
    """Write ``chunk_XXXXX.npz`` (``meta["chunk"]``) atomically from :func:`compute_chunk`'s result;
    returns the chunk's summary."""
    chunk = int(meta["chunk"])
    path = chunk_dir(work_dir, cfg) / f"chunk_{chunk:05d}.npz"
    save_npz_atomic(path, meta=np.array(json.dumps(meta)), **arrays)
    return {"chunk": chunk, "kept": int(arrays["attempt"].shape[0]), "attempts": len(meta["log"]),
            "wall_s": meta["wall_s"], "phases": sum(len(e["phases"]) for e in meta["log"])}


def run_chunk(cfg: GenerationConfig, work_dir: str | os.PathLike, chunk: int, ctx: _Context | None = None) -> dict:
    """Run the attempts of one chunk and write ``chunk_XXXXX.npz`` atomically. Returns a summary."""
    arrays, meta = compute_chunk(cfg, chunk, ctx)
    return write_chunk(cfg, work_dir, arrays, meta)


# ============================================================================ driver
#: Test hook, read by the pool worker (:func:`_worker_run`; on Ray by the driver, which hands it to the
#: tasks) and never set by the package: a chunk
#: index ``"C"``; the worker that starts chunk C kills itself with SIGKILL before writing it, as the
#: out-of-memory killer would (``"C:exit"``: ``os._exit(3)`` instead). Used by tests/test_workers.py.
TEST_KILL_AT_CHUNK_ENV = "HYBRID_PLANNER_TEST_KILL_WORKER_AT_CHUNK"

#: s, how long a stopped pool's workers get to exit after SIGTERM before SIGKILL.
_STOP_GRACE_S = 5.0

_WORKER_CTX: dict = {}
_IDLE = -1  # a board cell's chunk while its worker holds none


def _worker_init(cfg_dict_bytes: bytes, board=None, n_joined=None):
    """Set up a worker. An exception here is kept and raised by the worker's first task: raised from
    the initializer, it would only break the pool (``multiprocessing.Pool`` even replaced the dead
    worker, forever), and the parent would not see it.

    ``board`` / ``n_joined``: :class:`_Board`'s shared cells and counter; the worker takes the next
    free slot and records there its pid and the chunk it holds. SIGINT is ignored: Ctrl-C reaches
    the whole process group, and the parent stops the workers itself; a worker whose parent is gone
    ends itself (:func:`_exit_with_parent`)."""
    import pickle

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_with_parent()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _WORKER_CTX.clear()
    if board is not None:
        with n_joined.get_lock():
            slot = n_joined.value
            n_joined.value += 1
        if 2 * slot + 1 < len(board):
            board[2 * slot], board[2 * slot + 1] = os.getpid(), _IDLE
            _WORKER_CTX["board"] = (board, slot)
    try:
        cfg = pickle.loads(cfg_dict_bytes)
        _WORKER_CTX["cfg"] = cfg
        _WORKER_CTX["ctx"] = _Context(cfg)
    except BaseException as exc:  # noqa: BLE001 — re-raised in the parent through the first task
        _WORKER_CTX["error"] = exc


def _exit_with_parent(poll_s: float = 1.0) -> None:
    """End this worker (``os._exit(1)``) within ``poll_s`` s of its parent's death: a parent killed by
    SIGKILL or the out-of-memory killer cannot stop its workers, which would otherwise wait on the
    task queue forever (they hold its write end themselves). A daemon thread polls ``os.getppid()``."""
    import threading

    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _hold(chunk: int) -> None:
    """Record on the board the chunk this worker holds (``_IDLE``: none); a plain shared-memory store,
    readable whenever the worker dies."""
    if "board" in _WORKER_CTX:
        board, slot = _WORKER_CTX["board"]
        board[2 * slot + 1] = chunk


def _test_kill_hook(chunk: int, spec: str | None = None) -> None:
    """Die without an exception at chunk ``TEST_KILL_AT_CHUNK_ENV`` (tests only; see there; ``spec``:
    its value, read by the driver, on Ray)."""
    spec = spec if spec is not None else os.environ.get(TEST_KILL_AT_CHUNK_ENV)
    if not spec:
        return
    at, _, how = spec.partition(":")
    if at.strip() == str(chunk):
        if how == "exit":
            os._exit(3)
        os.kill(os.getpid(), signal.SIGKILL)


def _worker_run(args):
    if "error" in _WORKER_CTX:
        raise _WORKER_CTX["error"]
    work_dir, chunk = args
    _hold(chunk)
    try:
        _test_kill_hook(chunk)
        return run_chunk(_WORKER_CTX["cfg"], work_dir, chunk, _WORKER_CTX["ctx"])
    finally:
        _hold(_IDLE)


class _Board:
    """Parent side of the workers' shared board: per worker slot its pid and the chunk it holds.

    Shared memory written with plain stores, so a worker killed at any instant leaves it readable
    (a queue could be left with a half-written message or a held lock)."""

    def __init__(self, mpctx, workers: int):
        self.cells = mpctx.RawArray("q", 2 * workers)  # (pid, chunk) per slot; pid 0: slot not taken
        self.joined = mpctx.Value("i", 0)

    def held(self) -> dict[int, int]:
        """pid -> chunk held (``_IDLE``: none) of every worker that has set up its slot."""
        cells = list(self.cells)
        return {cells[i]: cells[i + 1] for i in range(0, len(cells), 2) if cells[i] > 0}


def _exit_text(code: int | None) -> str:
    """How a process ended, as a verb phrase, from its ``exitcode`` (``-N``: killed by signal N)."""
    if code is None:
        return "ended with an unknown status"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        hint = {"SIGKILL": " (the out-of-memory killer, or kill -9)", "SIGTERM": " (kill, or the system)"}.get(name, "")
        return f"was killed by {name}{hint}"
    return f"exited with status {code} without an exception (os._exit?)"


class _WorkerPool:
    """``ProcessPoolExecutor`` (spawn start method, :func:`_worker_init`) for :func:`run_chunk`, which
    turns a worker that dies without an exception into :class:`~hybrid_planner.errors.WorkerDiedError`
    and stops every worker on any error, Ctrl-C included (no hang: terminated, then killed)."""

    def __init__(self, cfg: GenerationConfig, work_dir: str | os.PathLike, workers: int):
        import pickle
        from concurrent.futures import ProcessPoolExecutor

        mpctx = mp.get_context("spawn")
        self.cfg, self.work_dir = cfg, str(work_dir)
        self.window = 2 * workers  # chunks queued at once: every worker has its next one ready
        self.board = _Board(mpctx, workers)
        self._before = {p.pid for p in mp.active_children()}
        self._procs: dict[int, mp.process.BaseProcess] = {}  # pid -> Process, this pool's workers
        self.executor = ProcessPoolExecutor(workers, mp_context=mpctx, initializer=_worker_init,
                                            initargs=(pickle.dumps(cfg), self.board.cells, self.board.joined))

    def __enter__(self) -> "_WorkerPool":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.executor.shutdown(wait=True)
        else:
            self.stop()

    def _track(self) -> None:
        """Remember this pool's worker processes (spawned by ``submit``), for their exit codes."""
        for p in mp.active_children():
            if p.pid not in self._before:
                assert p.pid is not None  # an active child has been started
                self._procs.setdefault(p.pid, p)

    def submit(self, chunk: int):
        """Queue chunk ``chunk``; returns its ``Future``."""
        from concurrent.futures.process import BrokenProcessPool

        try:
            fut = self.executor.submit(_worker_run, (self.work_dir, chunk))
        except BrokenProcessPool:
            raise self._died() from None
        self._track()
        return fut

    def finished(self, futures: dict, timeout: float) -> list[tuple[int, dict]]:
        """Wait up to ``timeout`` s for futures (``{future: chunk}``) to finish; pops and returns the
        finished ones' ``(chunk, summary)``. A worker's exception is raised here; a worker that died
        without one raises :class:`~hybrid_planner.errors.WorkerDiedError`."""
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        self._track()
        ready, _ = wait(list(futures), timeout=timeout, return_when=FIRST_COMPLETED)
        out = []
        for fut in ready:
            c = futures.pop(fut)
            try:
                out.append((c, fut.result()))
            except BrokenProcessPool:
                raise self._died() from None
        return out

    def stop(self) -> None:
        """Cancel what has not started and end every worker now (SIGTERM, then SIGKILL after
        ``_STOP_GRACE_S``); the chunks in flight are not written (atomic writes)."""
        self._track()
        self.executor.shutdown(wait=False, cancel_futures=True)
        for p in self._procs.values():
            if p.is_alive():
                p.terminate()
        deadline = time.monotonic() + _STOP_GRACE_S
        for p in self._procs.values():
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
                p.join(_STOP_GRACE_S)

    def _died(self):
        """The :class:`~hybrid_planner.errors.WorkerDiedError` for a broken pool (stops the other workers)."""
        from ..errors import WorkerDiedError

        held = self.board.held()  # read before the others are stopped
        self.stop()
        codes = {pid: p.exitcode for pid, p in self._procs.items()}
        # the executor stops the survivors with SIGTERM: the dead one ended otherwise (if it can be told)
        dead = [pid for pid, code in codes.items() if code is not None and code != -signal.SIGTERM] or \
            [pid for pid, code in codes.items() if code is not None]
        pid = dead[0] if len(dead) == 1 else None
        task_chunk = held.get(pid, _IDLE) if pid is not None else _IDLE
        work = chunk_dir(self.work_dir, self.cfg)
        lost = tuple(sorted(c for c in held.values() if c != _IDLE and not (work / f"chunk_{c:05d}.npz").is_file()))
        n_kept = len(list(work.glob("chunk_*.npz")))
        if pid is not None:
            what = f"worker pid {pid} {_exit_text(codes[pid])} " + \
                (f"while generating chunk {task_chunk}" if task_chunk != _IDLE else "holding no chunk (setting up?)")
        else:
            what = "a worker ended without an exception (" + (", ".join(
                f"pid {p} {_exit_text(c)}" + (f" holding chunk {held[p]}" if held.get(p, _IDLE) != _IDLE else "")
                for p, c in sorted(codes.items())) or "no worker could be identified") + ")"
        lost_text = ("no unwritten chunk was in flight" if not lost else f"chunk {lost[0]} was in flight and not written"
                     if len(lost) == 1 else f"chunks {', '.join(map(str, lost))} were in flight and not written")
        return WorkerDiedError(
            f"{what} of the {self.cfg.name} dataset; the other workers were stopped and {lost_text}. "
            f"The finished chunks ({n_kept}) are kept in {str(work)!r}: run the same command again to resume "
            "(unwritten chunks are redone with the same seeds, nothing is duplicated)",
            pid=pid, exitcode=codes.get(pid), task=None if task_chunk == _IDLE else f"chunk {task_chunk}",
            lost=lost, path=work)


#: Test hook like :data:`TEST_KILL_AT_CHUNK_ENV`, for the Ray backend only, never set by the package:
#: ``"C:PATH"``: the Ray worker that starts chunk C kills itself with SIGKILL unless the file PATH
#: exists (it creates it first), so Ray's retry of the task succeeds. Read by the driver and handed
#: to the tasks (as is ``TEST_KILL_AT_CHUNK_ENV`` on Ray). Used by tests/test_cluster.py.
TEST_KILL_ONCE_ENV = "HYBRID_PLANNER_TEST_RAY_KILL_ONCE_AT_CHUNK"


def _ray_chunk_task(cfg_bytes: bytes, chunk: int, hooks: tuple) -> tuple[dict, dict]:
    """One chunk on a Ray worker: :func:`compute_chunk`'s (arrays, meta); the driver writes the file."""
    import pickle
    from pathlib import Path as _Path

    from ..cluster import worker_cached

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    cfg = pickle.loads(cfg_bytes)
    ctx = worker_cached("data", hashlib.sha256(cfg_bytes).hexdigest(), lambda: _Context(cfg))
    every, once = hooks
    if every:
        _test_kill_hook(chunk, every)
    if once:
        at, _, path = once.partition(":")
        if at.strip() == str(chunk) and path and not _Path(path).exists():
            _Path(path).touch()
            os.kill(os.getpid(), signal.SIGKILL)
    return compute_chunk(cfg, chunk, ctx)


class _RayChunkPool:
    """One Ray task per chunk (:func:`_ray_chunk_task`), with the local pool's interface for
    :func:`generate`'s driver loop (``window``, ``submit``, ``finished``); the driver writes the chunks.

    ``workers``: at most this many chunks at once (default: the cluster's CPUs, with as many queued)."""

    def __init__(self, cfg: GenerationConfig, work_dir, session: RaySession, workers: int | None = None):
        import pickle

        from ..cluster import remote

        self.cfg, self.work_dir, self.session = cfg, str(work_dir), session
        cpus = session.cpus
        self.workers = cpus if workers is None else int(workers)
        self.window = 2 * cpus if workers is None else self.workers
        self._cfg_ref = session.ray.put(pickle.dumps(cfg))
        self._task = remote(session, _ray_chunk_task)
        self._hooks = (os.environ.get(TEST_KILL_AT_CHUNK_ENV) or None, os.environ.get(TEST_KILL_ONCE_ENV) or None)
        self._inflight: dict = {}  # ObjectRef -> chunk

    def __enter__(self) -> "_RayChunkPool":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.stop()

    def submit(self, chunk: int):
        """Queue chunk ``chunk``; returns its ObjectRef."""
        ref = self._task.remote(self._cfg_ref, int(chunk), self._hooks)
        self._inflight[ref] = int(chunk)
        return ref

    def finished(self, futures: dict, timeout: float) -> list[tuple[int, dict]]:
        """Wait up to ``timeout`` s for tasks (``{ref: chunk}``); writes the finished chunks, pops and
        returns their ``(chunk, summary)``. A task's exception is raised here as itself; a worker lost
        past its retries raises :class:`~hybrid_planner.errors.WorkerDiedError`."""
        from ..cluster import fetch, is_worker_loss

        ray = self.session.ray
        if not futures:
            return []
        ready, _ = ray.wait(list(futures), num_returns=1, timeout=timeout)
        if ready:
            ready, _ = ray.wait(list(futures), num_returns=len(futures), timeout=0)
        out = []
        for ref in ready:
            chunk = futures.pop(ref)
            self._inflight.pop(ref, None)
            try:
                arrays, meta = fetch(self.session, ref)
            except Exception as exc:
                if is_worker_loss(self.session, exc):
                    raise self._died(chunk, exc) from None
                raise
            out.append((chunk, write_chunk(self.cfg, self.work_dir, arrays, meta)))
        return out

    def stop(self) -> None:
        """Cancel every task in flight (their workers are ended; their chunks were never written)."""
        from ..cluster import cancel

        cancel(self.session, self._inflight)
        self._inflight.clear()

    def _died(self, chunk: int, exc):
        from ..cluster import first_line
        from ..errors import WorkerDiedError

        work = chunk_dir(self.work_dir, self.cfg)
        lost = tuple(sorted({chunk} | {c for c in self._inflight.values()
                                       if not (work / f"chunk_{c:05d}.npz").is_file()}))
        self.stop()
        n_kept = len(list(work.glob("chunk_*.npz")))
        lost_text = (f"chunk {lost[0]} was not written" if len(lost) == 1
                     else f"chunks {', '.join(map(str, lost))} were not written")
        retries = self.session.config.max_retries
        return WorkerDiedError(
            f"a Ray worker died while generating chunk {chunk} of the {self.cfg.name} dataset ({first_line(exc)}), "
            f"and Ray's {retries} retr{'y' if retries == 1 else 'ies'} did not finish it; the other tasks were "
            f"cancelled and {lost_text}. The finished chunks ({n_kept}) are kept in {str(work)!r}: run the same "
            "command again to resume (unwritten chunks are redone with the same seeds, nothing is duplicated)",
            field="backend", task=f"chunk {chunk}", lost=lost, path=work)


def _preflight(cfg: GenerationConfig) -> None:
    """What every worker needs, checked once in the parent before any worker starts (typed errors)."""
    if cfg.name == "collision_avoidance":
        from ..errors import FileFormatError, MissingFileError

        try:
            load_dataset("ghost", cfg.ghost_dir)
        except MissingFileError as exc:
            raise GenerationError("ghost_dir", f"collision-avoidance episodes move against the ghost dataset, and there "
                                  f"is no {exc.path!r}: generate it first (`hybrid-planner data generate --dataset "
                                  f"ghost --out-dir ...`) or point --ghost-dir at a folder that holds ghost.npz") from None
        except FileFormatError as exc:
            raise GenerationError("ghost_dir", f"the ghost dataset cannot be used: {exc}") from None


def _done_chunks(cfg: GenerationConfig, work_dir: str | os.PathLike) -> dict[int, dict]:
    out: dict[int, dict] = {}
    d = chunk_dir(work_dir, cfg)
    if not d.is_dir():
        return out
    for p in sorted(d.glob("chunk_*.npz")):
        try:
            with np.load(p, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                kept = int(z["attempt"].shape[0])
        except Exception:  # a damaged chunk (cannot happen with atomic writes) is redone
            continue
        if meta.get("fingerprint") != cfg.fingerprint():
            raise InputError("work_dir", f"{str(p)!r} was generated with another configuration "
                             f"(fingerprint {meta.get('fingerprint')} != {cfg.fingerprint()}); use a fresh --work-dir")
        out[int(meta["chunk"])] = {"kept": kept, "wall_s": meta.get("wall_s", 0.0),
                                   "phases": sum(len(e["phases"]) for e in meta["log"]), "attempts": len(meta["log"])}
    return out


def generate(cfg: GenerationConfig, work_dir: str | os.PathLike, *, workers: int | None = None, progress: bool = True,
             out_dir: str | os.PathLike | None = None, assemble_output: bool = True,
             cluster: RayConfig | None = None) -> dict:
    """Generate (or resume) a dataset into ``work_dir`` chunks, then :func:`assemble` it into ``out_dir``.

    ``workers`` > 1 runs the chunks in that many spawned processes (default 1). ``cluster``: a
    :class:`hybrid_planner.cluster.RayConfig` runs one chunk per Ray task instead (the ``cluster``
    extra), ``workers`` then caps the chunks running at once (default: the cluster's CPUs); the
    chunks, their seeds and the dataset are the same as with the local backend. Returns a summary
    dict (episodes kept, attempts, wall time, throughput of this run).

    Raises:
        WorkerDiedError: a worker ended without an exception (killed by a signal, ``os._exit``; on Ray:
            after its retries); the finished chunks are kept, so calling again resumes.
        GenerationError: the episodes cannot be made (see :func:`_check_progress`, :func:`_preflight`).
    """
    if cluster is None or workers is not None:
        workers = check_positive_int("workers", 1 if workers is None else workers)
    _check_reachable(cfg)
    _preflight(cfg)
    work = chunk_dir(work_dir, cfg)
    work.mkdir(parents=True, exist_ok=True)
    for tmp in work.glob(".chunk_*.tmp"):  # left by a worker killed while writing; never a chunk (atomic)
        tmp.unlink()
    write_json_atomic(work / "config.json", {"fingerprint": cfg.fingerprint(), "config": cfg.to_dict()})
    done = _done_chunks(cfg, work_dir)
    t0 = time.perf_counter()

    def kept_prefix(d):
        total, k = 0, 0
        while k in d:
            total += d[k]["kept"]
            k += 1
        return total, k

    have, _ = kept_prefix(done)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=cfg.n_episodes, initial=min(have, cfg.n_episodes), desc=f"{cfg.name} episodes", unit="ep",
                   dynamic_ncols=True)
    new_phases, new_chunks = 0, 0
    backend = {"backend": "ray" if cluster is not None else "local"}
    pending: set = set()
    next_chunk = 0

    def next_todo():
        nonlocal next_chunk
        while next_chunk in done or next_chunk in pending:
            next_chunk += 1
        return next_chunk

    def needed_more() -> bool:
        h, _ = kept_prefix(done)
        attempts = sum(v["attempts"] for v in done.values())
        kept_rate = max(0.05, sum(v["kept"] for v in done.values()) / max(1, attempts)) if done else 0.5
        expect = h + len(pending) * cfg.chunk_size * kept_rate
        return expect < cfg.n_episodes

    def record(c: int, r: dict) -> None:
        nonlocal new_phases, new_chunks
        done[c] = r
        new_phases += r["phases"]
        new_chunks += 1
        if bar is not None:
            bar.update(min(kept_prefix(done)[0], cfg.n_episodes) - bar.n)

    def drive(pool) -> None:
        """Keep ``pool.window`` chunks queued until enough episodes are kept (any pool with
        ``submit(chunk) -> handle`` and ``finished({handle: chunk}, timeout) -> [(chunk, summary)]``)."""
        futures: dict = {}  # handle -> chunk
        while True:
            _check_progress(cfg, done)
            while len(pending) < pool.window and (needed_more()
                                                  or kept_prefix(done)[0] < cfg.n_episodes and not pending):
                c = next_todo()
                pending.add(c)
                futures[pool.submit(c)] = c
            if not pending:
                break
            # a worker's exception, or WorkerDiedError for one that died without any, is raised
            # here (every worker is then stopped)
            for c, r in pool.finished(futures, timeout=1.0):
                pending.discard(c)
                record(c, r)
            if kept_prefix(done)[0] >= cfg.n_episodes and not pending:
                break

    try:
        if have < cfg.n_episodes:
            if cluster is not None:
                from ..cluster import ray_session

                with ray_session(cluster) as session, _RayChunkPool(cfg, work_dir, session, workers) as ray_pool:
                    workers = ray_pool.workers
                    backend = {"backend": "ray", **session.describe()}
                    drive(ray_pool)
            elif workers == 1:
                ctx = _Context(cfg)
                while kept_prefix(done)[0] < cfg.n_episodes:
                    _check_progress(cfg, done)
                    c = next_todo()
                    record(c, run_chunk(cfg, work_dir, c, ctx))
            else:
                assert workers is not None  # the local backend's count was checked above
                with _WorkerPool(cfg, work_dir, workers) as pool:
                    drive(pool)
    finally:
        if bar is not None:
            bar.close()
        wall = time.perf_counter() - t0
        entry = {"workers": workers if workers is not None else 0, "wall_s": wall, "new_chunks": new_chunks,
                 "new_phase_attempts": new_phases, "time": time.strftime("%Y-%m-%dT%H:%M:%S")}
        if cluster is not None:
            entry.update(backend)
        _append_run_log(work, entry)
    summary = {"name": cfg.name, "wall_s": wall, "workers": workers, "new_chunks": new_chunks,
               "new_phase_attempts": new_phases,
               "phase_attempts_per_s": new_phases / wall if wall > 0 and new_phases else None}
    if cluster is not None:
        summary.update(backend)
    if assemble_output:
        path = assemble(cfg, work_dir, out_dir)
        summary["path"] = str(path)
    return summary


class GenerationError(InputError):
    """Generation cannot produce the requested episodes (e.g. every target unreachable)."""


def _check_reachable(cfg: GenerationConfig) -> None:
    """Areas wholly beyond the arm's reach are rejected before any planning."""
    from ..robot import load_panda
    from ..robot.ik import reach_radius

    robot = load_panda()
    R = reach_radius(robot)
    origin = np.asarray(robot.model.jointPlacements[1].translation, dtype=float)  # joint 1 (fixed base)
    for name in ("pick_area", "place_area"):
        a = getattr(cfg.scene, name)
        # nearest point of the rectangle to the reach origin
        p = np.array([np.clip(origin[0], a.x_min, a.x_max), np.clip(origin[1], a.y_min, a.y_max), a.z])
        d = float(np.linalg.norm(p - origin))
        if d > R:
            raise OutOfRangeError(name, f"every target of {a} is {d:.3f} m or more from the arm's base joint, beyond "
                                  f"its reach of {R:.3f} m; use an area within that distance")


def _check_progress(cfg: GenerationConfig, done: dict) -> None:
    attempts = sum(v["attempts"] for v in done.values())
    kept = sum(v["kept"] for v in done.values())
    limit = max(cfg.chunk_size, cfg.max_attempts_factor * cfg.n_episodes)
    if attempts >= limit and kept < cfg.n_episodes:
        raise GenerationError("scene", f"only {kept} of {cfg.n_episodes} episodes kept after {attempts} attempts "
                              f"(max_attempts_factor={cfg.max_attempts_factor}): targets unreachable or always in "
                              "collision? see the chunk logs in the work folder")


def _append_run_log(work: Path, entry: dict) -> None:
    p = work / "runs.json"
    runs = []
    if p.is_file():
        try:
            runs = json.loads(p.read_text())
        except ValueError:
            runs = []
    runs.append(entry)
    write_json_atomic(p, runs)


def load_chunks(cfg: GenerationConfig, work_dir: str | os.PathLike) -> tuple[dict, list]:
    """Concatenate the chunks 0..K (in order) of ``work_dir``: (arrays, per-attempt log)."""
    d = chunk_dir(work_dir, cfg)
    done = _done_chunks(cfg, work_dir)
    parts, logs = [], []
    k = 0
    while k in done:
        with np.load(d / f"chunk_{k:05d}.npz", allow_pickle=False) as z:
            parts.append({n: z[n] for n in z.files if n != "meta"})
            logs.extend(json.loads(str(z["meta"]))["log"])
        k += 1
    if not parts:
        return {}, []
    arrays = {n: np.concatenate([p[n] for p in parts], axis=0) for n in parts[0]}
    return arrays, logs


def _write_gz_json_atomic(path: Path, obj) -> None:
    import gzip

    from .._atomic import atomic_open

    with atomic_open(path, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as gz:
        gz.write(json.dumps(obj, separators=(",", ":")).encode())


def read_attempt_log(name: str, directory: str | os.PathLike | None = None) -> list:
    """The per-attempt generation log shipped beside a dataset (``<name>.log.json.gz``)."""
    import gzip

    p = dataset_path(name, directory).with_suffix(".log.json.gz")
    with gzip.open(p, "rb") as fh:
        return json.loads(fh.read().decode())["attempts"]


def _chunk_metas(cfg: GenerationConfig, work_dir: str | os.PathLike) -> list[dict]:
    out = []
    for p in sorted(chunk_dir(work_dir, cfg).glob("chunk_*.npz")):
        with np.load(p, allow_pickle=False) as z:
            m = json.loads(str(z["meta"]))
        m.pop("log", None)
        out.append(m)
    return out


def assemble(cfg: GenerationConfig, work_dir: str | os.PathLike, out_dir: str | os.PathLike | None = None, *,
             sphere_model: SphereModel | None = None) -> Path:
    """Write the compact dataset file from the first ``n_episodes`` kept episodes of the chunks.

    ``sphere_model``: the model the chunks were planned with, stored in the file (default: the ghost
    dataset's for collision avoidance, the installed one for the ghost dataset); chunks that recorded
    another model are refused."""
    arrays, logs = load_chunks(cfg, work_dir)
    E = 0 if not arrays else arrays["q"].shape[0]
    if E < cfg.n_episodes:
        raise InputError("work_dir", f"only {E} of {cfg.n_episodes} episodes generated in {str(work_dir)!r}; "
                         "run generate again to resume")
    arrays = {k: v[: cfg.n_episodes] for k, v in arrays.items()}
    last_attempt = int(arrays["attempt"][-1])
    logs = [e for e in logs if e["attempt"] <= last_attempt]
    scene = cfg.scene
    arrays["pick_area"] = np.tile(scene.pick_area.as_array(), (cfg.n_episodes, 1))
    arrays["place_area"] = np.tile(scene.place_area.as_array(), (cfg.n_episodes, 1))
    extra: dict[str, Any] = {}
    if cfg.name == "collision_avoidance":
        rng = np.random.default_rng(np.random.SeedSequence([int(cfg.seed), 77]))
        perm = rng.permutation(cfg.n_episodes if cfg.split_from is None else cfg.split_from)
        split = np.zeros(cfg.n_episodes, dtype=np.uint8)
        split[perm[: cfg.n_eval]] = 1
        arrays["split"] = split
        ghost = load_dataset("ghost", cfg.ghost_dir)
        extra["ghost_dataset_sha256"] = ghost_fingerprint(ghost)
    from .verify import generation_stats

    stats = generation_stats(cfg, logs)
    from ..robot.spheres import load_sphere_model

    if sphere_model is not None:
        spheres = sphere_model
    elif cfg.name == "collision_avoidance":
        spheres = ghost.sphere_model
    else:
        spheres = load_sphere_model("panda")
    extra["sphere_model"] = spheres.to_dict()
    extra["sphere_model_sha256"] = spheres_sha256(spheres)
    chunk_shas = {e.get("spheres_sha256") for e in _chunk_metas(cfg, work_dir)} - {None}
    if chunk_shas and chunk_shas != {extra["sphere_model_sha256"]}:
        raise GenerationError("sphere_model", "the chunks were planned with another sphere model than the one "
                              "installed now; regenerate in a fresh work folder")
    runs_p = chunk_dir(work_dir, cfg) / "runs.json"
    meta = {"format": FORMAT, "name": cfg.name, "config": cfg.to_dict(), "fingerprint": cfg.fingerprint(),
            "stats": stats, "runs": json.loads(runs_p.read_text()) if runs_p.is_file() else [], **extra}
    path = dataset_path(cfg.name, out_dir)
    save_npz_atomic(path, meta=np.array(json.dumps(meta, default=str)), **arrays)
    _write_gz_json_atomic(path.with_suffix(".log.json.gz"), {"attempts": logs})
    stale = path.with_suffix(".log.json")
    if stale.exists():
        stale.unlink()
    return path

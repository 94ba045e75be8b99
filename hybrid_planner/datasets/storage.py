"""Compact dataset files and the :class:`Dataset` loader.

A dataset file (``hybrid_planner/data/datasets/<name>.npz``, ``np.savez_compressed``) holds
only what forward kinematics cannot recompute; everything else of the thesis's wide tables
(end-effector poses, the Panda's and the ghost's spheres) is materialised on demand by
:mod:`hybrid_planner.datasets.tables`.

Arrays (E episodes, 3 phases, 34 steps, 7 joints):

=================  ==================  =========================================================
key                shape / dtype       meaning
=================  ==================  =========================================================
``q``              (E, 3, 34, 7) f4    joint trajectories, rad (float32: ~1e-7 rad rounding)
``targets``        (E, 3, 7) f8        target pose per phase (x, y, z, w, i, j, k)
``pick_area``      (E, 4) f8           (x_min, x_max, y_min, y_max), m
``place_area``     (E, 4) f8           same
``attempt``        (E,) i8             the generation attempt index (seeds derive from it)
``static_sphere``  (E, 4) f8           ghost dataset only: the random sphere obstacle (x, y, z, r)
``ghost_episode``  (E,) i8             collision-avoidance only: episode of the ghost dataset
``ghost_offset``   (E,) i8             collision-avoidance only: the ghost's time offset, steps
``split``          (E,) u1             collision-avoidance only: 0 train, 1 eval
``meta``           () str              JSON: format, name, config, scene, statistics
=================  ==================  =========================================================

Writes are atomic (a temporary file in the same folder, then ``os.replace``).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, overload

import numpy as np
from numpy.typing import ArrayLike

from .._atomic import atomic_open
from .._validate import check_choice, check_int_in
from ..errors import FileFormatError, InputError, MissingFileError, OutOfRangeError, ShapeError
from ..robot.limits import N_JOINTS, STEPS_PER_PHASE

if TYPE_CHECKING:
    import pandas as pd

    from ..robot.spheres import SphereModel

__all__ = ["DATASET_NAMES", "FORMAT", "PHASES", "PhaseData", "Dataset", "load_dataset", "dataset_path",
           "save_npz_atomic", "write_json_atomic", "default_dataset_dir", "ghost_fingerprint"]

FORMAT = "hybrid_planner.datasets/1"
#: The two datasets (thesis tables 3.1 and 3.2).
DATASET_NAMES = ("ghost", "collision_avoidance")
#: Phase names, in order; the tables number them 1, 2, 3.
PHASES = ("pick", "place", "retract")
N_PHASES = len(PHASES)


def default_dataset_dir() -> Path:
    """``hybrid_planner/data/datasets`` inside the installed package."""
    return Path(__file__).resolve().parent.parent / "data" / "datasets"


def dataset_path(name: str, directory: str | os.PathLike | None = None) -> Path:
    check_choice("name", name, DATASET_NAMES)
    return Path(directory or default_dataset_dir()) / f"{name}.npz"


def save_npz_atomic(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    """``np.savez_compressed`` to a temporary file beside ``path``, then ``os.replace``."""
    with atomic_open(path, "wb") as fh:
        # (numpy's stub lets **kwds fill its allow_pickle: bool; no dataset array has that name)
        np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]


def write_json_atomic(path: str | os.PathLike, obj: object) -> None:
    """``obj`` as indented JSON (numpy arrays and scalars converted), atomically."""
    with atomic_open(path, "w") as fh:
        json.dump(obj, fh, indent=2, default=_json_default)
        fh.write("\n")


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


@dataclass(frozen=True)
class PhaseData:
    """One phase of one episode, everything a learner or an evaluator needs.

    Attributes:
        episode: episode index in the dataset.  phase: 0 pick, 1 place, 2 retract.
        q: (34, 7) rad.
        target: (7,) target pose.
        ee_pose: (34, 7) end-effector poses (FK).
        panda_spheres: (34, 61, 4) world spheres of the actuated Panda (FK).
        ghost_spheres: (34, 61, 4) world spheres of the placed ghost (collision-avoidance), or
            None for the ghost dataset (its obstacles are ``static_obstacles``).
        static_obstacles: (N, 4) static obstacle spheres of the phase's scene ((0, 4) if none).
        pick_area, place_area: (4,) (x_min, x_max, y_min, y_max).
    """

    episode: int
    phase: int
    q: np.ndarray
    target: np.ndarray
    ee_pose: np.ndarray
    panda_spheres: np.ndarray
    ghost_spheres: np.ndarray | None
    static_obstacles: np.ndarray
    pick_area: np.ndarray
    place_area: np.ndarray


class Dataset:
    """A loaded compact dataset.

    Attributes:
        name: ``"ghost"`` or ``"collision_avoidance"``.
        arrays: the stored arrays (see the module docstring).
        meta: the decoded JSON metadata.
        episodes: number of episodes.
    """

    def __init__(self, name: str, arrays: dict, meta: dict, *, path: Path | None = None,
                 ghost_source: "Dataset | None" = None):
        self.name = check_choice("name", name, DATASET_NAMES)
        self.arrays = arrays
        self.meta = meta
        self.path = path
        q = arrays["q"]
        if q.ndim != 4 or q.shape[1:] != (N_PHASES, STEPS_PER_PHASE, N_JOINTS):
            raise ShapeError("q", f"expected (E, 3, 34, 7), got {q.shape}")
        self._ghost_source = ghost_source
        self._cache: dict = {}

    # ------------------------------------------------------------------ basics
    @property
    def episodes(self) -> int:
        return int(self.arrays["q"].shape[0])

    def __len__(self) -> int:
        return self.episodes

    def __repr__(self) -> str:
        return f"Dataset({self.name!r}, episodes={self.episodes}, path={str(self.path) if self.path else None!r})"

    @property
    def q(self) -> np.ndarray:
        """(E, 3, 34, 7) rad (float64 view of the stored float32)."""
        return self.arrays["q"].astype(np.float64)

    def split(self, which: str) -> np.ndarray:
        """Episode indices of ``"train"`` or ``"eval"`` (the ghost dataset: every episode is train)."""
        check_choice("which", which, ("train", "eval"))
        if "split" not in self.arrays:
            return np.arange(self.episodes) if which == "train" else np.zeros(0, dtype=int)
        return np.flatnonzero(self.arrays["split"] == (0 if which == "train" else 1))

    @overload
    def _check_ep(self, episode: int, phase: None = None) -> tuple[int, None]: ...
    @overload
    def _check_ep(self, episode: int, phase: int) -> tuple[int, int]: ...
    def _check_ep(self, episode: int, phase: int | None = None) -> tuple[int, int | None]:
        check_int_in("episode", episode, 0, self.episodes - 1, verb="must be")
        if phase is not None and (isinstance(phase, bool) or not isinstance(phase, (int, np.integer))
                                  or not 0 <= phase < N_PHASES):
            raise OutOfRangeError("phase", f"must be 0 (pick), 1 (place) or 2 (retract), got {phase!r}")
        return int(episode), None if phase is None else int(phase)

    # ------------------------------------------------------------------ the ghost
    @property
    def ghost_source(self) -> "Dataset":
        """The ghost dataset whose recordings this collision-avoidance dataset moves against."""
        if self.name != "collision_avoidance":
            raise InputError("dataset", "only the collision-avoidance dataset has a ghost")
        if self._ghost_source is None:
            self._ghost_source = self._find_ghost_source()
        return self._ghost_source

    def _find_ghost_source(self) -> "Dataset":
        """The ghost dataset beside this file; where there is none, the shipped one — if it is the one
        this file was generated against (``meta["ghost_dataset_sha256"]``, the hash of its joint
        recordings), else a :class:`MissingFileError` saying so."""
        directory = self.path.parent if self.path is not None else None
        if directory is None or dataset_path("ghost", directory).is_file():
            return load_dataset("ghost", directory)
        shipped = load_dataset("ghost")
        want = self.meta.get("ghost_dataset_sha256")
        if want is not None and ghost_fingerprint(shipped) == want:
            return shipped
        raise MissingFileError("path", dataset_path("ghost", directory),
                               "no ghost dataset beside the collision-avoidance file, and the shipped one "
                               + ("is not the one it was generated against" if want is not None
                                  else "cannot be checked against it (the file records no ghost_dataset_sha256)")
                               + "; put the ghost.npz it was generated with beside it")

    @property
    def sphere_model(self) -> SphereModel:
        """The 61-sphere model the data was generated and checked with (stored in the file's metadata;
        the shipped ``load_sphere_model("panda")`` for files without one)."""
        if "sphere_model" not in self._cache:
            from ..robot.spheres import SphereModel, load_sphere_model

            d = self.meta.get("sphere_model")
            self._cache["sphere_model"] = SphereModel.from_dict(d) if d else load_sphere_model("panda")
        return self._cache["sphere_model"]

    @property
    def placement(self) -> str:
        return self.meta.get("config", {}).get("placement", "mirror_x")

    def ghost_spheres_episode(self, episode: int) -> np.ndarray:
        """(102, 61, 4) world spheres of the placed ghost during collision-avoidance episode ``episode``."""
        from .tables import ghost_spheres_for

        ep, _ = self._check_ep(episode)
        return ghost_spheres_for(self.ghost_source, int(self.arrays["ghost_episode"][ep]),
                                 int(self.arrays["ghost_offset"][ep]), self.placement, sphere_model=self.sphere_model)

    def static_obstacles(self, episode: int) -> np.ndarray:
        """(N, 4) static obstacle spheres of the episode's scene (bar + random sphere for the ghost dataset)."""
        from .tables import static_obstacles_for

        ep, _ = self._check_ep(episode)
        return static_obstacles_for(self, ep)

    # ------------------------------------------------------------------ phases
    def phase(self, episode: int, phase: int) -> PhaseData:
        """Everything about one phase (FK computed on the fly)."""
        from ..robot import load_panda
        from ..robot.sphere_kinematics import sphere_positions

        ep, ph = self._check_ep(episode, phase)
        robot = load_panda()
        q = self.arrays["q"][ep, ph].astype(np.float64)
        ee = robot.ee_pose(q, check_limits=False)
        spheres = sphere_positions(robot, self.sphere_model, q, check_limits=False)
        ghost = None
        if self.name == "collision_avoidance":
            ghost = self.ghost_spheres_episode(ep)[ph * STEPS_PER_PHASE:(ph + 1) * STEPS_PER_PHASE]
        return PhaseData(ep, ph, q, self.arrays["targets"][ep, ph].copy(), ee, spheres, ghost,
                         self.static_obstacles(ep), self.arrays["pick_area"][ep].copy(),
                         self.arrays["place_area"][ep].copy())

    def history(self, episode: int, phase: int, t: int) -> np.ndarray:
        """The (34, 509) masked observation history at step ``t`` of a phase
        (:func:`hybrid_planner.observation.make_history`). The ghost dataset has no ghost:
        its ghost-sphere columns are zero."""
        from ..observation import make_history

        check_int_in("t", t, 0, STEPS_PER_PHASE - 1, note=" (a step)", verb="must be")
        p = self.phase(episode, phase)
        n = int(t) + 1
        ghost = p.ghost_spheres[:n] if p.ghost_spheres is not None else np.zeros((n,) + p.panda_spheres.shape[1:])
        return make_history(int(t), p.q[:n], p.ee_pose[:n], p.target, ghost, p.panda_spheres[:n])

    def histories(self, episode: int, phase: int) -> np.ndarray:
        """(34, 34, 509): the history at every step t = 0..33 of the phase (FK done once)."""
        from ..observation import make_history

        p = self.phase(episode, phase)
        ghost = p.ghost_spheres if p.ghost_spheres is not None else np.zeros_like(p.panda_spheres)
        return np.stack([make_history(t, p.q[:t + 1], p.ee_pose[:t + 1], p.target, ghost[:t + 1],
                                      p.panda_spheres[:t + 1]) for t in range(STEPS_PER_PHASE)])

    # ------------------------------------------------------------------ wide tables
    def wide_table(self, episodes: ArrayLike | None = None) -> np.ndarray:
        """The thesis's wide table (rows = 102 per episode; 282 or 522 columns) as float64."""
        from .tables import materialise

        return materialise(self, episodes)

    def to_dataframe(self, episodes: ArrayLike | None = None) -> pd.DataFrame:
        from .tables import to_dataframe

        return to_dataframe(self, episodes)

    def to_csv(self, path: str | os.PathLike, episodes: ArrayLike | None = None) -> Path:
        from .tables import export

        return export(self, path, "csv", episodes)

    def to_parquet(self, path: str | os.PathLike, episodes: ArrayLike | None = None) -> Path:
        from .tables import export

        return export(self, path, "parquet", episodes)


#: The arrays every dataset file holds, and those only one of the two holds (see the module docstring).
REQUIRED_ARRAYS = ("q", "targets", "pick_area", "place_area", "attempt")
DATASET_ARRAYS = {"ghost": ("static_sphere",), "collision_avoidance": ("ghost_episode", "ghost_offset", "split")}
_TRAILING_SHAPES = {"q": (N_PHASES, STEPS_PER_PHASE, N_JOINTS), "targets": (N_PHASES, 7), "pick_area": (4,),
                    "place_area": (4,), "attempt": (), "static_sphere": (4,), "ghost_episode": (),
                    "ghost_offset": (), "split": ()}


def _read_npz(p: Path, field: str) -> tuple[dict, dict]:
    """(arrays, meta) of a dataset file; :class:`FileFormatError` naming the file for a damaged or
    foreign one (not a zip, truncated, a member that does not decompress, pickled objects, bad JSON)."""
    import zipfile
    import zlib

    try:
        z = np.load(p, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise FileFormatError(field, p, f"is a single .npy array {getattr(z, 'shape', '')}, not an .npz archive "
                                            "of a dataset")
        with z:
            files = list(z.files)
            arrays = {k: z[k] for k in files if k != "meta"}
            raw = z["meta"] if "meta" in files else None
    except FileFormatError:
        raise
    except zipfile.BadZipFile as exc:
        raise FileFormatError(field, p, f"is not a readable .npz (zip) file ({exc}): truncated or damaged?") from None
    except (EOFError, zlib.error) as exc:
        raise FileFormatError(field, p, f"is truncated or damaged ({type(exc).__name__}: {exc})") from None
    except ValueError as exc:  # pickled object arrays, or a member that is not a .npy array
        raise FileFormatError(field, p, f"holds an array that cannot be read without pickle, or is not an .npy "
                                        f"member ({exc})") from None
    except (OSError, KeyError) as exc:
        raise FileFormatError(field, p, f"cannot be read as .npz ({type(exc).__name__}: {exc})") from None
    if raw is None:
        raise FileFormatError(field, p, f"is not a {FORMAT} file (no 'meta' entry)")
    try:
        meta = json.loads(str(raw))
    except json.JSONDecodeError as exc:
        raise FileFormatError(field, p, f"its 'meta' entry is not valid JSON ({exc.msg})") from None
    if not isinstance(meta, dict):
        raise FileFormatError(field, p, "its 'meta' entry is not a JSON object")
    return arrays, meta


def _check_arrays(name: str, arrays: dict, p: Path, field: str) -> None:
    """Every array the dataset needs is there, numeric, with one row per episode and its trailing shape."""
    need = REQUIRED_ARRAYS + DATASET_ARRAYS[name]
    missing = [k for k in need if k not in arrays]
    if missing:
        raise FileFormatError(field, p, f"lacks the array(s) {', '.join(map(repr, missing))} of a {name!r} dataset")
    E = arrays["q"].shape[0] if arrays["q"].ndim else -1
    for k in need:
        a = arrays[k]
        if a.dtype.kind not in "biuf":
            raise FileFormatError(field, p, f"array {k!r} has dtype {a.dtype}, expected numbers")
        if a.ndim < 1 or a.shape[0] != E or a.shape[1:] != _TRAILING_SHAPES[k]:
            want = "(E, " + ", ".join(map(str, _TRAILING_SHAPES[k])) + ")" if _TRAILING_SHAPES[k] else "(E,)"
            raise FileFormatError(field, p, f"array {k!r} has shape {a.shape}, expected {want} with E = {E}")
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise FileFormatError(field, p, f"array {k!r} contains NaN or inf")


def ghost_fingerprint(ghost: Dataset) -> str:
    """The sha256 of a ghost dataset's joint recordings: what a collision-avoidance file records as its
    ``ghost_dataset_sha256`` (the ghost it was generated against)."""
    return hashlib.sha256(ghost.arrays["q"].tobytes()).hexdigest()


def load_dataset(name: str, directory: str | os.PathLike | None = None, *, path: str | os.PathLike | None = None) -> Dataset:
    """Load ``"ghost"`` or ``"collision_avoidance"`` from ``directory`` (default: the shipped
    ``hybrid_planner/data/datasets``) or an explicit ``path``.

    Raises :class:`~hybrid_planner.errors.MissingFileError` when the file is absent and
    :class:`~hybrid_planner.errors.FileFormatError` naming the file when it is damaged (truncated,
    not a zip, bad JSON), foreign (another format or dataset) or lacks an array.
    """
    check_choice("name", name, DATASET_NAMES)
    p = Path(path) if path is not None else dataset_path(name, directory)
    if not p.is_file():
        raise MissingFileError("path", p, "no dataset file; generate it with `hybrid-planner data generate`")
    arrays, meta = _read_npz(p, "path")
    if meta.get("format") != FORMAT:
        raise FileFormatError("path", p, f"is not a {FORMAT} file (format {meta.get('format')!r})")
    if meta.get("name") != name:
        raise FileFormatError("name", p, f"holds dataset {meta.get('name')!r}, not {name!r}")
    _check_arrays(name, arrays, p, "path")
    return Dataset(name, arrays, meta, path=p)

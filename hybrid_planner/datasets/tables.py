"""Materialising the thesis's wide tables (tables 3.1 and 3.2) from the compact datasets.

Column positions come only from :mod:`hybrid_planner.columns` (``GHOST_TABLE``,
``COLLISION_AVOIDANCE_TABLE``). Everything FK can recompute (end-effector pose, both robots'
spheres) is recomputed here; the fingers (columns 7 and 8 of ``joints``) are the fixed
opening :data:`~hybrid_planner.robot.limits.FINGER_OPENING`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .._validate import check_choice
from ..columns import COLLISION_AVOIDANCE_TABLE, GHOST_TABLE, N_SPHERES, SPHERES_DIM, TableLayout
from ..errors import OptionalDependencyError, OutOfRangeError
from ..robot.limits import FINGER_OPENING, STEPS_PER_PHASE

if TYPE_CHECKING:
    import pandas as pd

    from ..robot.spheres import SphereModel
    from .storage import Dataset

__all__ = ["layout_of", "ghost_spheres_for", "static_obstacles_for", "materialise", "column_names",
           "to_dataframe", "export"]

_T = STEPS_PER_PHASE


def layout_of(name: str) -> TableLayout:
    check_choice("name", name, ("ghost", "collision_avoidance"))
    return GHOST_TABLE if name == "ghost" else COLLISION_AVOIDANCE_TABLE


def ghost_spheres_for(ghost_ds: Dataset, ghost_episode: int, offset: int, placement: str, x_offset: float = 1.0,
                      sphere_model: SphereModel | None = None) -> np.ndarray:
    """(102, 61, 4) world spheres of ghost episode ``ghost_episode`` placed by ``placement`` and
    shown at our global steps 0..101 with delay ``offset`` (:func:`~hybrid_planner.scenes.ghost_step_index`)."""
    from ..robot import load_panda
    from ..robot.mesh_distance import apply_placement_spheres
    from ..robot.sphere_kinematics import sphere_positions
    from ..scenes import ghost_step_index

    if not 0 <= ghost_episode < ghost_ds.episodes:
        raise OutOfRangeError("ghost_episode", f"must be in [0, {ghost_ds.episodes - 1}], got {ghost_episode}")
    gq = ghost_ds.arrays["q"][ghost_episode].astype(np.float64).reshape(-1, 7)
    rec = sphere_positions(load_panda(), sphere_model or ghost_ds.sphere_model, gq, check_limits=False)
    placed = apply_placement_spheres(rec, placement, x_offset)
    return placed[ghost_step_index(np.arange(gq.shape[0]), int(offset), gq.shape[0])]


def static_obstacles_for(ds: Dataset, episode: int) -> np.ndarray:
    """(N, 4) static obstacle spheres of an episode: the scene's boxes (as spheres) + the random sphere."""
    from ..scenes import Scene

    cfg = ds.meta.get("config", {})
    scene = Scene.from_dict(cfg["scene"])
    parts = [scene.static_obstacle_spheres(cfg.get("bar_sphere_radius", 0.04))]
    if "static_sphere" in ds.arrays:
        parts.append(ds.arrays["static_sphere"][episode][None].astype(np.float64))
    return np.concatenate(parts, axis=0)


def _episodes(ds: Dataset, episodes: ArrayLike | None) -> np.ndarray:
    if episodes is None:
        return np.arange(ds.episodes)
    e = np.atleast_1d(np.asarray(episodes))
    if not np.issubdtype(e.dtype, np.integer) or e.size == 0 or e.min() < 0 or e.max() >= ds.episodes:
        raise OutOfRangeError("episodes", f"expected integer episode indices in [0, {ds.episodes - 1}]")
    return e.astype(int)


def materialise(ds: Dataset, episodes: ArrayLike | None = None) -> np.ndarray:
    """The wide table: (len(episodes) * 102, 282) for the ghost dataset, (..., 522) for collision avoidance."""
    from ..robot import load_panda
    from ..robot.sphere_kinematics import sphere_positions

    L = layout_of(ds.name)
    eps = _episodes(ds, episodes)
    robot, spheres = load_panda(), ds.sphere_model
    rows_per = 3 * _T
    out = np.zeros((len(eps) * rows_per, L.n_columns))
    for k, ep in enumerate(eps):
        q = ds.arrays["q"][ep].astype(np.float64).reshape(-1, 7)
        blk = out[k * rows_per:(k + 1) * rows_per]
        blk[:, L.index("episode")] = ep
        steps = np.arange(rows_per)
        blk[:, L.index("step")] = steps if ds.name == "ghost" else steps % _T
        blk[:, L["target"]] = np.repeat(ds.arrays["targets"][ep], _T, axis=0)
        blk[:, L["ee_pose"]] = robot.ee_pose(q, check_limits=False)
        j = np.full((rows_per, 9), FINGER_OPENING)
        j[:, :7] = q
        blk[:, L["joints"]] = j
        blk[:, L["panda_spheres"]] = sphere_positions(robot, spheres, q, check_limits=False).reshape(rows_per, SPHERES_DIM)
        blk[:, L["pick_area"]] = ds.arrays["pick_area"][ep]
        blk[:, L["place_area"]] = ds.arrays["place_area"][ep]
        blk[:, L.index("phase")] = steps // _T + 1
        if ds.name == "ghost":
            blk[:, L["static_sphere"]] = ds.arrays["static_sphere"][ep]
        else:
            blk[:, L["ghost_spheres"]] = ds.ghost_spheres_episode(int(ep)).reshape(rows_per, SPHERES_DIM)
    return out


def column_names(name: str) -> list[str]:
    """One name per column, e.g. ``target_x``, ``panda_sphere_12_r``, ``joint_9``."""
    L = layout_of(name)
    names = []
    pose = ["x", "y", "z", "qw", "qi", "qj", "qk"]
    area = ["x_min", "x_max", "y_min", "y_max"]
    for key, width in L.widths:
        if key in ("target", "ee_pose"):
            names += [f"{key}_{c}" for c in pose]
        elif key == "joints":
            names += [f"joint_{i + 1}" for i in range(width)]
        elif key in ("panda_spheres", "ghost_spheres"):
            base = key[:-1]
            names += [f"{base}_{s}_{c}" for s in range(N_SPHERES) for c in "xyzr"]
        elif key in ("pick_area", "place_area"):
            names += [f"{key}_{c}" for c in area]
        elif key == "static_sphere":
            names += [f"static_sphere_{c}" for c in "xyzr"]
        else:
            names.append(key)
    assert len(names) == L.n_columns  # internal invariant, not input validation
    return names


def to_dataframe(ds: Dataset, episodes: ArrayLike | None = None) -> pd.DataFrame:
    """The wide table as a pandas DataFrame (episode, step, phase as integers)."""
    try:
        import pandas as pd
    except ImportError:
        raise OptionalDependencyError("pandas", "data") from None
    df = pd.DataFrame(materialise(ds, episodes), columns=column_names(ds.name))
    for c in ("episode", "step", "phase"):
        df[c] = df[c].astype(np.int64)
    return df


def export(ds: Dataset, path: str | os.PathLike, fmt: str, episodes: ArrayLike | None = None) -> Path:
    """Write the wide table to CSV or Parquet (atomically: temporary file, then rename)."""
    check_choice("fmt", fmt, ("csv", "parquet"))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    df = to_dataframe(ds, episodes)
    from .._atomic import atomic_path

    with atomic_path(path) as tmp:
        if fmt == "csv":
            df.to_csv(tmp, index=False, float_format="%.9g")
        else:
            try:
                import pyarrow  # noqa: F401
            except ImportError:
                raise OptionalDependencyError("pyarrow", "data") from None
            df.to_parquet(tmp, index=False)
    return path

"""The ghost-robot and collision-avoidance datasets: generation, storage, wide tables, verification.

Quick use::

    from hybrid_planner.datasets import load_dataset
    ds = load_dataset("collision_avoidance")
    p = ds.phase(ds.split("train")[0], 1)       # PhaseData: q (34, 7), target (7,), ghost_spheres (34, 61, 4)
    h = ds.history(0, 1, t=5)                    # (34, 509) masked observation history
    table = ds.wide_table()                      # (501 * 102, 522), thesis table 3.2

See docs/datasets.md.
"""

from .storage import DATASET_NAMES, PHASES, Dataset, PhaseData, dataset_path, load_dataset

__all__ = ["DATASET_NAMES", "PHASES", "Dataset", "PhaseData", "dataset_path", "load_dataset"]

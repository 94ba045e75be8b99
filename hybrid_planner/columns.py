"""Named column slices of the thesis's wide tables (tables 3.1 and 3.2).

This is the only module that knows column indices; every other module asks for a
slice by name. Ranges are [start, stop), as in the thesis.

Ghost robot dataset (table 3.1), 282 columns, 102 rows per episode (step 0..101)::

    episode | step | target (7) | ee_pose (7) | joints (9, incl. fingers) | panda_spheres (61 x 4)
    | pick_area (4) | place_area (4) | phase | static_sphere (4)

Collision-avoidance dataset (table 3.2), 522 columns, 102 rows per episode (step 0..33 within phase)::

    episode | step | target (7) | ee_pose (7) | joints (9) | panda_spheres (244) | pick_area (4)
    | place_area (4) | ghost_spheres (244) | phase
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

from .errors import UnknownNameError

__all__ = ["TableLayout", "GHOST_TABLE", "COLLISION_AVOIDANCE_TABLE", "N_SPHERES", "SPHERES_DIM"]

#: Collision spheres per Panda in every table.
N_SPHERES = 61
#: Flattened (x, y, z, r) columns of one sphere set.
SPHERES_DIM = 4 * N_SPHERES


@dataclass(frozen=True)
class TableLayout:
    """An ordered set of named column groups with their widths.

    Attributes:
        name: layout name.
        widths: ordered (column group, width) pairs.
    """

    name: str
    widths: tuple[tuple[str, int], ...]

    @property
    def slices(self) -> MappingProxyType:
        """Column group name -> slice into a row."""
        out, start = {}, 0
        for key, width in self.widths:
            out[key] = slice(start, start + width)
            start += width
        return MappingProxyType(out)

    @property
    def n_columns(self) -> int:
        return sum(w for _, w in self.widths)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(k for k, _ in self.widths)

    def __getitem__(self, key: str) -> slice:
        try:
            return self.slices[key]
        except KeyError:
            raise UnknownNameError("column", f"unknown column group {key!r} in {self.name}; valid: {', '.join(self.names)}") from None

    def index(self, key: str) -> int:
        """Column index of a one-wide group (e.g. ``episode``)."""
        s = self[key]
        if s.stop - s.start != 1:
            raise UnknownNameError("column", f"{key!r} spans {s.stop - s.start} columns; use layout[{key!r}] for a slice")
        return s.start


GHOST_TABLE = TableLayout(
    "ghost_robot_dataset",
    (
        ("episode", 1), ("step", 1), ("target", 7), ("ee_pose", 7), ("joints", 9),
        ("panda_spheres", SPHERES_DIM), ("pick_area", 4), ("place_area", 4), ("phase", 1),
        ("static_sphere", 4),
    ),
)

COLLISION_AVOIDANCE_TABLE = TableLayout(
    "collision_avoidance_dataset",
    (
        ("episode", 1), ("step", 1), ("target", 7), ("ee_pose", 7), ("joints", 9),
        ("panda_spheres", SPHERES_DIM), ("pick_area", 4), ("place_area", 4),
        ("ghost_spheres", SPHERES_DIM), ("phase", 1),
    ),
)

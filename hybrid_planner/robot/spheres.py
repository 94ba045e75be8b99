"""Collision spheres: the sphere model of a robot and its loading.

A :class:`SphereModel` holds ``S`` spheres, each fixed in one link frame: ``links[s]`` names
the frame, ``centers_link[s]`` (m) is the centre in that frame and ``radii[s]`` (m) the radius.
The shipped Panda set (``hybrid_planner/data/panda_spheres.json``, 61 spheres, counts of
:data:`PANDA_SPHERE_COUNTS`) was fitted by :func:`hybrid_planner.robot.sphere_fit.fit_spheres`
to pybullet_data's collision meshes; ``tests/test_spheres.py`` proves every mesh vertex and a
dense surface sample lie inside the spheres of their own link (within 5 mm; in practice under 1 mm).

World sphere arrays are ``(..., S, 4)``: ``(x, y, z, r)`` in the world frame, metres — the
layout of the thesis's dataset columns and of :mod:`hybrid_planner.robot.collision`; they come
from :func:`hybrid_planner.robot.sphere_kinematics.sphere_positions`. This module does not import
the fitter (offline, :mod:`hybrid_planner.robot.sphere_fit`, with its command line).
"""

from __future__ import annotations

import functools
import importlib.resources
import json
import os
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from .._validate import as_array
from ..errors import InputError, OutOfRangeError, ShapeError, UnknownNameError
from .model import RobotModel

__all__ = [
    "SphereModel",
    "PANDA_SPHERE_COUNTS",
    "SPHERE_MODELS",
    "load_sphere_model",
    "outside_distances",
]

#: Spheres per Panda link (cuRobo's distribution; 61 in all), keyed by link frame name.
PANDA_SPHERE_COUNTS: dict[str, int] = {
    "panda_link0": 2,
    "panda_link1": 4,
    "panda_link2": 4,
    "panda_link3": 4,
    "panda_link4": 4,
    "panda_link5": 13,
    "panda_link6": 3,
    "panda_link7": 5,
    "panda_hand": 18,
    "panda_leftfinger": 2,
    "panda_rightfinger": 2,
}

#: Sphere model name -> data file shipped in ``hybrid_planner/data``.
SPHERE_MODELS: dict[str, str] = {"panda": "panda_spheres.json"}

_FORMAT = "hybrid_planner.spheres/1"


# ============================================================================ the model
@dataclass(frozen=True, eq=False)
class SphereModel:
    """Spheres fixed in link frames.

    Attributes:
        links: (S,) link / frame name of each sphere, in order.
        centers_link: (S, 3) m, each centre in its link's frame.
        radii: (S,) m, each > 0.
        name: a label (e.g. ``"panda"``).
        metadata: free-form provenance (fit parameters, coverage); not compared.
    """

    links: tuple[str, ...]
    centers_link: np.ndarray
    radii: np.ndarray
    name: str = "spheres"
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        if isinstance(self.links, str) or not all(isinstance(n, str) and n for n in self.links):
            raise InputError("links", "expected a sequence of non-empty link names, one per sphere")
        links = tuple(self.links)
        if len(links) == 0:
            raise ShapeError("links", "a sphere model needs at least one sphere")
        c = as_array("centers_link", self.centers_link, (len(links), 3)).copy()
        r = as_array("radii", self.radii, (len(links),)).copy()
        if np.any(r <= 0):
            raise OutOfRangeError("radii", f"every radius must be > 0 m, got min {r.min():.6g}")
        if not isinstance(self.name, str):
            raise InputError("name", f"expected a string, got {type(self.name).__name__}")
        c.setflags(write=False)
        r.setflags(write=False)
        object.__setattr__(self, "links", links)
        object.__setattr__(self, "centers_link", c)
        object.__setattr__(self, "radii", r)
        object.__setattr__(self, "metadata", dict(self.metadata or {}))
        object.__setattr__(self, "_hash", hash((links, self.name, c.tobytes(), r.tobytes())))

    # ------------------------------------------------------------------ identity
    def __eq__(self, other) -> bool:
        if not isinstance(other, SphereModel):
            return NotImplemented
        return (self.links == other.links and self.name == other.name
                and np.array_equal(self.centers_link, other.centers_link) and np.array_equal(self.radii, other.radii))

    def __hash__(self) -> int:
        return self._hash  # type: ignore[attr-defined]  # set in __post_init__

    # ------------------------------------------------------------------ views
    @property
    def n_spheres(self) -> int:
        """Number of spheres ``S``."""
        return len(self.links)

    @property
    def link_names(self) -> tuple[str, ...]:
        """Unique link names in order of first appearance."""
        return tuple(dict.fromkeys(self.links))

    def indices_of(self, link: str) -> np.ndarray:
        """Indices (int array) of the spheres of ``link``; unknown links raise :class:`UnknownNameError`."""
        if link not in self.link_names:
            raise UnknownNameError("link", f"no spheres on {link!r}; links: {', '.join(self.link_names)}")
        return np.flatnonzero(np.array(self.links) == link)

    def counts(self) -> dict[str, int]:
        """Spheres per link, in link order."""
        return {n: int(np.sum(np.array(self.links) == n)) for n in self.link_names}

    def subset(self, links: Sequence[str]) -> "SphereModel":
        """The spheres of the given links only (same order as in this model)."""
        idx = np.concatenate([self.indices_of(n) for n in links])
        idx.sort()
        return SphereModel(tuple(self.links[i] for i in idx), self.centers_link[idx], self.radii[idx],
                           self.name, dict(self.metadata))

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict:
        """A JSON-ready dict (format ``hybrid_planner.spheres/1``)."""
        return {
            "format": _FORMAT,
            "name": self.name,
            "n_spheres": self.n_spheres,
            "spheres": [
                {"link": l, "center": [float(x) for x in c], "radius": float(r)}
                for l, c, r in zip(self.links, self.centers_link, self.radii)
            ],
            "metadata": self.metadata,
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> "SphereModel":
        """Inverse of :meth:`to_dict`; malformed input raises :class:`InputError`."""
        if not isinstance(d, Mapping) or "spheres" not in d:
            raise InputError("spheres", "expected a dict with a 'spheres' list")
        fmt = d.get("format", _FORMAT)
        if fmt != _FORMAT:
            raise InputError("format", f"unsupported sphere file format {fmt!r}; expected {_FORMAT!r}")
        try:
            links = tuple(str(s["link"]) for s in d["spheres"])
            centers = [s["center"] for s in d["spheres"]]
            radii = [s["radius"] for s in d["spheres"]]
        except (KeyError, TypeError) as exc:
            raise InputError("spheres", f"each sphere needs 'link', 'center' and 'radius' ({exc!r})") from None
        return cls(links, np.asarray(centers, dtype=float).reshape(len(links), 3), np.asarray(radii, dtype=float),
                   str(d.get("name", "spheres")), dict(d.get("metadata", {})))

    def save_json(self, path: str | os.PathLike) -> None:
        """Write :meth:`to_dict` as JSON, atomically (temporary file + rename)."""
        from .._atomic import atomic_open

        with atomic_open(path, "w") as f:
            json.dump(self.to_dict(), f, indent=1)
            f.write("\n")

    @classmethod
    def load_json(cls, path: str | os.PathLike) -> "SphereModel":
        """Read a file written by :meth:`save_json`."""
        with open(path) as f:
            return cls.from_dict(json.load(f))

    def check_robot(self, robot: RobotModel) -> None:
        """Raise :class:`UnknownNameError` if a sphere's link is not a frame of ``robot``."""
        for n in self.link_names:
            robot.frame_id(n)


@functools.lru_cache(maxsize=None)
def load_sphere_model(name: str = "panda") -> SphereModel:
    """The shipped sphere model ``name`` (cached); unknown names list the valid ones."""
    if name not in SPHERE_MODELS:
        raise UnknownNameError("name", f"unknown sphere model {name!r}; valid names: {', '.join(SPHERE_MODELS)}")
    res = importlib.resources.files("hybrid_planner").joinpath("data").joinpath(SPHERE_MODELS[name])
    with res.open("r") as f:
        return SphereModel.from_dict(json.load(f))


def outside_distances(points: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Distance (P,) m of each point outside the union of spheres (<= 0 inside).

    ``min_k ||p - c_k|| - r_k`` for points (P, 3), centres (K, 3), radii (K,), one frame.
    """
    d = np.linalg.norm(points[:, None, :] - centers[None, :, :], axis=-1) - radii[None, :]
    return d.min(axis=1)

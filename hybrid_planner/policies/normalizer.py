"""Per-dimension [-1, 1] min/max normalisation, fitted on the training split and saved with the model.

``y = (x - mid) / half`` with ``mid = (max + min) / 2`` and ``half = (max - min) / 2``;
a dimension whose range is below ``RANGE_EPS`` = 1e-4 (0.1 mm or rad: e.g. the constant sphere
radii and the base spheres, whose only variation is FK rounding) gets ``half = 1``, so it maps
to ``x - mid`` (~0 on the training data) instead of amplifying rounding noise (Chi et al. do the same).

The observation normaliser is fitted on every *seen* row of the training phases (an unseen
row is zero by construction and is kept zero after normalisation, with a seen flag telling the
network which rows are real); the action normaliser on the 34 x 7 training actions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .._validate import as_array
from ..errors import ShapeError

__all__ = ["MinMaxNormalizer", "RANGE_EPS"]

#: Ranges below this (in the data's units) are treated as constant.
RANGE_EPS = 1e-4


@dataclass(frozen=True, eq=False)
class MinMaxNormalizer:
    """Per-dimension min/max of some data, and the affine map to [-1, 1].

    Attributes:
        min, max: (D,) float64, read-only.
    """

    min: np.ndarray
    max: np.ndarray

    def __post_init__(self):
        lo = as_array("normalizer.min", self.min, (None,))
        hi = as_array("normalizer.max", self.max, (lo.shape[0],))
        if np.any(hi < lo):
            raise ShapeError("normalizer.max", "must be >= min in every dimension")
        for name, a in (("min", lo), ("max", hi)):
            a = a.copy()
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @classmethod
    def fit(cls, data: ArrayLike, name: str = "data") -> MinMaxNormalizer:
        """Fit on ``data (..., D)`` (every leading index is a sample)."""
        arr = as_array(name, data)
        if arr.ndim < 1 or arr.size == 0:
            raise ShapeError(name, f"needs at least one sample of shape (..., D), got {arr.shape}")
        flat = arr.reshape(-1, arr.shape[-1])
        return cls(flat.min(axis=0), flat.max(axis=0))

    @property
    def dim(self) -> int:
        return int(self.min.shape[0])

    @property
    def mid(self) -> np.ndarray:
        return (self.max + self.min) / 2.0

    @property
    def half(self) -> np.ndarray:
        h = (self.max - self.min) / 2.0
        return np.where(h < RANGE_EPS / 2.0, 1.0, h)

    def normalize(self, x: ArrayLike) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        return (x - self.mid) / self.half

    def unnormalize(self, y: ArrayLike) -> np.ndarray:
        y = np.asarray(y, dtype=np.float64)
        return y * self.half + self.mid

    def to_dict(self) -> dict:
        return {"min": self.min.tolist(), "max": self.max.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> MinMaxNormalizer:
        return cls(np.asarray(data["min"], dtype=np.float64), np.asarray(data["max"], dtype=np.float64))

"""The fixed calibration workload every benchmark prints beside its absolute times: machines of this
kind differ up to 4x in dense-math speed, so a time means little without it."""

from __future__ import annotations

import statistics
import time

import numpy as np

__all__ = ["calibration_ms"]


def calibration_ms() -> float:
    """Twenty 256 x 256 float64 matrix products on the calling thread (median of 5 runs, ms)."""
    a = np.random.default_rng(0).standard_normal((256, 256))
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        b = a
        for _ in range(20):
            b = a @ b
            b *= 1.0 / 16.0
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)

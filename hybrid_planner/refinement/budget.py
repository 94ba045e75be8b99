"""The time budget of a refinement call: running cost estimates of its steps, and the constants the
deadline checks use.

A call with a finite budget (``RefineConfig.max_time_s`` or ``refine(..., deadline=...)``) starts no
step it would likely finish after its end; what a step likely costs is :class:`StepCosts`. A call
without a budget never reads an estimate (reading one has a side effect: see ``STALE_READS``), so
its results do not depend on the machine's speed.
"""

from __future__ import annotations

__all__ = ["StepCosts", "MIN_SOLVE_S", "POST_SOLVE_S", "eval_units", "size_class"]

#: the least time (s) worth giving one QP solve under a budget; with less left no iteration starts
MIN_SOLVE_S = 1e-3
#: what certifying and ranking a candidate costs after its path evaluation (s), reserved under a budget
POST_SOLVE_S = 5e-4

#: an estimate's key: a step's name, or (name, size class) for its estimate at one obstacle count
_Key = str | tuple[str, int]


def size_class(n: int) -> int:
    """The size class of an obstacle count ``n``: its power of two (``int.bit_length``)."""
    return int(n).bit_length()


def eval_units(n_samples: int, n_obstacles: int, n_steps: int, n_spheres: int = 61) -> float:
    """Work of a path evaluation: samples x (obstacle + robot spheres), the per-step bounds of the
    obstacles, and a fixed part (kinematics, set-up). Dimensionless; seconds = units x a rate."""
    return float(n_samples * (n_obstacles + n_spheres) + n_steps * n_obstacles + 4000)


class StepCosts:
    """Running estimates of what the steps of a refinement cost, per unit of work, so that a call with
    a budget starts no step it would likely finish after its end (``max_time_s`` / ``deadline`` as a
    hard bound). The estimate of a step is a high quantile (the 90th percentile) of its last 32
    measured rates: it follows the slow calls, not the mean, and one-off costs such as the first
    call's compilation of the numba kernels do not stick. Measured on every call, read only under a
    finite budget, so a call without one does exactly what it did before.

    Keys and units: ``eval`` a path evaluation per :func:`eval_units`; ``structure`` building the
    QP structure of a new problem shape, ``setup`` OSQP's setup (factorisation) of one, ``prep`` the
    linearisation and update of one SCP iteration, each per step of the problem; ``ik`` one IK attempt
    (restart); ``bound`` the occupied-target bound per obstacle sphere. ``eval`` and ``prep`` are also
    kept per size class (the obstacle count's power of two): their cost per unit differs with it, and
    a class's own estimate is used once it has 3 measurements.
    """

    #: seconds per unit before the first measurement (measured on a loaded 2-core machine, rounded up)
    PRIORS = {"eval": 4e-7, "structure": 4e-4, "setup": 1e-4, "prep": 1e-4, "ik": 3e-3, "bound": 2e-6}
    WINDOW = 32
    QUANTILE = 0.9

    #: reads of an estimate without a new measurement (the step was skipped) before the prior is
    #: noted in its place: a one-off outlier (a JIT compilation, a preemption) that made a step look
    #: too slow to fit any budget would otherwise stop it from ever running — and being measured — again
    STALE_READS = 3

    def __init__(self) -> None:
        self.samples: dict[_Key, list[float]] = {}
        self.rate: dict[_Key, float] = {}
        self.unmeasured_reads: dict[_Key, int] = {}

    def _add(self, k: _Key, r: float) -> None:
        w = self.samples.setdefault(k, [])
        w.append(r)
        del w[:-self.WINDOW]
        srt = sorted(w)
        self.rate[k] = srt[int(self.QUANTILE * (len(srt) - 1))]
        self.unmeasured_reads[k] = 0

    def note(self, key: str, seconds: float, units: float = 1.0, size: int | None = None) -> None:
        """Record that step ``key`` took ``seconds`` for ``units`` of work (obstacle count ``size``)."""
        r = float(seconds) / max(float(units), 1.0)
        keys: tuple[_Key, ...] = (key,) if size is None else (key, (key, size_class(size)))
        for k in keys:
            self._add(k, r)

    def __call__(self, key: str, units: float = 1.0, size: int | None = None) -> float:
        """The estimated seconds of step ``key`` for ``units`` of work. Counts as a read (see ``STALE_READS``)."""
        k = None if size is None else (key, size_class(size))
        use: _Key = k if k is not None and len(self.samples.get(k, ())) >= 3 else key
        if use in self.rate:
            n = self.unmeasured_reads.get(use, 0) + 1
            self.unmeasured_reads[use] = n
            if n > self.STALE_READS:  # skipped again and again: let the prior speak for it once more
                self._add(use, min(self.rate[use], self.PRIORS[key]))
        rate = self.rate.get(use, self.PRIORS[key])
        return rate * max(float(units), 1.0)

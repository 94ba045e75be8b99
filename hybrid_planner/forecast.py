"""Forecasts of the other robot's spheres for the part of the phase not yet seen.

A forecast takes the ghost spheres observed so far, ``observed: (t+1, N, 4)`` (x, y, z, r) m
(rows 0..t of the phase, row t = now), and returns the whole phase ``(horizon, N, 4)``: rows
0..t are the observations, rows t+1.. the prediction. The refinement keeps the
robot clear of these spheres at every step, so a forecast's radius inflation is a safety margin
that grows with look-ahead. Between two steps the refinement moves each sphere on the straight
line between its positions; a real arm's spheres move on arcs. The forecasts that know the other
arm's joints (``library`` from its recordings; ``oracle`` and ``committed`` by recovering them
from the spheres) grow the radii of the rows from the current one on by the arcs' deviation from
those lines (:mod:`hybrid_planner.arcs`), and every forecast says in ``between_steps`` what it
assumes there (the certificate's :class:`~hybrid_planner.refine.SafetyAssumption` repeats it).

* :class:`StaticForecast` (``"static"``): the last seen spheres stay where they are.
* :class:`ConstantVelocityForecast` (``"constant_velocity"``): every sphere centre keeps its
  velocity, estimated by least squares over the last ``window`` observations; radii grow by
  ``radius_growth_m_per_s`` per second of look-ahead (plus ``speed_growth`` × the distance it is
  predicted to travel); centres stop after ``max_extrapolation_s``. A sphere set translating at
  constant velocity is predicted exactly within that time (up to the inflation).
* :class:`~hybrid_planner.motion_library.MotionLibraryForecast` (``"library"``): the union of the
  nearest continuations in a library of the other robot's recorded motions (the shipped ghost
  recordings, with the evaluation's held out).
* :class:`CommittedPlanForecast` (``"committed"``): the other arm's own committed plan
  (``Observation.other_plan``), as a controller that runs both arms knows it.
* :class:`BoundedForecast` (``"bounded"``): constant velocity, with radii grown by what the other
  arm's acceleration limits let it deviate — for an arm with no recordings in the library.
* :class:`OracleForecast` (``"oracle"``): the true future — for evaluation only.

``"auto"`` (the planner's default) is not a forecast of its own: :class:`~hybrid_planner.planner.Planner`
takes the best the observation allows — ``committed`` when the other arm's plan is given, else
``library`` when the observed arm stands where the library's recordings can be placed
(:func:`~hybrid_planner.motion_library.detect_placement`), else ``bounded`` — and the result says which.

Example::

    from hybrid_planner.forecast import make_forecast
    f = make_forecast("constant_velocity")
    ghost_phase = f(observed_ghost, horizon=34)        # (34, 61, 4)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from ._validate import as_array, check_choice, check_int_in, check_positive_int, check_range
from .errors import InputError, OutOfRangeError, ShapeError
from .robot.limits import DT, STEPS_PER_PHASE

__all__ = ["Forecast", "StaticForecast", "ConstantVelocityForecast", "BoundedForecast", "CommittedPlanForecast",
           "OracleForecast", "FORECAST_NAMES", "PLANNER_FORECASTS", "STRAIGHT_LINES", "make_forecast",
           "check_observed", "with_terminal_hold"]

#: Names accepted by :func:`make_forecast`.
FORECAST_NAMES = ("static", "constant_velocity", "bounded", "library", "committed", "oracle")
#: What :class:`~hybrid_planner.planner.Planner` accepts by name: the forecasts and ``"auto"``.
PLANNER_FORECASTS = ("auto",) + FORECAST_NAMES


def check_observed(observed: ArrayLike, horizon: int) -> np.ndarray:
    """Validate ``observed (t+1, N, 4)`` spheres (finite, radii >= 0) against ``horizon`` steps."""
    arr = as_array("observed", observed)
    if arr.ndim != 3 or arr.shape[-1] != 4 or arr.shape[0] < 1:
        raise ShapeError("observed", f"expected (t+1, N, 4) spheres (x, y, z, r) m with t+1 >= 1, got {arr.shape}")
    check_int_in("horizon", horizon, arr.shape[0], note=" (the observed steps)")
    if arr.size and np.any(arr[..., 3] < 0):
        raise OutOfRangeError("observed", f"radii (column 3) must be >= 0 m, got min {arr[..., 3].min():.6g}")
    return arr


@runtime_checkable
class Forecast(Protocol):
    """Anything that predicts the rest of the phase from the observed spheres."""

    @property
    def name(self) -> str:
        """The forecast's name (e.g. ``"static"``)."""

    def __call__(self, observed: ArrayLike, horizon: int = STEPS_PER_PHASE) -> np.ndarray:
        """``observed (t+1, N, 4)`` -> ``(horizon, N, 4)``; rows 0..t are ``observed``."""

    # optional: ``describe() -> str``, what the forecast assumes about the other robot, in words
    # (certificates quote it, :class:`~hybrid_planner.refine.SafetyAssumption`)


@dataclass(frozen=True)
class StaticForecast:
    """The last seen spheres stay put."""

    name: str = field(default="static", init=False)

    def describe(self) -> str:
        return "it stands still where it was last seen"

    #: How the other arm is taken to move between steps.
    between_steps = "it does not move"

    def __call__(self, observed: ArrayLike, horizon: int = STEPS_PER_PHASE) -> np.ndarray:
        obs = check_observed(observed, horizon)
        n = obs.shape[0]
        out = np.empty((horizon,) + obs.shape[1:])
        out[:n] = obs
        out[n:] = obs[-1]
        return out


@dataclass(frozen=True)
class ConstantVelocityForecast:
    """Every sphere keeps its estimated velocity; radii grow with look-ahead.

    Attributes:
        window: observations (>= 2) the velocity is fitted to by least squares (fewer at the
            phase start; with one observation the velocity is zero).
        radius_growth_m_per_s: radius added per second of look-ahead (m/s, >= 0).
        speed_growth: extra radius per metre the sphere is predicted to travel (>= 0): the
            uncertainty of a faster sphere grows faster.
        max_speed_m_per_s: estimated speeds are capped at this (m/s; None: no cap). The cap scales
            the velocity down; it is reported, not hidden: see :meth:`velocity`.
        max_extrapolation_s: centres move on for at most this long (s; None: to the horizon), then
            stay, while the radii keep growing: an arm does not keep moving in a straight line for
            seconds (it would sweep through the whole workspace).
        dt: step duration, s.
    """

    window: int = 3
    radius_growth_m_per_s: float = 0.02
    speed_growth: float = 0.1
    max_speed_m_per_s: float | None = 2.0
    max_extrapolation_s: float | None = 1.0
    dt: float = DT
    name: str = field(default="constant_velocity", init=False)

    def describe(self) -> str:
        return (f"every sphere keeps its fitted velocity (for {self.max_extrapolation_s} s), radii "
                f"+{self.radius_growth_m_per_s * 100:.0f} cm/s and +{self.speed_growth:g} per metre travelled")

    def __post_init__(self) -> None:
        check_positive_int("window", self.window)
        if self.window < 2:
            raise OutOfRangeError("window", f"needs at least 2 observations to fit a velocity, got {self.window}")
        check_range("radius_growth_m_per_s", self.radius_growth_m_per_s, 0.0)
        check_range("speed_growth", self.speed_growth, 0.0)
        if self.max_speed_m_per_s is not None:
            check_range("max_speed_m_per_s", self.max_speed_m_per_s, 0.0, lo_open=True)
        if self.max_extrapolation_s is not None:
            check_range("max_extrapolation_s", self.max_extrapolation_s, 0.0)
        check_range("dt", self.dt, 0.0, lo_open=True)

    def velocity(self, observed: ArrayLike) -> np.ndarray:
        """(N, 3) m/s: least-squares slope of each centre over the last ``window`` observations."""
        obs = check_observed(observed, np.asarray(observed).shape[0])
        k = min(self.window, obs.shape[0])
        if k < 2:
            return np.zeros((obs.shape[1], 3))
        c = obs[-k:, :, :3]
        s = (np.arange(k) - (k - 1) / 2.0) * self.dt  # centred times
        v = np.einsum("k,knc->nc", s, c - c.mean(axis=0)) / float(s @ s)
        if self.max_speed_m_per_s is not None:
            speed = np.linalg.norm(v, axis=1, keepdims=True)
            v = v * np.minimum(1.0, self.max_speed_m_per_s / np.maximum(speed, 1e-12))
        return v

    def __call__(self, observed: ArrayLike, horizon: int = STEPS_PER_PHASE) -> np.ndarray:
        obs = check_observed(observed, horizon)
        n = obs.shape[0]
        out = np.empty((horizon,) + obs.shape[1:])
        out[:n] = obs
        if horizon == n:
            return out
        v = self.velocity(obs)  # (N, 3)
        ahead = np.arange(1, horizon - n + 1)[:, None] * self.dt  # (H, 1) s
        moving = ahead if self.max_extrapolation_s is None else np.minimum(ahead, self.max_extrapolation_s)
        out[n:, :, :3] = obs[-1, :, :3] + moving[:, :, None] * v[None]
        travel = moving * np.linalg.norm(v, axis=1)[None]  # (H, N) m
        out[n:, :, 3] = obs[-1, :, 3] + self.radius_growth_m_per_s * ahead + self.speed_growth * travel
        return out


@dataclass(frozen=True)
class BoundedForecast:
    """Constant velocity, radii grown by the deviation the other arm's acceleration limits allow.

    Each sphere centre keeps the velocity of its last two observations; its radius grows with
    look-ahead ``τ`` by ``A_s τ (τ + dt) / 2``, where ``A_s = Σ_j L[s, j] a_j`` is what the joint
    accelerations ``a_j`` (the datasheet's) can add to the sphere's acceleration (``L``: the
    arc-length coefficients of the Panda's sphere model). The growth stops at ``max_growth_m`` and
    the centres stop after ``max_extrapolation_s``.

    Not a proof: the velocity-product (centripetal, Coriolis) part of the sphere acceleration is
    left out and the growth is capped. The strict bound is :mod:`hybrid_planner.reachability`'s,
    which needs the other arm's joints. This forecast needs only its spheres (the shipped Panda
    sphere model's 61).

    Attributes:
        max_growth_m: radius added at most (m, >= 0).
        max_extrapolation_s: centres move on for at most this long (s, >= 0).
        dt: step duration, s.
    """

    max_growth_m: float = 0.15
    max_extrapolation_s: float = 0.5
    dt: float = DT
    name: str = field(default="bounded", init=False)

    def describe(self) -> str:
        return (f"every sphere keeps its last velocity (for {self.max_extrapolation_s:g} s), radii grown by what the "
                f"datasheet accelerations can add, up to +{self.max_growth_m * 100:.0f} cm")

    #: How the other arm is taken to move between steps.
    between_steps = ("straight lines; the radii's growth by the datasheet accelerations also bounds the arcs' "
                     "deviation from them, except the velocity-product terms (not a proof)")

    def __post_init__(self) -> None:
        check_range("max_growth_m", self.max_growth_m, 0.0)
        check_range("max_extrapolation_s", self.max_extrapolation_s, 0.0)
        check_range("dt", self.dt, 0.0, lo_open=True)

    @staticmethod
    def sphere_acceleration_bound() -> np.ndarray:
        """(61,) m/s^2: ``A_s`` of the shipped Panda sphere model under the datasheet accelerations."""
        return _panda_acceleration_bound()

    def __call__(self, observed: ArrayLike, horizon: int = STEPS_PER_PHASE) -> np.ndarray:
        obs = check_observed(observed, horizon)
        A = self.sphere_acceleration_bound()
        if obs.shape[1] != A.size:
            raise ShapeError("observed", f"the bounded forecast knows the Panda's {A.size} spheres, got {obs.shape[1]}")
        n = obs.shape[0]
        out = np.empty((horizon,) + obs.shape[1:])
        out[:n] = obs
        if horizon == n:
            return out
        v = (obs[-1, :, :3] - obs[-2, :, :3]) / self.dt if n >= 2 else np.zeros((obs.shape[1], 3))
        ahead = np.arange(1, horizon - n + 1)[:, None] * self.dt  # (H, 1) s
        moving = np.minimum(ahead, self.max_extrapolation_s)
        out[n:, :, :3] = obs[-1, :, :3] + moving[:, :, None] * v[None]
        grow = np.minimum(0.5 * A[None] * ahead * (ahead + self.dt), self.max_growth_m)
        out[n:, :, 3] = obs[-1, :, 3] + grow
        return out


def _panda_acceleration_bound() -> np.ndarray:
    from .refinement.geometry import arc_length_coefficients
    from .robot import load_panda
    from .robot.limits import DATASHEET_LIMITS
    from .robot.spheres import load_sphere_model

    global _ACC_BOUND
    if _ACC_BOUND is None:
        _ACC_BOUND = arc_length_coefficients(load_panda(), load_sphere_model("panda")) @ DATASHEET_LIMITS.a_max
        _ACC_BOUND.setflags(write=False)
    return _ACC_BOUND


_ACC_BOUND: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class CommittedPlanForecast:
    """The other arm's committed plan: rows after the observed ones are the plan's.

    Attributes:
        plan: (R, N, 4) m, the other arm's world spheres at every phase step of its committed plan
            (and possibly steps after the phase).
        tracking_margin_m: added to every planned radius (m, >= 0): how far the other arm's controller
            may lag its plan.
        arcs: grow the radii by the arcs' deviation from the straight lines between steps, from the
            joints recovered from the plan's spheres (:mod:`hybrid_planner.arcs`; default True).
    """

    plan: np.ndarray
    tracking_margin_m: float = 0.0
    arcs: bool = True
    name: str = field(default="committed", init=False)

    def describe(self) -> str:
        return (f"it follows its committed plan (Observation.other_plan), radii +{self.tracking_margin_m * 100:.1f} cm "
                f"for tracking")

    @property
    def between_steps(self) -> str:
        """How the other arm is taken to move between the plan's steps (see :mod:`hybrid_planner.arcs`)."""
        return _between_steps(self.plan, self.arcs)

    def __post_init__(self) -> None:
        object.__setattr__(self, "plan", _known_spheres("plan", self.plan))
        check_range("tracking_margin_m", self.tracking_margin_m, 0.0)

    def __call__(self, observed: ArrayLike, horizon: int = STEPS_PER_PHASE) -> np.ndarray:
        out, n = _continue_known(self.plan, observed, horizon, "the committed plan")
        out[n:, :, 3] += self.tracking_margin_m
        return _with_arcs(out, self.plan, n, self.arcs)


@dataclass(frozen=True, eq=False)
class OracleForecast:
    """The true phase, for evaluation only: a planner that uses it knows the future.

    Attributes:
        truth: (R, N, 4) the spheres over the whole phase (and possibly steps after it); a forecast
            for ``horizon <= R`` steps returns its first ``horizon`` rows.
        arcs: grow the radii by the arcs' deviation from the straight lines between steps, from the
            joints recovered from the spheres (:mod:`hybrid_planner.arcs`; default True).
    """

    truth: np.ndarray
    arcs: bool = True
    name: str = field(default="oracle", init=False)

    def describe(self) -> str:
        return "it moves exactly as recorded (the true future: evaluation only)"

    @property
    def between_steps(self) -> str:
        """How the other arm is taken to move between the steps (see :mod:`hybrid_planner.arcs`)."""
        return _between_steps(self.truth, self.arcs)

    def __post_init__(self) -> None:
        object.__setattr__(self, "truth", _known_spheres("truth", self.truth))

    def __call__(self, observed: ArrayLike, horizon: int = STEPS_PER_PHASE) -> np.ndarray:
        out, n = _continue_known(self.truth, observed, horizon, "the oracle")
        return _with_arcs(out, self.truth, n, self.arcs)


#: What a forecast that gives no joints assumes between its steps.
STRAIGHT_LINES = "each sphere moves on the straight line between its positions at two steps (not bounded for a real arm)"


def _between_steps(known: np.ndarray, arcs: bool) -> str:
    """What a forecast of known future spheres assumes between its steps (``arcs``: grown by the arcs)."""
    return _arc_growth(known)[1] if arcs else STRAIGHT_LINES + " (arcs=False)"


def _with_arcs(out: np.ndarray, known: np.ndarray, n_observed: int, arcs: bool = True) -> np.ndarray:
    """``out`` with the radii of its rows from the current one (``n_observed - 1``) on grown by the
    chord deviation of ``known``'s joint path (when ``arcs`` and its joints can be recovered)."""
    if not arcs:
        return out
    growth = _arc_growth(known)[0]
    if growth is not None:
        first = max(n_observed - 1, 0)
        out[first:, :, 3] += growth[first:out.shape[0]]
    return out


_ARC_CACHE: dict[str, tuple[np.ndarray | None, str]] = {}


def _arc_growth(known: np.ndarray) -> tuple[np.ndarray | None, str]:
    """``(growth (R, S) m or None, what it assumes)`` for known future spheres ``(R, S, 4)``: when
    they are the shipped Panda's at a recognised placement, its joints are recovered row by row
    and every row's radii grow by the chord deviation of the intervals next to it
    (:func:`hybrid_planner.arcs.chord_deviation`, :func:`~hybrid_planner.arcs.grow_radii`); else None.
    Cached per array content (a planner builds these forecasts at every call of a phase)."""
    import hashlib

    key = hashlib.sha1(np.ascontiguousarray(known).tobytes()).hexdigest() + str(known.shape)
    hit = _ARC_CACHE.get(key)
    if hit is not None:
        return hit
    from .arcs import chord_deviation, grow_radii, joint_path_from_spheres
    from .motion_library import detect_placement
    from .robot.mesh_distance import placement_matrix

    result: tuple[np.ndarray | None, str] = (None, STRAIGHT_LINES + ": the spheres are not the shipped Panda's "
                                                                  "at a recognised placement")
    if known.shape[0] >= 2 and known.shape[1] == 61:
        name = detect_placement(known[0])
        q = None if name is None else joint_path_from_spheres(known, placement_matrix(name))
        if q is not None:
            dev = chord_deviation(q)
            growth = grow_radii(known, dev)[..., 3] - known[..., 3]
            growth.setflags(write=False)
            result = (growth, f"it moves joint-linearly between steps (its joints recovered from the spheres); radii "
                              f"grown by the arcs' deviation from the chords, up to {growth.max() * 1e3:.1f} mm")
    if len(_ARC_CACHE) > 64:
        _ARC_CACHE.clear()
    _ARC_CACHE[key] = result
    return result


def _known_spheres(name: str, value: ArrayLike) -> np.ndarray:
    """A read-only copy of ``value (steps, N, 4)`` spheres with radii >= 0 (typed errors name ``name``)."""
    arr = as_array(name, value)
    if arr.ndim != 3 or arr.shape[-1] != 4:
        raise ShapeError(name, f"expected (steps, N, 4) spheres, got {arr.shape}")
    if arr.size and np.any(arr[..., 3] < 0):
        raise OutOfRangeError(name, f"radii (column 3) must be >= 0 m, got min {arr[..., 3].min():.6g}")
    arr = arr.copy()
    arr.setflags(write=False)
    return arr


def _continue_known(known: np.ndarray, observed: ArrayLike, horizon: int, what: str) -> tuple[np.ndarray, int]:
    """The first ``horizon`` rows of a known future with the observed rows in front: ``(out, n_observed)``."""
    obs = check_observed(observed, horizon)
    if horizon > known.shape[0] or obs.shape[1:] != known.shape[1:]:
        raise ShapeError("observed", f"{what} holds {known.shape}; asked for {horizon} steps of {obs.shape[1:]}")
    out = np.array(known[:horizon], copy=True)
    out[: obs.shape[0]] = obs
    return out, obs.shape[0]


def with_terminal_hold(spheres: ArrayLike, steps: int = STEPS_PER_PHASE) -> np.ndarray:
    """Obstacles for a phase of ``steps`` rows whose last configuration must also stay clear of the
    ghost *after* the phase, while the arm waits at its target for the next phase to move it.

    Args:
        spheres: (steps + H, N, 4) m, the ghost over the phase (rows 0..steps-1) and H >= 0 steps after.

    Returns:
        (steps, N (1 + H), 4): row ``s < steps - 1`` holds its own spheres ``1 + H`` times (a copy
        adds no constraint: the refinement keeps the nearest pair per robot sphere); the last row holds
        rows ``steps - 1 .. steps - 1 + H``. Between the last two steps the extra copies move from
        row ``steps - 2`` to the later rows, so the path check sweeps the ghost's motion there too
        (conservative). With H = 0 this is ``spheres`` unchanged.

    Example: a ghost that walks into the arm's resting target one step after the phase ends makes a
    plan that reaches the target uncertifiable with ``H >= 1``; with ``H = 0`` it would be certified
    and the next phase would start in contact.
    """
    arr = as_array("spheres", spheres)
    if arr.ndim != 3 or arr.shape[-1] != 4:
        raise ShapeError("spheres", f"expected (steps + H, N, 4) spheres, got {arr.shape}")
    check_positive_int("steps", steps)
    H = arr.shape[0] - steps
    if H < 0:
        raise ShapeError("spheres", f"expected at least steps = {steps} rows, got {arr.shape[0]}")
    if H == 0:
        return np.array(arr, copy=True)
    body = np.concatenate([arr[:steps]] * (1 + H), axis=1)
    body[-1] = arr[steps - 1:].reshape(-1, 4)
    return body


def make_forecast(name: str | Forecast, *, truth: np.ndarray | None = None, **kwargs: Any) -> Forecast:
    """A forecast by name (one of :data:`FORECAST_NAMES`), or ``name`` itself if it is one already.

    Args:
        truth: (horizon, N, 4), required for ``"oracle"`` (the true future) and ``"committed"`` (the plan).
        kwargs: settings of :class:`ConstantVelocityForecast`, :class:`BoundedForecast`,
            :class:`CommittedPlanForecast`, or of
            :meth:`~hybrid_planner.motion_library.MotionLibraryForecast.default` for ``"library"``.
    """
    if not isinstance(name, str):
        if isinstance(name, Forecast):
            return name
        raise InputError("forecast", f"expected one of {FORECAST_NAMES} or a Forecast, got {type(name).__name__}")
    check_choice("forecast", name, FORECAST_NAMES)
    if name == "oracle":
        if truth is None:
            raise InputError("truth", "the oracle forecast needs the true future (e.g. Observation.ghost_future)")
        return OracleForecast(truth, **kwargs)
    if name == "committed":
        if truth is None:
            raise InputError("truth", "the committed forecast needs the other arm's plan (e.g. Observation.other_plan)")
        return CommittedPlanForecast(truth, **kwargs)
    if name == "bounded":
        return BoundedForecast(**kwargs)
    if name == "constant_velocity":
        return ConstantVelocityForecast(**kwargs)
    if name == "library":
        from .motion_library import MotionLibraryForecast

        return MotionLibraryForecast.default(**kwargs)
    if kwargs:
        raise InputError("forecast", f"the static forecast takes no settings, got {sorted(kwargs)}")
    return StaticForecast()

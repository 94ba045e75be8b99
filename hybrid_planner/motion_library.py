"""A data-driven forecast of the other robot: nearest neighbours in a library of its recorded motions.

The ghost Panda does the same kind of work as ours (pick, place, retract between sampled areas),
so its recent motion says a lot about its next second. :class:`MotionLibraryForecast`
(``"library"``) keeps a library of recorded ghost episodes — joints, and a few descriptor spheres
in the recordings' own frame — and, given the spheres seen so far (mapped back from where the scene
places the ghost: ``placement``, by default detected from the ghost's base spheres, see
:func:`detect_placement`), finds the ``k`` library moments whose
last ``window`` steps look most like them (squared distance of a few descriptor spheres, one per
link). Each neighbour's continuation becomes a prediction, shifted per sphere so that it starts
exactly where the ghost was last seen. The forecast is the **union** of the ``k`` predictions
(``k * N`` spheres per step): where the next move is ambiguous (a ghost at rest may set off in
several directions) all of them are kept clear of. Radii grow by ``radius_growth_m_per_s`` per second
of look-ahead.

**Held out.** A library must not contain the recordings it is evaluated on: the default library
(:func:`default_library`) is the shipped ghost dataset *without* the ghost episodes that the
collision-avoidance dataset's evaluation split replays. Pass ``exclude`` to hold out others.

Example::

    from hybrid_planner.motion_library import MotionLibraryForecast
    f = MotionLibraryForecast.default()            # the shipped library, eval ghosts held out; placement detected
    ghost_phase = f(observed_ghost, horizon=35)     # (35, 3 * 61, 4): three neighbours' futures
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ._validate import as_array, check_int_in, check_positive_int, check_range
from .arcs import chord_deviation, grow_radii
from .errors import InputError, ShapeError
from .robot import load_panda
from .robot.limits import DT, N_JOINTS, STEPS_PER_PHASE

if TYPE_CHECKING:
    from .robot.spheres import SphereModel

__all__ = ["MotionLibrary", "MotionLibraryForecast", "PlacementNotRecognisedError", "build_library", "default_library",
           "NAMED_PLACEMENTS",
           "detect_placement", "DESCRIPTOR_LINKS", "BASE_LINK"]

#: One descriptor sphere per link, matched in the nearest-neighbour search (by link name).
DESCRIPTOR_LINKS = ("panda_link2", "panda_link3", "panda_link4", "panda_link5", "panda_link6", "panda_link7",
                    "panda_hand", "panda_leftfinger")

#: The link whose spheres never move: where they are seen tells how the recordings are placed.
BASE_LINK = "panda_link0"


class PlacementNotRecognisedError(InputError):
    """The observed robot's base spheres match none of the placements tried: the library's
    recordings cannot be mapped onto it (use another forecast, or pass the placement)."""

    def __init__(self, message: str):
        super().__init__("observed", message)


@dataclass(frozen=True, eq=False)
class MotionLibrary:
    """Recorded motions of the other robot, in the recordings' own frame, padded for delays.

    Attributes:
        q: (E, R, 7) rad (float32), the recorded joints per library episode, without the padding.
        pad: rows of the first and last pose that every recording is padded with (a delayed ghost
            holds its first pose, a finished one its last): library row ``l`` is recorded row
            ``clip(l - pad, 0, R - 1)``; ``L = R + 2 pad``.
        descriptor: (E, L, D * 3) m, the centres of the descriptor spheres at every row, flat, in the
            recordings' frame (float32).
        descriptor_sq: (E, L) m^2, the squared norm of each row of ``descriptor``.
        step: (E, L, D * 3) m, ``descriptor[:, l] - descriptor[:, l - 1]`` (0 at l = 0): the motion per step.
        step_sq: (E, L) m^2, its squared norms.
        descriptor_index: (D,) indices of the descriptor spheres in the sphere model.
        episodes: (E,) the ghost dataset's episode index of each library episode.
        sphere_model: the sphere model of the recordings.
    """

    q: np.ndarray
    pad: int
    descriptor: np.ndarray
    descriptor_sq: np.ndarray
    step: np.ndarray
    step_sq: np.ndarray
    descriptor_index: np.ndarray
    episodes: np.ndarray
    sphere_model: SphereModel = field(repr=False)

    @property
    def n_episodes(self) -> int:
        return int(self.q.shape[0])

    @property
    def nbytes(self) -> int:
        """Bytes held by the library's arrays."""
        return int(sum(a.nbytes for a in (self.q, self.descriptor, self.descriptor_sq, self.step, self.step_sq)))

    def joints(self, e: int, rows: np.ndarray) -> np.ndarray:
        """(len(rows), 7) rad, the joints of library episode ``e`` at library ``rows`` (clamped)."""
        r = np.clip(np.asarray(rows, dtype=int) - self.pad, 0, self.q.shape[1] - 1)
        return self.q[e, r].astype(np.float64)

    def spheres(self, e: int, rows: np.ndarray) -> np.ndarray:
        """(len(rows), N, 4) m, spheres of library episode ``e`` at ``rows`` (clamped), in the recordings' frame."""
        from .robot.sphere_kinematics import sphere_positions

        r = np.clip(np.asarray(rows, dtype=int) - self.pad, 0, self.q.shape[1] - 1)
        return sphere_positions(load_panda(), self.sphere_model, self.q[e, r].astype(np.float64), check_limits=False)


def _descriptor_model(sm: SphereModel) -> tuple[np.ndarray, SphereModel]:
    """The descriptor spheres' indices (D,) and the sphere model made of them alone."""
    from .robot.spheres import SphereModel

    links = list(sm.links)
    picked: list[int] = []
    for name in DESCRIPTOR_LINKS:
        members = [i for i, ln in enumerate(links) if ln == name]
        if members:
            picked.append(members[len(members) // 2])
    if not picked:
        raise InputError("sphere_model", f"has no spheres on any of {DESCRIPTOR_LINKS}")
    d_index = np.array(picked, dtype=int)
    sub = SphereModel(tuple(links[i] for i in d_index), sm.centers_link[d_index], sm.radii[d_index],
                      name=f"{sm.name}-descriptor")
    return d_index, sub


def build_library(recorded_q: ArrayLike, *, sphere_model: SphereModel | None = None, episodes: ArrayLike | None = None,
                  pad: int = 17, chunk: int = 4096) -> MotionLibrary:
    """A :class:`MotionLibrary` from recorded joints.

    Only the descriptor spheres are computed (one per link, :data:`DESCRIPTOR_LINKS`), on the
    recorded rows (the padding repeats rows), ``chunk`` configurations at a time, so that memory
    stays at the size of the library itself.

    Args:
        recorded_q: (E, R, 7) rad, recorded episodes of the other robot.
        sphere_model: the recordings' sphere model (default the shipped Panda model).
        episodes: (E,) their ids (default 0..E-1).
        pad: rows of the first and last pose added before and after each recording (>= 0): the
            largest delay a replayed ghost may have (the collision-avoidance scene: 17 steps).
        chunk: configurations per forward-kinematics batch (>= 1).
    """
    from .robot.fast_kinematics import compiled_sphere_positions
    from .robot.spheres import load_sphere_model

    q = as_array("recorded_q", recorded_q, (None, None, N_JOINTS))
    if q.shape[0] < 1 or q.shape[1] < 2:
        raise ShapeError("recorded_q", f"expected (E >= 1, R >= 2, 7) recorded joints, got {q.shape}")
    check_int_in("pad", pad, 0)
    check_positive_int("chunk", chunk)
    sm = load_sphere_model("panda") if sphere_model is None else sphere_model
    d_index, sub = _descriptor_model(sm)
    E, R = q.shape[:2]
    flat = q.reshape(-1, N_JOINTS)
    D3 = 3 * len(d_index)
    rec = np.empty((E * R, D3), dtype=np.float32)
    robot = load_panda()
    for a in range(0, flat.shape[0], chunk):  # compiled FK when numba is installed (equal to 1e-12 m)
        rec[a:a + chunk] = compiled_sphere_positions(robot, sub, flat[a:a + chunk])[..., :3].reshape(-1, D3)
    idx = np.clip(np.arange(R + 2 * pad) - pad, 0, R - 1)
    desc = np.ascontiguousarray(rec.reshape(E, R, D3)[:, idx])
    del rec
    ids = np.arange(E) if episodes is None else np.asarray(episodes, dtype=int)
    if ids.shape != (E,):
        raise ShapeError("episodes", f"expected ({E},) ids, got {ids.shape}")
    step = np.zeros_like(desc)
    np.subtract(desc[:, 1:], desc[:, :-1], out=step[:, 1:])
    return MotionLibrary(q.astype(np.float32), int(pad), desc, np.einsum("eld,eld->el", desc, desc), step,
                         np.einsum("eld,eld->el", step, step), d_index, ids, sm)


def default_library(hold_out_split: str = "eval") -> MotionLibrary:
    """The shipped ghost dataset as a library, without the ghost episodes that the
    collision-avoidance dataset's ``hold_out_split`` (``"eval"``, ``"train"`` or ``"none"``) replays.
    Built once per process and setting (about 0.5 s with numba, 1.5 s without), then cached. Where the recordings stand in the
    world is the forecast's business (:class:`MotionLibraryForecast` ``placement``)."""
    from ._validate import check_choice

    check_choice("hold_out_split", hold_out_split, ("eval", "train", "none"))
    return _default_library(str(hold_out_split))


@functools.lru_cache(maxsize=3)
def _default_library(hold_out_split: str) -> MotionLibrary:
    from .datasets.storage import load_dataset

    ca = load_dataset("collision_avoidance")
    ghost = ca.ghost_source
    q = ghost.arrays["q"].reshape(ghost.episodes, -1, N_JOINTS)
    held = set()
    if hold_out_split != "none":
        held = {int(ca.arrays["ghost_episode"][e]) for e in np.asarray(ca.split(hold_out_split))}
    keep = np.array([e for e in range(ghost.episodes) if e not in held], dtype=int)
    return build_library(q[keep].astype(np.float64), sphere_model=ghost.sphere_model, episodes=keep)


#: Placements :func:`detect_placement` tries (see :func:`~hybrid_planner.robot.mesh_distance.placement_matrix`).
NAMED_PLACEMENTS = ("mirror_x", "rotate_180")


def detect_placement(observed_now: ArrayLike, sphere_model: SphereModel | None = None, *, x_offset: float = 1.0,
                     tolerance_m: float = 1e-3) -> str | None:
    """Which named placement puts the recordings' base where the robot is seen, or None.

    The spheres on :data:`BASE_LINK` never move, so their observed centres identify the placement:
    each of :data:`NAMED_PLACEMENTS` (with ``x_offset``) is tried and the one whose placed base
    centres all lie within ``tolerance_m`` of the observed ones is returned.

    Args:
        observed_now: (N, 4) m, the other robot's spheres now (the sphere model's order).
        sphere_model: its sphere model (default the shipped Panda model).
    """
    from .robot.mesh_distance import apply_placement
    from .robot.spheres import load_sphere_model

    sm = load_sphere_model("panda") if sphere_model is None else sphere_model
    obs = as_array("observed_now", observed_now, (sm.n_spheres, 4))
    base = np.array([i for i, ln in enumerate(sm.links) if ln == BASE_LINK], dtype=int)
    if base.size == 0:
        return None
    rec = _base_centres(sm)[base]
    for name in NAMED_PLACEMENTS:
        if np.max(np.linalg.norm(apply_placement(rec, name, x_offset) - obs[base, :3], axis=1)) <= tolerance_m:
            return name
    return None


@functools.lru_cache(maxsize=4)
def _base_centres(sm: SphereModel) -> np.ndarray:
    from .robot import HOME_Q
    from .robot.sphere_kinematics import sphere_positions

    return sphere_positions(load_panda(), sm, np.asarray(HOME_Q), check_limits=False)[:, :3]


@dataclass(frozen=True, eq=False)
class MotionLibraryForecast:
    """The union of the ``k`` nearest library continuations (see the module docstring).

    Attributes:
        library: a :class:`MotionLibrary`.
        k: neighbours kept (>= 1); the forecast has ``k * N`` spheres per step.
        window: observed steps matched (>= 1; fewer at the phase start).
        motion_horizon_s: how much the motion counts against the pose (s, >= 0). The match cost per
            descriptor sphere is ``|p - p'|^2 + (τ/dt)^2 mean_j |Δp_j - Δp'_j|^2`` with ``τ`` this
            horizon: the position now plus the distance a velocity mismatch grows to after ``τ``.
        radius_growth_m_per_s: radius added per second of look-ahead (m/s, >= 0): measured on the
            shipped library, the worst sphere's error 0.8 s ahead (the next replan) is 4.6 cm at p90.
        radius_growth_max_m: the added radius stops growing here (m, >= 0): later steps are replanned
            before they are reached, and a ghost swollen without bound would block every target.
        placement: where the recordings stand in the world: ``"auto"`` (default: detected at every
            call from the observed base spheres, :func:`detect_placement`; an observation that
            matches no named placement raises :class:`PlacementNotRecognisedError`), one of
            :data:`NAMED_PLACEMENTS`, or a (4, 4) placement matrix
            (:func:`~hybrid_planner.robot.mesh_distance.placement_matrix`).
        x_offset: m, the named placements' x shift.
        dt: step duration, s.
        arcs: grow the radii of the current and the forecast rows by the deviation of the recorded
            arcs from the straight lines between steps (:mod:`hybrid_planner.arcs`). Default False:
            the deviation of the recordings is small (0.4 mm median, 5 mm at most per call on the
            validation calls) beside the look-ahead growth (+1 cm at the first forecast step), and
            on the validation sets growing by it cost collision-free episodes in closed loop (29 vs
            15 colliding of 450 at 80 ms); ``between_steps`` then says that the certificate takes
            the straight lines. The ``oracle`` and ``committed`` forecasts grow by it by default.
    """

    library: MotionLibrary = field(repr=False)
    k: int = 3
    window: int = 4
    motion_horizon_s: float = 1.0
    radius_growth_m_per_s: float = 0.1
    radius_growth_max_m: float = 0.06
    placement: str | np.ndarray = "auto"
    x_offset: float = 1.0
    dt: float = DT
    arcs: bool = False
    name: str = field(default="library", init=False)

    def __post_init__(self) -> None:
        from .robot.mesh_distance import placement_matrix

        if not isinstance(self.library, MotionLibrary):
            raise InputError("library", f"expected a MotionLibrary, got {type(self.library).__name__}")
        check_positive_int("k", self.k)
        check_positive_int("window", self.window)
        check_range("radius_growth_m_per_s", self.radius_growth_m_per_s, 0.0)
        check_range("motion_horizon_s", self.motion_horizon_s, 0.0)
        check_range("radius_growth_max_m", self.radius_growth_max_m, 0.0)
        check_range("dt", self.dt, 0.0, lo_open=True)
        check_range("x_offset", self.x_offset)
        if not (isinstance(self.placement, str) and self.placement == "auto"):
            placement_matrix(self.placement, self.x_offset)  # validates names and matrices

    @classmethod
    def default(cls, *, hold_out_split: str = "eval", **kwargs: Any) -> "MotionLibraryForecast":
        """With :func:`default_library` (the shipped ghost recordings, evaluation ghosts held out)."""
        return cls(default_library(hold_out_split), **kwargs)

    def describe(self) -> str:
        """What this forecast assumes about the other robot, in words (for certificates)."""
        return (f"it continues like one of the {self.k} nearest of {self.library.n_episodes} recorded motions of it "
                f"(radii +{self.radius_growth_m_per_s * 100:.0f} cm/s of look-ahead, up to "
                f"+{self.radius_growth_max_m * 100:.0f} cm)")

    def placement_for(self, observed: ArrayLike) -> np.ndarray:
        """(4, 4) placement matrix for an observation ``(t+1, N, 4)`` (detected when ``placement="auto"``)."""
        from .robot.mesh_distance import placement_matrix

        if isinstance(self.placement, str) and self.placement == "auto":
            name = detect_placement(np.asarray(observed)[-1], self.library.sphere_model, x_offset=self.x_offset)
            if name is None:
                raise PlacementNotRecognisedError(
                    f"the robot's {BASE_LINK} spheres match none of the placements {NAMED_PLACEMENTS} "
                    f"(x_offset {self.x_offset} m): the motion library cannot be placed on it")
            return placement_matrix(name, self.x_offset)
        return placement_matrix(self.placement, self.x_offset)

    def neighbours(self, observed: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ``k`` best matches of the last observed steps, from distinct library episodes:
        ``(episode, row, cost)`` arrays, best first.

        ``row`` is the library row matched to the last observation; ``cost`` the mean squared
        descriptor distance (m^2).
        """
        from .forecast import check_observed

        obs = check_observed(observed, np.asarray(observed).shape[0])
        self._check_model(obs)
        return self._neighbours(obs, self.placement_for(obs))

    def _check_model(self, obs: np.ndarray) -> None:
        if obs.shape[1] != self.library.sphere_model.n_spheres:
            raise ShapeError("observed", f"the library's sphere model has {self.library.sphere_model.n_spheres} "
                                         f"spheres, the observation {obs.shape[1]}")

    def _neighbours(self, obs: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lib = self.library
        w = min(self.window, obs.shape[0])
        D = lib.descriptor
        L = D.shape[1]
        # back into the recordings' frame (orthogonal A: distances are unchanged)
        seen = ((obs[-w:, lib.descriptor_index, :3] - M[:3, 3]) @ M[:3, :3]).reshape(w, -1)  # (w, D * 3)
        now = seen[-1].astype(np.float32)
        E, D3 = D.shape[0], D.shape[2]
        # |a - b|^2 = |a|^2 - 2 a.b + |b|^2: matrix products over the whole (contiguous) library
        dn = (D.reshape(E * L, D3) @ now).reshape(E, L)
        cost = lib.descriptor_sq[:, w - 1:] - 2.0 * dn[:, w - 1:] + float(now @ now)
        if w > 1 and self.motion_horizon_s > 0:
            steps = np.diff(seen, axis=0).astype(np.float32)  # (w - 1, D * 3): observed motion per step
            dots = np.ascontiguousarray((lib.step.reshape(E * L, D3) @ steps.T).T).reshape(w - 1, E, L)
            motion = np.zeros_like(cost)
            for j in range(w - 1):  # observed step j (rows j -> j + 1) against library row i - (w - 2 - j)
                a, b = j + 1, L - w + 2 + j
                motion += lib.step_sq[:, a:b]
                motion -= 2.0 * dots[j, :, a:b]
                motion += float(steps[j] @ steps[j])
            cost += ((self.motion_horizon_s / self.dt) ** 2 / (w - 1)) * motion
        cost = np.maximum(cost, 0.0) / (seen.shape[1] // 3)
        # the best moment of each recording, then the k best recordings: neighbours from distinct
        # episodes (adjacent rows of one recording would predict the same future k times)
        best_row = np.argmin(cost, axis=1)
        best = cost[np.arange(cost.shape[0]), best_row]
        k = min(self.k, best.size)
        e = np.argpartition(best, k - 1)[:k]
        e = e[np.argsort(best[e], kind="stable")]
        return e, best_row[e] + (w - 1), best[e]

    def __call__(self, observed: ArrayLike, horizon: int = STEPS_PER_PHASE) -> np.ndarray:
        from .forecast import check_observed

        obs = check_observed(observed, horizon)
        self._check_model(obs)
        n = obs.shape[0]
        M = self.placement_for(obs)
        e, i, _ = self._neighbours(obs, M)
        N = obs.shape[1]
        out = np.empty((horizon, len(e) * N, 4))
        out[:n] = np.tile(obs, (1, len(e), 1))
        if horizon == n:
            return out
        ahead = np.arange(1, horizon - n + 1) * self.dt  # (H,) s
        for m, (ee, ii) in enumerate(zip(e, i)):
            rows = ii + np.arange(0, horizon - n + 1)
            sp = self.library.spheres(int(ee), rows)  # (H + 1, N, 4), row 0 = the match, recordings' frame
            c = sp[..., :3] @ M[:3, :3].T + M[:3, 3]
            shift = obs[-1, :, :3] - c[0]
            block = out[n:, m * N:(m + 1) * N]
            block[..., :3] = c[1:] + shift
            block[..., 3] = obs[-1, :, 3] + np.minimum(self.radius_growth_m_per_s * ahead[:, None],
                                                       self.radius_growth_max_m)
        if self.arcs:
            # between steps the recorded arm turns on arcs: grow the current row and the forecast rows
            # by their chords' deviation (hybrid_planner.arcs), from the recordings' own joints — one
            # batched call for all neighbours (the intervals between two neighbours' blocks are dropped)
            H1 = horizon - n + 1
            q = np.concatenate([self.library.joints(int(ee), ii + np.arange(H1)) for ee, ii in zip(e, i)])
            dev = chord_deviation(q)
            for m in range(len(e)):
                rows_now = out[n - 1:, m * N:(m + 1) * N]
                rows_now[:] = grow_radii(rows_now, dev[m * H1:m * H1 + H1 - 1])
        return out

    @property
    def between_steps(self) -> str:
        """How the other arm is taken to move between steps (see :mod:`hybrid_planner.arcs`)."""
        if not self.arcs:
            from .forecast import STRAIGHT_LINES

            return STRAIGHT_LINES + " (the look-ahead growth is larger than the recordings' arcs deviate, " \
                                    "but that is not a proof; arcs=True bounds them)"
        return ("it moves joint-linearly between steps as its recordings do; radii grown by the arcs' deviation "
                "from the chords")

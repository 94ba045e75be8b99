"""A data-driven forecast of the other robot: nearest neighbours in a library of its recorded motions.

The ghost Panda does the same kind of work as ours (pick, place, retract between sampled areas),
so its recent motion says a lot about its next second. :class:`MotionLibraryForecast`
(``"library"``) keeps a library of recorded ghost episodes — joints, placed in the world as the
scene places the ghost — and, given the spheres seen so far, finds the ``k`` library moments whose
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
    f = MotionLibraryForecast.default()            # the shipped library, eval ghosts held out
    ghost_phase = f(observed_ghost, horizon=35)     # (35, 3 * 61, 4): three neighbours' futures
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from ._validate import as_array, check_positive_int, check_range
from .errors import InputError, OutOfRangeError, ShapeError
from .limits import DT, N_JOINTS, STEPS_PER_PHASE
from .robot import load_panda

__all__ = ["MotionLibrary", "MotionLibraryForecast", "build_library", "default_library", "DESCRIPTOR_LINKS"]

#: One descriptor sphere per link, matched in the nearest-neighbour search (by link name).
DESCRIPTOR_LINKS = ("panda_link2", "panda_link3", "panda_link4", "panda_link5", "panda_link6", "panda_link7",
                    "panda_hand", "panda_leftfinger")


@dataclass(frozen=True, eq=False)
class MotionLibrary:
    """Recorded motions of the other robot, placed in the world, padded for delays.

    Attributes:
        q: (E, L, 7) rad, recorded joints per library episode; the first and last recorded rows are
            repeated ``pad`` times (a delayed ghost holds its first pose, a finished one its last).
        descriptor: (E, L, D * 3) m, the placed centres of the descriptor spheres at every row, flat.
        descriptor_sq: (E, L) m^2, the squared norm of each row of ``descriptor``.
        step: (E, L, D * 3) m, ``descriptor[:, l] - descriptor[:, l - 1]`` (0 at l = 0): the motion per step.
        step_sq: (E, L) m^2, its squared norms.
        descriptor_index: (D,) indices of the descriptor spheres in the sphere model.
        episodes: (E,) the ghost dataset's episode index of each library episode.
        placement, x_offset: how the recordings are placed (:func:`~hybrid_planner.mesh_distance.apply_placement`).
        sphere_model: the sphere model of the recordings.
    """

    q: np.ndarray
    descriptor: np.ndarray
    descriptor_sq: np.ndarray
    step: np.ndarray
    step_sq: np.ndarray
    descriptor_index: np.ndarray
    episodes: np.ndarray
    placement: str
    x_offset: float
    sphere_model: object = field(repr=False)

    @property
    def n_episodes(self) -> int:
        return int(self.q.shape[0])

    def spheres(self, e: int, rows: np.ndarray) -> np.ndarray:
        """(len(rows), N, 4) m, placed world spheres of library episode ``e`` at ``rows`` (clamped)."""
        from .mesh_distance import apply_placement_spheres
        from .spheres import sphere_positions

        r = np.clip(np.asarray(rows, dtype=int), 0, self.q.shape[1] - 1)
        rec = sphere_positions(load_panda(), self.sphere_model, self.q[e, r], check_limits=False)
        return apply_placement_spheres(rec, self.placement, self.x_offset)


def build_library(recorded_q, *, placement: str = "mirror_x", x_offset: float = 1.0, sphere_model=None,
                  episodes=None, pad: int = 17) -> MotionLibrary:
    """A :class:`MotionLibrary` from recorded joints.

    Args:
        recorded_q: (E, R, 7) rad, recorded episodes of the other robot.
        placement, x_offset: where the recordings are placed in the world.
        sphere_model: the recordings' sphere model (default the shipped Panda model).
        episodes: (E,) their ids (default 0..E-1).
        pad: rows of the first and last pose added before and after each recording (>= 0): the
            largest delay a replayed ghost may have (the collision-avoidance scene: 17 steps).
    """
    from .mesh_distance import apply_placement_spheres
    from .spheres import load_sphere_model, sphere_positions

    q = as_array("recorded_q", recorded_q, (None, None, N_JOINTS))
    if q.shape[0] < 1 or q.shape[1] < 2:
        raise ShapeError("recorded_q", f"expected (E >= 1, R >= 2, 7) recorded joints, got {q.shape}")
    if isinstance(pad, bool) or not isinstance(pad, (int, np.integer)) or pad < 0:
        raise OutOfRangeError("pad", f"expected an integer >= 0, got {pad!r}")
    sm = load_sphere_model("panda") if sphere_model is None else sphere_model
    idx = np.clip(np.arange(q.shape[1] + 2 * pad) - pad, 0, q.shape[1] - 1)
    qp = np.ascontiguousarray(q[:, idx])
    links = list(sm.links)
    d_index = []
    for name in DESCRIPTOR_LINKS:
        members = [i for i, ln in enumerate(links) if ln == name]
        if members:
            d_index.append(members[len(members) // 2])
    if not d_index:
        raise InputError("sphere_model", f"has no spheres on any of {DESCRIPTOR_LINKS}")
    d_index = np.array(d_index, dtype=int)
    E, L = qp.shape[:2]
    rec = sphere_positions(load_panda(), sm, qp.reshape(-1, N_JOINTS), check_limits=False)[:, d_index]
    desc = apply_placement_spheres(rec, placement, x_offset)[..., :3].reshape(E, L, 3 * len(d_index))
    desc = np.ascontiguousarray(desc, dtype=np.float32)
    ids = np.arange(E) if episodes is None else np.asarray(episodes, dtype=int)
    if ids.shape != (E,):
        raise ShapeError("episodes", f"expected ({E},) ids, got {ids.shape}")
    step = np.zeros_like(desc)
    step[:, 1:] = desc[:, 1:] - desc[:, :-1]
    return MotionLibrary(qp, desc, np.einsum("eld,eld->el", desc, desc), step, np.einsum("eld,eld->el", step, step),
                         d_index, ids, placement, float(x_offset), sm)


def default_library(placement: str = "mirror_x", x_offset: float = 1.0, hold_out_split: str = "eval") -> MotionLibrary:
    """The shipped ghost dataset as a library, without the ghost episodes that the
    collision-avoidance dataset's ``hold_out_split`` (``"eval"``, ``"train"`` or ``"none"``) replays.
    Built once per process and setting (about 8 s on 2 cores), then cached."""
    from ._validate import check_choice

    check_choice("hold_out_split", hold_out_split, ("eval", "train", "none"))
    check_choice("placement", placement, ("mirror_x", "rotate_180"))
    return _default_library(str(placement), float(x_offset), str(hold_out_split))


@functools.lru_cache(maxsize=4)
def _default_library(placement: str, x_offset: float, hold_out_split: str) -> MotionLibrary:
    from .datasets.storage import load_dataset

    ca = load_dataset("collision_avoidance")
    ghost = ca.ghost_source
    q = ghost.arrays["q"].astype(np.float64).reshape(ghost.episodes, -1, N_JOINTS)
    held = set()
    if hold_out_split != "none":
        held = {int(ca.arrays["ghost_episode"][e]) for e in np.asarray(ca.split(hold_out_split))}
    keep = np.array([e for e in range(ghost.episodes) if e not in held], dtype=int)
    return build_library(q[keep], placement=placement, x_offset=x_offset, sphere_model=ghost.sphere_model,
                         episodes=keep)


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
        dt: step duration, s.
    """

    library: MotionLibrary = field(repr=False)
    k: int = 3
    window: int = 4
    motion_horizon_s: float = 1.0
    radius_growth_m_per_s: float = 0.1
    radius_growth_max_m: float = 0.06
    dt: float = DT
    name: str = field(default="library", init=False)

    def __post_init__(self):
        if not isinstance(self.library, MotionLibrary):
            raise InputError("library", f"expected a MotionLibrary, got {type(self.library).__name__}")
        check_positive_int("k", self.k)
        check_positive_int("window", self.window)
        check_range("radius_growth_m_per_s", self.radius_growth_m_per_s, 0.0)
        check_range("motion_horizon_s", self.motion_horizon_s, 0.0)
        check_range("radius_growth_max_m", self.radius_growth_max_m, 0.0)
        check_range("dt", self.dt, 0.0, lo_open=True)

    @classmethod
    def default(cls, *, placement: str = "mirror_x", x_offset: float = 1.0, **kwargs) -> "MotionLibraryForecast":
        """With :func:`default_library` (the shipped ghost recordings, evaluation ghosts held out)."""
        return cls(default_library(placement, float(x_offset)), **kwargs)

    def neighbours(self, observed) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ``k`` best matches of the last observed steps, from distinct library episodes:
        ``(episode, row, cost)`` arrays, best first.

        ``row`` is the library row matched to the last observation; ``cost`` the mean squared
        descriptor distance (m^2).
        """
        from .forecast import check_observed

        obs = check_observed(observed, np.asarray(observed).shape[0])
        lib = self.library
        if obs.shape[1] != lib.sphere_model.n_spheres:
            raise ShapeError("observed", f"the library's sphere model has {lib.sphere_model.n_spheres} spheres, "
                                         f"the observation {obs.shape[1]}")
        w = min(self.window, obs.shape[0])
        D = lib.descriptor
        L = D.shape[1]
        seen = obs[-w:, lib.descriptor_index, :3].reshape(w, -1).astype(np.float64)  # (w, D * 3)
        now = seen[-1].astype(np.float32)
        # |a - b|^2 = |a|^2 - 2 a.b + |b|^2: one matrix product per term
        cost = lib.descriptor_sq[:, w - 1:] - 2.0 * (D[:, w - 1:] @ now) + float(now @ now)
        if w > 1 and self.motion_horizon_s > 0:
            steps = np.diff(seen, axis=0).astype(np.float32)  # (w - 1, D * 3): observed motion per step
            dots = lib.step @ steps.T  # (E, L, w - 1)
            motion = np.zeros_like(cost)
            for j in range(w - 1):  # observed step j (rows j -> j + 1) against library row i - (w - 2 - j)
                a, b = j + 1, L - w + 2 + j
                motion += lib.step_sq[:, a:b] - 2.0 * dots[:, a:b, j] + float(steps[j] @ steps[j])
            cost = cost + (self.motion_horizon_s / self.dt) ** 2 * motion / (w - 1)
        cost = np.maximum(cost, 0.0) / (seen.shape[1] // 3)
        # the best moment of each recording, then the k best recordings: neighbours from distinct
        # episodes (adjacent rows of one recording would predict the same future k times)
        best_row = np.argmin(cost, axis=1)
        best = cost[np.arange(cost.shape[0]), best_row]
        k = min(self.k, best.size)
        e = np.argpartition(best, k - 1)[:k]
        e = e[np.argsort(best[e], kind="stable")]
        return e, best_row[e] + (w - 1), best[e]

    def __call__(self, observed, horizon: int = STEPS_PER_PHASE) -> np.ndarray:
        from .forecast import check_observed

        obs = check_observed(observed, horizon)
        n = obs.shape[0]
        e, i, _ = self.neighbours(obs)
        N = obs.shape[1]
        out = np.empty((horizon, len(e) * N, 4))
        out[:n] = np.tile(obs, (1, len(e), 1))
        if horizon == n:
            return out
        ahead = np.arange(1, horizon - n + 1) * self.dt  # (H,) s
        for m, (ee, ii) in enumerate(zip(e, i)):
            rows = ii + np.arange(0, horizon - n + 1)
            sp = self.library.spheres(int(ee), rows)  # (H + 1, N, 4), row 0 = the match
            shift = obs[-1, :, :3] - sp[0, :, :3]
            block = out[n:, m * N:(m + 1) * N]
            block[..., :3] = sp[1:, :, :3] + shift
            block[..., 3] = obs[-1, :, 3] + np.minimum(self.radius_growth_m_per_s * ahead[:, None],
                                                       self.radius_growth_max_m)
        return out

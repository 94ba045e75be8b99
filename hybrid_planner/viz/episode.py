"""What the viewer shows: an episode as plain arrays (:class:`EpisodeView`).

The viewer does not depend on where an episode comes from. Adapters build an
:class:`EpisodeView` from a dataset episode (:mod:`hybrid_planner.viz.sources`) or from an
evaluation run; anything else (a notebook, a test) can build one directly from arrays:

.. code-block:: python

    from hybrid_planner.viz import EpisodeView, PathSegment, ee_points, write_html

    view = EpisodeView(q=q_executed,                    # (T, 7) rad, the actuated Panda
                       ghost_spheres=ghost,             # (T, 61, 4) world x, y, z, r
                       targets=targets,                 # (P, 7) poses, one per phase
                       paths={"executed": [PathSegment(ee_points(q_executed))],
                              "ground_truth": [PathSegment(ee_points(q_expert))]})
    write_html(view, "episode.html")

Collisions are the thesis's sphere test (:func:`hybrid_planner.robot.collision.signed_distances`
below ``collision_margin``) between the actuated Panda's spheres and the ghost's (and any
static obstacle spheres), step by step.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .._validate import as_array, check_choice, check_range
from ..errors import InputError, OutOfRangeError, ShapeError, UnknownNameError
from ..robot.collision import check_spheres, signed_distances
from ..robot.limits import DT, N_JOINTS, STEPS_PER_PHASE
from ..robot.pose import validate_pose
from ..smoothness import min_jerk
from .colors import PATH_KINDS

if TYPE_CHECKING:
    from ..robot.model import RobotModel

__all__ = [
    "PathSegment",
    "EpisodeView",
    "Collision",
    "PHASE_NAMES",
    "GHOST_PLACEMENTS",
    "ee_points",
    "plan_segments",
    "demo_episode",
]

#: Phase number (as in the thesis tables' ``phase`` column) -> name.
PHASE_NAMES: dict[int, str] = {1: "pick", 2: "place", 3: "retract"}

#: How the ghost's recording is placed (see :func:`hybrid_planner.robot.mesh_distance.apply_placement`).
GHOST_PLACEMENTS: tuple[str, ...] = ("mirror_x", "rotate_180")


@dataclass(frozen=True, eq=False)
class PathSegment:
    """A piece of an end-effector path.

    Attributes:
        points: (N, 3) m, world frame, one point per trajectory step.
        start_step: episode step from which the segment is shown; ``None``: always shown.
        end_step: episode step (exclusive) after which it is hidden; ``None``: until the next
            segment of the same kind with a ``start_step`` starts (a replan), else the end.
        label: free text (e.g. ``"replan at step 8"``).
    """

    points: np.ndarray
    start_step: int | None = None
    end_step: int | None = None
    label: str = ""

    def __post_init__(self):
        P = as_array("points", self.points, (None, 3)).copy()
        if len(P) == 0:
            raise ShapeError("points", "a path segment needs at least one point, got shape (0, 3)")
        P.setflags(write=False)
        object.__setattr__(self, "points", P)
        for name in ("start_step", "end_step"):
            v = getattr(self, name)
            if v is not None:
                if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                    raise OutOfRangeError(name, f"expected a step index >= 0 or None, got {v!r}")
                object.__setattr__(self, name, int(v))
        if self.start_step is not None and self.end_step is not None and self.end_step <= self.start_step:
            raise OutOfRangeError("end_step", f"must be > start_step ({self.start_step}), got {self.end_step}")


@dataclass(frozen=True)
class Collision:
    """One colliding sphere pair at one step.

    Attributes:
        step: episode step.
        robot_sphere: index into the actuated Panda's spheres.
        other: ``"ghost"`` or ``"obstacle"``.
        other_sphere: index into the ghost's spheres (or the obstacle spheres).
        distance: signed distance (m), below the margin (negative: penetration depth).
    """

    step: int
    robot_sphere: int
    other: str
    other_sphere: int
    distance: float


def _robot():
    from ..robot import load_panda

    return load_panda()


def ee_points(q: np.ndarray, robot: RobotModel | None = None) -> np.ndarray:
    """End-effector positions (T, 3) m of joint trajectory ``q: (T, 7)`` rad (``panda_grasptarget``).

    Joints are not checked against the position limits: the viewer shows what it is given.
    """
    robot = robot or _robot()
    Q = robot.check_q(q, "q", check_limits=False)
    T = robot.frame_transforms(np.atleast_2d(Q), check_limits=False)
    return T[..., :3, 3].reshape(-1, 3)


def plan_segments(plans: Sequence[tuple[int, np.ndarray]], robot: RobotModel | None = None, *,
                  label: str = "plan") -> list[PathSegment]:
    """Path segments of replans: ``plans`` is a list of ``(start_step, q (N, 7) rad)``.

    Each segment is shown from its start step until the next plan starts.
    """
    return [PathSegment(ee_points(q, robot), start_step=int(s), label=f"{label} at step {int(s)}") for s, q in plans]


def _int_array(name: str, value, shape) -> np.ndarray:
    arr = np.asarray(value)
    if arr.shape != tuple(shape) or not (np.issubdtype(arr.dtype, np.integer) or np.all(np.mod(arr, 1) == 0)):
        raise ShapeError(name, f"expected integers of shape {tuple(shape)}, got {arr.dtype} {arr.shape}")
    return arr.astype(np.int64)


@dataclass(frozen=True, eq=False)
class EpisodeView:
    """An episode to show: the actuated Panda's motion and everything drawn around it.

    Attributes:
        q: (T, 7) rad, the actuated Panda's joints at each step (the motion that is animated:
            executed in a run, the expert's in a dataset episode).
        dt: s per step (animation plays in real time at speed 1).
        ghost_spheres: (T, S, 4) or (S, 4) world x, y, z, r m of the second Panda, already
            placed (``mirror_x`` / ``rotate_180`` applied); ``None``: no ghost.
        ghost_q: (T, 7) rad, the ghost's joints in its own base frame (optional); with
            ``ghost_placement="rotate_180"`` the ghost can be drawn as a real Panda with meshes.
        ghost_placement: ``"mirror_x"`` (the thesis: a reflection, drawn as spheres) or ``"rotate_180"``.
        targets: (P, 7) target poses (x, y, z, w, i, j, k), e.g. one per phase.
        target_steps: (P,) step at which each target becomes active (default: phase starts
            ``0, 34, 68, ...``).
        phases: (T,) phase number per step (1 pick, 2 place, 3 retract); default from 34-step phases.
        paths: kind -> segments; kinds are ``proposal``, ``refined``, ``executed``, ``ground_truth``.
        robot_spheres: (T, 61, 4) world spheres of the actuated Panda; default: FK of ``q``
            with the shipped sphere model.
        obstacles: (K, 4) static sphere obstacles (x, y, z, r) m.
        boxes: name -> (center (3,), size (3,)) m, static axis-aligned boxes (e.g. the bar).
        areas: name -> (x_min, x_max, y_min, y_max) m, drawn flat on the floor.
        collision_margin: m; a pair collides when its signed distance is below this.
        title: shown in the page.
        info: free-form key -> value shown in the page (e.g. episode number, run name).
        ghost_forecast_from: step from which ``ghost_spheres`` are a forecast, not a record (drawn
            in the forecast colour from then on); ``None``: every step was seen.
        notes: lines of text shown in the page's panel (e.g. a plan's verdict).
        step_notes: (T,) text per step, shown with the step in the page (instead of the phase name).
        clearance_curves: kind (``proposal``, ``refined``, ...) -> (T,) m, a clearance per step drawn
            as a chart in the page's panel, in the kind's colour.
        clearance_margin: m, drawn as a dashed line in that chart (e.g. the certificate's margin).
        clearance_window: (first, last) steps shaded in that chart (e.g. the certified horizon), or None.
    """

    q: np.ndarray
    dt: float = DT
    ghost_spheres: np.ndarray | None = None
    ghost_q: np.ndarray | None = None
    ghost_placement: str = "mirror_x"
    targets: np.ndarray | None = None
    target_steps: np.ndarray | None = None
    phases: np.ndarray | None = None
    paths: Mapping[str, Sequence[PathSegment]] = field(default_factory=dict)
    robot_spheres: np.ndarray | None = None
    obstacles: np.ndarray | None = None
    boxes: Mapping[str, tuple] = field(default_factory=dict)
    areas: Mapping[str, Sequence[float]] = field(default_factory=dict)
    collision_margin: float = 0.0
    title: str = ""
    info: Mapping[str, object] = field(default_factory=dict)
    ghost_forecast_from: int | None = None
    notes: Sequence[str] = ()
    step_notes: Sequence[str] | None = None
    clearance_curves: Mapping[str, np.ndarray] = field(default_factory=dict)
    clearance_margin: float | None = None
    clearance_window: tuple[int, int] | None = None

    def __post_init__(self):
        set_ = functools.partial(object.__setattr__, self)
        q = as_array("q", self.q, (None, N_JOINTS))
        if len(q) == 0:
            raise ShapeError("q", f"needs at least one step, got shape {q.shape}")
        T = len(q)
        set_("q", q)
        set_("dt", check_range("dt", self.dt, 0.0, lo_open=True))
        if self.ghost_spheres is not None:
            g = check_spheres("ghost_spheres", self.ghost_spheres, min_ndim=2, max_ndim=3)
            if g.ndim == 2:
                g = np.broadcast_to(g, (T,) + g.shape)
            elif g.shape[0] != T:
                raise ShapeError("ghost_spheres", f"expected {T} steps (as q), got shape {g.shape}")
            set_("ghost_spheres", g)
        check_choice("ghost_placement", self.ghost_placement, GHOST_PLACEMENTS)
        if self.ghost_q is not None:
            set_("ghost_q", as_array("ghost_q", self.ghost_q, (T, N_JOINTS)))
        if self.targets is not None:
            tg = validate_pose("targets", np.atleast_2d(np.asarray(self.targets, dtype=float)), batch=True)
            set_("targets", tg)
            if self.target_steps is None:
                steps = np.arange(len(tg)) * STEPS_PER_PHASE
            else:
                steps = _int_array("target_steps", self.target_steps, (len(tg),))
            if np.any(steps < 0) or np.any(np.diff(steps) < 0):
                raise OutOfRangeError("target_steps", f"must be >= 0 and non-decreasing, got {steps.tolist()}")
            set_("target_steps", steps)
        elif self.target_steps is not None:
            raise InputError("target_steps", "given without targets")
        if self.phases is None:
            ph = np.minimum(np.arange(T) // STEPS_PER_PHASE, 2) + 1
        else:
            ph = _int_array("phases", self.phases, (T,))
        set_("phases", ph)
        paths = {}
        for kind, segs in dict(self.paths or {}).items():
            check_choice("paths", kind, PATH_KINDS)
            if isinstance(segs, PathSegment):
                segs = [segs]
            segs = tuple(segs)
            if not all(isinstance(s, PathSegment) for s in segs):
                raise InputError(f"paths[{kind!r}]", "expected a sequence of PathSegment")
            if segs:
                paths[kind] = segs
        set_("paths", paths)
        if self.robot_spheres is not None:
            rs = check_spheres("robot_spheres", self.robot_spheres, min_ndim=3, max_ndim=3)
            if rs.shape[0] != T:
                raise ShapeError("robot_spheres", f"expected {T} steps (as q), got shape {rs.shape}")
            set_("robot_spheres", rs)
        if self.obstacles is not None:
            set_("obstacles", check_spheres("obstacles", np.atleast_2d(np.asarray(self.obstacles, dtype=float)), max_ndim=2))
        boxes = {}
        for name, spec in dict(self.boxes or {}).items():
            try:
                c, s = spec
            except (TypeError, ValueError):
                raise InputError(f"boxes[{name!r}]", "expected (center (3,), size (3,)) m") from None
            c = as_array(f"boxes[{name!r}].center", c, (3,))
            s = as_array(f"boxes[{name!r}].size", s, (3,))
            if np.any(s <= 0):
                raise OutOfRangeError(f"boxes[{name!r}].size", f"every side must be > 0 m, got {s.tolist()}")
            boxes[str(name)] = (c, s)
        set_("boxes", boxes)
        areas = {}
        for name, a in dict(self.areas or {}).items():
            a = as_array(f"areas[{name!r}]", a, (4,))
            if a[0] >= a[1] or a[2] >= a[3]:
                raise OutOfRangeError(f"areas[{name!r}]", f"expected x_min < x_max and y_min < y_max, got {a.tolist()}")
            areas[str(name)] = a
        set_("areas", areas)
        set_("collision_margin", check_range("collision_margin", self.collision_margin))
        if not isinstance(self.title, str):
            raise InputError("title", f"expected a string, got {type(self.title).__name__}")
        set_("info", dict(self.info or {}))
        f = self.ghost_forecast_from
        if f is not None:
            if self.ghost_spheres is None:
                raise InputError("ghost_forecast_from", "given without ghost_spheres")
            if isinstance(f, bool) or not isinstance(f, (int, np.integer)) or not 0 <= f <= T:
                raise OutOfRangeError("ghost_forecast_from", f"expected a step in [0, {T}] or None, got {f!r}")
            set_("ghost_forecast_from", int(f))
        if isinstance(self.notes, str) or not all(isinstance(x, str) for x in self.notes):
            raise InputError("notes", "expected a sequence of strings (lines)")
        set_("notes", tuple(self.notes))
        if self.step_notes is not None:
            sn = self.step_notes
            if isinstance(sn, str) or len(sn) != T or not all(isinstance(x, str) for x in sn):
                raise ShapeError("step_notes", f"expected {T} strings (one per step)")
            set_("step_notes", tuple(sn))
        curves = {}
        for kind, c in dict(self.clearance_curves or {}).items():
            check_choice("clearance_curves", kind, PATH_KINDS)
            curves[kind] = as_array(f"clearance_curves[{kind!r}]", c, (T,), finite=False)
        set_("clearance_curves", curves)
        if self.clearance_margin is not None:
            set_("clearance_margin", check_range("clearance_margin", self.clearance_margin))
        if self.clearance_window is not None:
            w = _int_array("clearance_window", self.clearance_window, (2,))
            if not 0 <= w[0] <= w[1] < T:
                raise OutOfRangeError("clearance_window", f"expected steps 0 <= first <= last < {T}, got {w.tolist()}")
            set_("clearance_window", (int(w[0]), int(w[1])))

    # ------------------------------------------------------------------ derived
    @property
    def n_steps(self) -> int:
        """Number of steps ``T``."""
        return len(self.q)

    @functools.cached_property
    def robot_sphere_trajectory(self) -> np.ndarray:
        """(T, S, 4) world spheres of the actuated Panda (given, or FK of ``q``)."""
        if self.robot_spheres is not None:
            return self.robot_spheres
        from ..robot.sphere_kinematics import sphere_positions
        from ..robot.spheres import load_sphere_model

        return sphere_positions(_robot(), load_sphere_model("panda"), self.q, check_limits=False)

    @functools.cached_property
    def clearances(self) -> dict[str, np.ndarray]:
        """Signed distances per step: ``"ghost"`` -> (T, S, Sg), ``"obstacle"`` -> (T, S, K) m."""
        out = {}
        R = self.robot_sphere_trajectory
        if self.ghost_spheres is not None:
            out["ghost"] = signed_distances(R, self.ghost_spheres)
        if self.obstacles is not None:
            out["obstacle"] = signed_distances(R, self.obstacles)
        return out

    @functools.cached_property
    def collisions(self) -> tuple[tuple[Collision, ...], ...]:
        """Per step, the colliding sphere pairs, deepest first."""
        per_step: list[list[Collision]] = [[] for _ in range(self.n_steps)]
        for other, D in self.clearances.items():
            t, i, j = np.nonzero(D < self.collision_margin)
            for a, b, c in zip(t, i, j):
                per_step[a].append(Collision(int(a), int(b), other, int(c), float(D[a, b, c])))
        return tuple(tuple(sorted(c, key=lambda x: x.distance)) for c in per_step)

    @property
    def min_clearance(self) -> np.ndarray:
        """(T,) least signed distance (m) of the actuated Panda to the ghost and obstacles (inf if none)."""
        m = np.full(self.n_steps, np.inf)
        for D in self.clearances.values():
            m = np.minimum(m, D.min(axis=(1, 2)))
        return m

    def phase_name(self, step: int) -> str:
        assert self.phases is not None  # set in __post_init__
        p = int(self.phases[step])
        return PHASE_NAMES.get(p, f"phase {p}")

    def segment_windows(self, kind: str) -> list[tuple[PathSegment, int, int]]:
        """Segments of ``kind`` with the step window [first, last) in which each is shown."""
        if kind not in PATH_KINDS:
            raise UnknownNameError("kind", f"unknown path kind {kind!r}; valid: {', '.join(PATH_KINDS)}")
        segs = list(self.paths.get(kind, ()))
        starts = sorted({s.start_step for s in segs if s.start_step is not None})
        out = []
        for s in segs:
            if s.start_step is None:
                out.append((s, 0, self.n_steps))
                continue
            later = [x for x in starts if x > s.start_step]
            end = s.end_step if s.end_step is not None else (later[0] if later else self.n_steps)
            out.append((s, min(s.start_step, self.n_steps), min(end, self.n_steps)))
        return out


# ============================================================================ a synthetic episode
def demo_episode(*, ghost_placement: str = "mirror_x", seed: int = 0) -> EpisodeView:
    """A synthetic three-phase episode (no dataset needed), for docs, tests and ``viz --demo``.

    The actuated Panda moves home -> left (pick) -> right (place) -> home (retract) along
    minimum-jerk joint paths; the ghost, placed by ``ghost_placement``, reaches into the middle
    during the place phase, so the arms collide for about ten steps (48-57). The proposal is the
    motion with smooth noise, the refined plan 40 % of that noise, the ground truth 15 %; the
    executed motion is the animated one. Deterministic for a seed.
    """
    from ..robot import HOME_Q
    from ..robot.mesh_distance import apply_placement_spheres
    from ..robot.sphere_kinematics import sphere_positions
    from ..robot.spheres import load_sphere_model

    check_choice("ghost_placement", ghost_placement, GHOST_PLACEMENTS)
    rng = np.random.default_rng(seed)
    robot = _robot()
    home = np.asarray(HOME_Q, dtype=float)
    q_pick = np.array([0.55, 0.1, 0.0, -2.2, 0.0, 2.3, 0.785 + 0.55])
    q_place = np.array([-0.55, 0.1, 0.0, -2.2, 0.0, 2.3, 0.785 - 0.55])
    n = STEPS_PER_PHASE
    q = np.concatenate([min_jerk(home, q_pick, n), min_jerk(q_pick, q_place, n), min_jerk(q_place, home, n)])
    g_reach = np.array([0.0, -0.1, 0.0, -2.4, 0.0, 2.2, 0.785])
    ghost_q = np.concatenate([np.repeat(home[None], 40, axis=0), min_jerk(home, g_reach, 17),
                              min_jerk(g_reach, home, 17), np.repeat(home[None], len(q) - 74, axis=0)])
    ghost = apply_placement_spheres(sphere_positions(robot, load_sphere_model("panda"), ghost_q, check_limits=False),
                                    ghost_placement)
    targets = np.stack([robot.ee_pose(x) for x in (q_pick, q_place, home)])
    bumps = np.sin(np.linspace(0, np.pi, n))[:, None]
    segments: dict[str, list[PathSegment]] = {"proposal": [], "refined": [], "ground_truth": []}
    for p in range(3):
        sl = slice(p * n, (p + 1) * n)
        noise = bumps * rng.normal(0.0, 0.12, size=(1, N_JOINTS))
        for kind, f in (("proposal", 1.0), ("refined", 0.4), ("ground_truth", 0.15)):
            segments[kind].append(PathSegment(ee_points(q[sl] + f * noise, robot),
                                              start_step=None if kind == "ground_truth" else p * n,
                                              label=f"{kind}, phase {p + 1}"))
    return EpisodeView(
        q=q,
        ghost_spheres=ghost,
        ghost_q=ghost_q,
        ghost_placement=ghost_placement,
        targets=targets,
        paths={**segments, "executed": [PathSegment(ee_points(q, robot))]},
        title="demo episode (synthetic)",
        info={"source": "demo_episode", "seed": seed, "ghost": ghost_placement},
    )

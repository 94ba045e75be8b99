"""The metrics of the simulated evaluation (thesis section 4.2), from executed joint states.

Every function takes plain arrays, so each can be checked on hand-made trajectories
(``tests/test_metrics.py``); :func:`episode_metrics` applies them to an executed episode and
:func:`summarize` aggregates episodes into one row of the comparison table.

* **Accuracy** (table 4.1): position (m) and angle (rad) between the end effector at the last
  step of each phase and the phase's target (:func:`final_pose_errors`).
* **Smoothness** (figures 4.6–4.8): forward finite differences of the joints
  (:func:`hybrid_planner.smoothness.finite_differences`): per-step, per-joint velocity,
  acceleration and jerk (:func:`step_profiles`) and the number of (step, joint) entries over the
  limits (:func:`count_violations`, via :func:`hybrid_planner.smoothness.check_limits`). Counts are
  taken on the whole executed episode — the three phases one after the other (:func:`join_phases`:
  a phase's row 0 is measured one step after the previous phase's last row, the step in which the
  arm holds its last command while the ghost moves on) — with the arm at rest before the episode and
  after it, so jumps at phase boundaries and a stop at the end count too. Reported against cuRobo's limits (jerk 500 rad/s³,
  acceleration 15) and the datasheet's.
* **Collisions** (figure 4.9, table 4.2): a phase collides when, at any of its 34 steps, any sphere
  of the arm intersects any sphere of the ghost (signed distance below the margin); at most one
  collision per phase. The same on the exact link meshes (coal, :class:`~hybrid_planner.mesh_distance.MeshDistanceChecker`)
  between the arm and the placed ghost Panda. An episode succeeds when no phase collided.
* **Planning time** per call: wall time of ``plan()``, median and 95th percentile.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validate import as_array
from ..errors import ShapeError
from ..limits import DATASHEET_LIMITS, DT, N_JOINTS, PLANNING_LIMITS, JointLimits
from ..smoothness import check_limits, finite_differences

__all__ = [
    "final_pose_errors", "target_distance_profile", "step_profiles", "max_abs_profiles", "count_violations",
    "join_phases", "violation_entries", "PhaseCollision", "sphere_phase_collision", "mesh_phase_collision", "EpisodeMetrics",
    "episode_metrics", "summarize", "LIMIT_SETS", "PHASE_KEYS",
]

#: Limit sets the smoothness is reported against, by report key.
LIMIT_SETS: dict[str, JointLimits] = {"curobo": PLANNING_LIMITS, "datasheet": DATASHEET_LIMITS}
PHASE_KEYS = ("pick", "place", "retract")


# ============================================================================ accuracy
def final_pose_errors(q_final, targets, robot=None) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and angle (rad) errors of the end effector against targets.

    Args:
        q_final: (P, 7) rad, the joints at the last step of each phase.
        targets: (P, 7) target poses (x, y, z, w, i, j, k).

    Returns:
        ``(pos_m (P,), ang_rad (P,))``.
    """
    from ..pose import pose_error
    from ..robot import load_panda

    robot = robot or load_panda()
    q = as_array("q_final", q_final, (None, N_JOINTS))
    tg = as_array("targets", targets, (q.shape[0], 7))
    return pose_error(robot.ee_pose(q, check_limits=False), tg)


def target_distance_profile(q, target, robot=None) -> tuple[np.ndarray, np.ndarray]:
    """Distance (m) and angle (rad) of the end effector to ``target (7,)`` at every step of ``q (T, 7)``
    (the log-distance plots, thesis A.1–A.4)."""
    from ..pose import pose_error
    from ..robot import load_panda

    robot = robot or load_panda()
    q = as_array("q", q, (None, N_JOINTS))
    tg = as_array("target", target, (7,))
    return pose_error(robot.ee_pose(q, check_limits=False), tg[None])


# ============================================================================ smoothness
def step_profiles(q, dt: float = DT) -> dict[str, np.ndarray]:
    """Per-step, per-joint velocity (T-1, 7), acceleration (T-2, 7), jerk (T-3, 7) of ``q (T, 7)``
    by forward differences at ``dt``, without rest padding (the thesis's per-phase plots)."""
    v, a, j = finite_differences(q, dt)
    return {"vel": v, "acc": a, "jerk": j}


def max_abs_profiles(q, dt: float = DT) -> dict[str, np.ndarray]:
    """Per-step maximum over the joints of |velocity|, |acceleration|, |jerk| (thesis fig. 4.6)."""
    return {k: np.abs(x).max(axis=1) for k, x in step_profiles(q, dt).items()}


def join_phases(q_phases) -> np.ndarray:
    """(P T, 7): the phases ``(P, T, 7)`` one after the other in time.

    A later phase's row 0 is one step after the previous phase's last row: the arm holds its last
    configuration for that step (the terminal hold) while the other robot moves on, as in the
    datasets, whose phases share that configuration but not the ghost's row. No row is dropped."""
    Q = as_array("q_phases", q_phases, (None, None, N_JOINTS))
    return Q.reshape(-1, N_JOINTS).copy()


def violation_entries(q, limits: JointLimits = PLANNING_LIMITS, dt: float = DT, *, rest_start: bool = True,
                      rest_end: bool = True, tol: float = 1e-6) -> list[tuple[str, int, int, int, float]]:
    """Every (step, joint) entry of ``q (T, 7)`` over the velocity, acceleration or jerk limits:
    ``(kind, first_row, last_row, joint, value)`` where rows ``first_row..last_row`` (of ``q``, clipped
    to its ends where the rest padding enters) are the rows the finite difference spans."""
    Q = as_array("q", q, (None, N_JOINTS))
    diffs = finite_differences(Q, dt, rest_start=rest_start, rest_end=rest_end)
    pad = 2 if rest_start else 0
    out = []
    for order, (kind, D, lim) in enumerate(zip(("vel", "acc", "jerk"), diffs, (limits.v_max, limits.a_max, limits.j_max)),
                                           start=1):
        for i, j in np.argwhere(np.abs(D) > lim * (1 + tol)):
            lo, hi = max(0, int(i) - pad), min(len(Q) - 1, int(i) + order - pad)
            out.append((kind, lo, hi, int(j), float(D[i, j])))
    return out


def count_violations(q, limits: JointLimits = PLANNING_LIMITS, dt: float = DT, *, rest_start: bool = True,
                     rest_end: bool = True, tol: float = 1e-6, boundaries=()) -> dict:
    """Limit violations of ``q (T, 7)``: (step, joint) entries over the velocity, acceleration,
    jerk limits (``vel``, ``acc``, ``jerk``), positions outside the limits (``position``), and
    the largest ratio to each limit (``max_ratio_*``, <= 1 within).

    ``boundaries``: the first row of each later phase (34 and 68 for an episode joined by
    :func:`join_phases`); entries whose difference spans that row and the one before it are also
    counted under ``boundary_vel`` / ``boundary_acc`` / ``boundary_jerk``."""
    Q = as_array("q", q, (None, N_JOINTS))
    rep = check_limits(Q, limits, dt, rest_start=rest_start, rest_end=rest_end, tol=tol)
    out_pos = int(np.sum((Q < limits.q_min - tol) | (Q > limits.q_max + tol)))
    out = {"vel": rep.violations_v, "acc": rep.violations_a, "jerk": rep.violations_j, "position": out_pos,
           "max_ratio_vel": float(rep.ratio_v.max()), "max_ratio_acc": float(rep.ratio_a.max()),
           "max_ratio_jerk": float(rep.ratio_j.max())}
    if len(boundaries):
        ent = violation_entries(Q, limits, dt, rest_start=rest_start, rest_end=rest_end, tol=tol)
        for kind in ("vel", "acc", "jerk"):
            out[f"boundary_{kind}"] = int(sum(1 for k, lo, hi, _, _ in ent if k == kind
                                              and any(lo < b <= hi for b in boundaries)))
    return out


# ============================================================================ collisions
@dataclass(frozen=True)
class PhaseCollision:
    """Collision check of one phase.

    Attributes:
        collides: any step below the margin (counts as one collision, however many steps).
        first_step: first colliding step, or -1.
        min_distance: (T,) m, the least signed distance per step (spheres: surface to surface;
            meshes: coal's distance, negative = penetration with convex geometry).
        colliding_steps: number of steps below the margin.
    """

    collides: bool
    first_step: int
    min_distance: np.ndarray
    colliding_steps: int


def sphere_phase_collision(panda_spheres, ghost_spheres, margin: float = 0.0) -> PhaseCollision:
    """Sphere-model check of one phase: ``panda_spheres (T, N, 4)`` against ``ghost_spheres (T, M, 4)``
    (or a static ``(M, 4)``), via :func:`hybrid_planner.collision.phase_collides`."""
    from ..collision import min_clearance, phase_collides

    A = as_array("panda_spheres", panda_spheres, (None, None, 4))
    collides, first = phase_collides(A, ghost_spheres, margin)
    d = np.atleast_1d(min_clearance(A, ghost_spheres))
    return PhaseCollision(bool(collides), -1 if first is None else int(first), d, int(np.sum(d < margin)))


def mesh_phase_collision(checker, q, ghost_q, margin: float = 0.0) -> PhaseCollision:
    """Exact-mesh check of one phase: the arm at ``q (T, 7)`` against the placed ghost Panda at its
    recorded joints ``ghost_q (T, 7)`` (``checker``: a :class:`~hybrid_planner.mesh_distance.MeshDistanceChecker`
    built with the episode's placement). Contact (distance <= 0) always collides."""
    Q = as_array("q", q, (None, N_JOINTS))
    G = as_array("ghost_q", ghost_q, Q.shape)
    d = checker.phase_min_distances(Q, G)
    hit = (d < margin) | (d <= 0.0)
    first = int(np.argmax(hit)) if np.any(hit) else -1
    return PhaseCollision(bool(np.any(hit)), first, d, int(hit.sum()))


# ============================================================================ per episode
@dataclass(eq=False)
class EpisodeMetrics:
    """Metrics of one executed episode.

    Attributes:
        episode_id: the episode's id.
        pos_err_m, ang_err_rad: (3,) final errors per phase.
        sphere: list of 3 :class:`PhaseCollision` (sphere model).
        mesh: list of 3 :class:`PhaseCollision` (exact meshes), or None when not checked.
        violations: limit-set key -> :func:`count_violations` dict (whole episode).
        plan_ms: wall time of every planner call, ms.
        certified: the planner's certificate per call (None where it made no claim).
        timings_ms: the planner's own timings per call (ms, e.g. ``diffusion_ms``, ``refine_ms``).
        statuses: the planner's status per call.
        errors: messages of planner calls that raised (see the executor).
        snaps: observation entries put on a position limit.
    """

    episode_id: int
    pos_err_m: np.ndarray
    ang_err_rad: np.ndarray
    sphere: list
    mesh: list | None
    violations: dict
    plan_ms: list = field(default_factory=list)
    certified: list = field(default_factory=list)
    timings_ms: list = field(default_factory=list)
    statuses: list = field(default_factory=list)
    errors: list = field(default_factory=list)
    snaps: int = 0

    @property
    def sphere_collisions(self) -> int:
        return int(sum(c.collides for c in self.sphere))

    @property
    def mesh_collisions(self) -> int | None:
        return None if self.mesh is None else int(sum(c.collides for c in self.mesh))

    @property
    def success(self) -> bool:
        """No phase collided (sphere model, the thesis's definition)."""
        return self.sphere_collisions == 0

    @property
    def success_mesh(self) -> bool | None:
        return None if self.mesh is None else self.mesh_collisions == 0

    def to_dict(self) -> dict:
        def pc(c):
            return {"collides": c.collides, "first_step": c.first_step, "colliding_steps": c.colliding_steps,
                    "min_distance_m": float(np.min(c.min_distance))}

        return {
            "episode_id": self.episode_id,
            "pos_err_cm": dict(zip(PHASE_KEYS, (100.0 * self.pos_err_m).tolist())),
            "ang_err_deg": dict(zip(PHASE_KEYS, np.degrees(self.ang_err_rad).tolist())),
            "sphere": dict(zip(PHASE_KEYS, [pc(c) for c in self.sphere])),
            "mesh": None if self.mesh is None else dict(zip(PHASE_KEYS, [pc(c) for c in self.mesh])),
            "success": self.success, "success_mesh": self.success_mesh,
            "violations": self.violations,
            "plan_ms": list(self.plan_ms),
            "certified": list(self.certified),
            "statuses": list(self.statuses),
            "errors": list(self.errors),
            "observation_snaps": self.snaps,
        }


def episode_metrics(record, *, config=None, robot=None, sphere_model=None, mesh_checker=None) -> EpisodeMetrics:
    """All metrics of an executed :class:`~hybrid_planner.evaluation.executor.EpisodeRecord`,
    from its measured joints. ``mesh_checker`` (built for the episode's placement) enables the
    exact-mesh check. Spheres: ``sphere_model``, else the episode's, else the shipped model."""
    from ..robot import load_panda
    from ..spheres import load_sphere_model, sphere_positions
    from .config import EvalConfig

    cfg = config or EvalConfig()
    robot = robot or load_panda()
    ep = record.episode
    sphere_model = sphere_model or ep.sphere_model or load_sphere_model("panda")
    Q = record.q  # (3, T, 7)
    if Q.shape[0] != 3:
        raise ShapeError("record", f"expected 3 phases, got {Q.shape[0]}")
    pos, ang = final_pose_errors(Q[:, -1], ep.targets, robot)
    sph, mesh = [], [] if mesh_checker is not None else None
    for ph in range(3):
        own = sphere_positions(robot, sphere_model, Q[ph], check_limits=False)
        sph.append(sphere_phase_collision(own, ep.ghost_spheres[ph], cfg.collision_margin))
        if mesh_checker is not None:
            mesh.append(mesh_phase_collision(mesh_checker, Q[ph], ep.ghost_q[ph], cfg.collision_margin))
    joined = join_phases(Q)
    T = Q.shape[1]
    bounds = (T, 2 * T)
    viol = {k: count_violations(joined, lim, cfg.dt, boundaries=bounds) for k, lim in LIMIT_SETS.items()}
    calls = [c for p in record.phases for c in p.plans]
    return EpisodeMetrics(ep.episode_id, pos, ang, sph, mesh, viol, [c.wall_ms for c in calls],
                          [c.certified for c in calls], [dict(c.timings_ms) for c in calls], [c.status for c in calls],
                          [c.error for c in calls if c.error], int(sum(c.snapped for c in calls)))


# ============================================================================ aggregate
def _phase_stats(values: np.ndarray, scale: float) -> dict:
    """{pick, place, retract, avg} of the per-phase means of ``values (E, 3)`` times ``scale``."""
    m = scale * np.mean(values, axis=0)
    return {**dict(zip(PHASE_KEYS, [float(v) for v in m])), "avg": float(np.mean(m))}


def summarize(metrics: list[EpisodeMetrics]) -> dict:
    """One comparison-table row from the episodes' metrics.

    Keys: ``episodes``; ``success_rate`` (fraction of episodes with no sphere collision — the
    thesis's table 4.2), ``success_rate_mesh``, ``success_rate_both``; ``collisions_sphere`` and
    ``collisions_mesh`` (colliding phases, at most one per phase), ``collisions_sphere_by_phase`` /
    ``collisions_mesh_by_phase``; ``pos_err_cm`` and ``ang_err_deg`` (means per phase and their
    average, table 4.1), ``pos_err_cm_median``, ``pos_err_cm_max``; ``limit_violations`` (vel, acc, jerk
    entries over cuRobo's limits, summed over episodes), ``limit_violations_datasheet``,
    ``limit_violations_at_phase_boundaries`` (those of ``limit_violations`` whose finite difference spans a
    phase handover), ``episodes_with_jerk_violation``, ``max_ratio`` (largest |x| / limit over episodes, cuRobo);
    ``plan_ms`` (``median``, ``p95``, ``mean``, ``calls``); ``plan_ms_parts`` (median and p95 of each of the
    planner's own timings, e.g. ``diffusion_ms``, ``refine_ms``); ``certified_fraction`` (share of plans the
    planner certified, None when it made no claims); ``plan_statuses`` (calls per planner status);
    ``planner_errors`` (calls that raised a library error); ``observation_snaps``.
    """
    if not metrics:
        raise ShapeError("metrics", "need at least one episode")
    E = len(metrics)
    pos = np.stack([m.pos_err_m for m in metrics])
    ang = np.stack([m.ang_err_rad for m in metrics])
    sph = np.array([[c.collides for c in m.sphere] for m in metrics])
    has_mesh = all(m.mesh is not None for m in metrics)
    mesh = np.array([[c.collides for c in m.mesh] for m in metrics]) if has_mesh else None
    plan = np.array([v for m in metrics for v in m.plan_ms]) if any(m.plan_ms for m in metrics) else np.zeros(0)
    certs = [c for m in metrics for c in m.certified if c is not None]
    parts: dict = {}
    for m in metrics:
        for d in m.timings_ms:
            for k, v in d.items():
                parts.setdefault(k, []).append(v)
    statuses: dict = {}
    for m in metrics:
        for st in m.statuses:
            if st:
                statuses[st] = statuses.get(st, 0) + 1

    def viol(key):
        return {k: int(sum(m.violations[key][k] for m in metrics)) for k in ("vel", "acc", "jerk", "position")}

    row = {
        "episodes": E,
        "success_rate": float(np.mean(~sph.any(axis=1))),
        "success_rate_mesh": None if mesh is None else float(np.mean(~mesh.any(axis=1))),
        "success_rate_both": None if mesh is None else float(np.mean(~(sph.any(axis=1) | mesh.any(axis=1)))),
        "collisions_sphere": int(sph.sum()),
        "collisions_mesh": None if mesh is None else int(mesh.sum()),
        "collisions_sphere_by_phase": dict(zip(PHASE_KEYS, sph.sum(axis=0).astype(int).tolist())),
        "collisions_mesh_by_phase": None if mesh is None else dict(zip(PHASE_KEYS, mesh.sum(axis=0).astype(int).tolist())),
        "pos_err_cm": _phase_stats(pos, 100.0),
        "ang_err_deg": _phase_stats(ang, 180.0 / np.pi),
        "pos_err_cm_median": float(100.0 * np.median(pos)),
        "pos_err_cm_max": float(100.0 * np.max(pos)),
        "limit_violations": {k: v for k, v in viol("curobo").items() if k != "position"},
        "limit_violations_datasheet": {k: v for k, v in viol("datasheet").items() if k != "position"},
        "limit_violations_at_phase_boundaries": {
            k: int(sum(m.violations["curobo"].get(f"boundary_{k}", 0) for m in metrics)) for k in ("vel", "acc", "jerk")},
        "position_limit_violations": viol("datasheet")["position"],
        "episodes_with_jerk_violation": int(sum(m.violations["curobo"]["jerk"] > 0 for m in metrics)),
        "max_ratio": {k: float(max(m.violations["curobo"][f"max_ratio_{k}"] for m in metrics))
                      for k in ("vel", "acc", "jerk")},
        "plan_ms": {"median": float(np.median(plan)) if plan.size else None,
                    "p95": float(np.percentile(plan, 95)) if plan.size else None,
                    "mean": float(np.mean(plan)) if plan.size else None, "calls": int(plan.size)},
        "plan_ms_parts": {k: {"median": float(np.median(v)), "p95": float(np.percentile(v, 95))}
                          for k, v in sorted(parts.items())},
        "certified_fraction": float(np.mean(certs)) if certs else None,
        "plan_statuses": dict(sorted(statuses.items())),
        "planner_errors": int(sum(len(m.errors) for m in metrics)),
        "observation_snaps": int(sum(m.snaps for m in metrics)),
    }
    return row

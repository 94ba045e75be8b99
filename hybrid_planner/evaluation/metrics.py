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
  collision per phase. The same on the exact link meshes (coal, :class:`~hybrid_planner.robot.mesh_distance.MeshDistanceChecker`)
  between the arm and the placed ghost Panda. An episode succeeds when no phase collided.
* **Substep collisions** (issue 13): the same two checks at every physics substep (5 ms) instead
  of every trajectory step (0.1 s). The arm's joints are the ones PyBullet measured after each
  substep (:attr:`~hybrid_planner.evaluation.executor.PhaseRecord.q_sub`); the ghost between two of
  its recorded rows is interpolated linearly in joint space (:func:`ghost_substeps`) — the
  simulation teleports it once per step, a real second arm moves continuously, and linear
  interpolation of its recorded joints is the assumption made about that motion. Spheres are
  checked at every substep (:func:`sphere_substep_collision`). The exact-mesh check
  (:func:`mesh_substep_collision`) runs coal only where a proven lower bound on the distance does
  not already clear the margin: any point of a link moves by at most ``sum_j |Δq_j| R_j`` between
  two configurations, ``R_j`` a bound on the point's distance to joint ``j``'s axis
  (:func:`link_reach`, from the URDF's mesh vertices and joint placements), so the distance at a
  substep is at least a checked neighbour's distance minus both robots' bounds on the motion
  between them (:func:`mesh_distance_lower_bound`). The per-step counts stay as they were; the
  substep counts are reported beside them.
* **Planning time** per call: wall time of ``plan()``, median and 95th percentile.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validate import as_array
from ..errors import InputError, ShapeError
from ..robot.limits import DATASHEET_LIMITS, DT, N_JOINTS, PLANNING_LIMITS, JointLimits
from ..smoothness import check_limits, finite_differences

if TYPE_CHECKING:
    from ..robot.mesh_distance import MeshDistanceChecker
    from ..robot.model import RobotModel
    from ..robot.spheres import SphereModel
    from .config import EvalConfig
    from .executor import EpisodeRecord

__all__ = [
    "final_pose_errors", "target_distance_profile", "step_profiles", "max_abs_profiles", "count_violations",
    "join_phases", "violation_entries", "PhaseCollision", "sphere_phase_collision", "mesh_phase_collision", "EpisodeMetrics",
    "episode_metrics", "summarize", "LIMIT_SETS", "PHASE_KEYS", "SubstepCollision", "LinkReach", "link_reach",
    "ghost_substeps", "sphere_substep_collision", "mesh_distance_lower_bound", "mesh_substep_collision",
    "FALLBACK_STOP_STATUS", "DISTANCE_TOL_M", "SUBSTEP_SUMMARY_KEYS", "upgrade_summary",
]

#: The planner's status for a verified stopping trajectory returned when no safe plan was found.
FALLBACK_STOP_STATUS = "fallback_stop"
#: m, slack subtracted from the substep distance lower bound for coal's distance tolerance.
DISTANCE_TOL_M = 1e-6

#: Limit sets the smoothness is reported against, by report key.
LIMIT_SETS: dict[str, JointLimits] = {"curobo": PLANNING_LIMITS, "datasheet": DATASHEET_LIMITS}
PHASE_KEYS = ("pick", "place", "retract")


# ============================================================================ accuracy
def final_pose_errors(q_final: np.ndarray, targets: np.ndarray,
                      robot: RobotModel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and angle (rad) errors of the end effector against targets.

    Args:
        q_final: (P, 7) rad, the joints at the last step of each phase.
        targets: (P, 7) target poses (x, y, z, w, i, j, k).

    Returns:
        ``(pos_m (P,), ang_rad (P,))``.
    """
    from ..robot import load_panda
    from ..robot.pose import pose_error

    robot = robot or load_panda()
    q = as_array("q_final", q_final, (None, N_JOINTS))
    tg = as_array("targets", targets, (q.shape[0], 7))
    return pose_error(robot.ee_pose(q, check_limits=False), tg)


def target_distance_profile(q: np.ndarray, target: np.ndarray,
                            robot: RobotModel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Distance (m) and angle (rad) of the end effector to ``target (7,)`` at every step of ``q (T, 7)``
    (the log-distance plots, thesis A.1–A.4)."""
    from ..robot import load_panda
    from ..robot.pose import pose_error

    robot = robot or load_panda()
    q = as_array("q", q, (None, N_JOINTS))
    tg = as_array("target", target, (7,))
    return pose_error(robot.ee_pose(q, check_limits=False), tg[None])


# ============================================================================ smoothness
def step_profiles(q: np.ndarray, dt: float = DT) -> dict[str, np.ndarray]:
    """Per-step, per-joint velocity (T-1, 7), acceleration (T-2, 7), jerk (T-3, 7) of ``q (T, 7)``
    by forward differences at ``dt``, without rest padding (the thesis's per-phase plots)."""
    v, a, j = finite_differences(q, dt)
    return {"vel": v, "acc": a, "jerk": j}


def max_abs_profiles(q: np.ndarray, dt: float = DT) -> dict[str, np.ndarray]:
    """Per-step maximum over the joints of |velocity|, |acceleration|, |jerk| (thesis fig. 4.6)."""
    return {k: np.abs(x).max(axis=1) for k, x in step_profiles(q, dt).items()}


def join_phases(q_phases: np.ndarray) -> np.ndarray:
    """(P T, 7): the phases ``(P, T, 7)`` one after the other in time.

    A later phase's row 0 is one step after the previous phase's last row: the arm holds its last
    configuration for that step (the terminal hold) while the other robot moves on, as in the
    datasets, whose phases share that configuration but not the ghost's row. No row is dropped."""
    Q = as_array("q_phases", q_phases, (None, None, N_JOINTS))
    return Q.reshape(-1, N_JOINTS).copy()


def violation_entries(q: np.ndarray, limits: JointLimits = PLANNING_LIMITS, dt: float = DT, *, rest_start: bool = True,
                      rest_end: bool = True, tol: float = 1e-6) -> list[tuple[str, int, int, int, float]]:
    """Every (step, joint) entry of ``q (T, 7)`` over the velocity, acceleration or jerk limits:
    ``(kind, first_row, last_row, joint, value)`` where rows ``first_row..last_row`` (of ``q``, clipped
    to its ends where the rest padding enters) are the rows the finite difference spans."""
    Q = as_array("q", q, (None, N_JOINTS))
    diffs = finite_differences(Q, dt, rest_start=rest_start, rest_end=rest_end)
    pad = 2 if rest_start else 0
    out: list[tuple[str, int, int, int, float]] = []
    for order, (kind, D, lim) in enumerate(zip(("vel", "acc", "jerk"), diffs, (limits.v_max, limits.a_max, limits.j_max)),
                                           start=1):
        for i, j in np.argwhere(np.abs(D) > lim * (1 + tol)):
            lo, hi = max(0, int(i) - pad), min(len(Q) - 1, int(i) + order - pad)
            out.append((kind, lo, hi, int(j), float(D[i, j])))
    return out


def count_violations(q: np.ndarray, limits: JointLimits = PLANNING_LIMITS, dt: float = DT, *, rest_start: bool = True,
                     rest_end: bool = True, tol: float = 1e-6, boundaries: Sequence[int] = ()) -> dict:
    """Limit violations of ``q (T, 7)``: (step, joint) entries over the velocity, acceleration,
    jerk limits (``vel``, ``acc``, ``jerk``), positions outside the limits (``position``), and
    the largest ratio to each limit (``max_ratio_*``, <= 1 within).

    ``boundaries``: the first row of each later phase (34 and 68 for an episode joined by
    :func:`join_phases`); entries whose difference spans that row and the one before it are also
    counted under ``boundary_vel`` / ``boundary_acc`` / ``boundary_jerk``."""
    Q = as_array("q", q, (None, N_JOINTS))
    rep = check_limits(Q, limits, dt, rest_start=rest_start, rest_end=rest_end, tol=tol)
    out_pos = int(np.sum((Q < limits.q_min - tol) | (Q > limits.q_max + tol)))
    out: dict[str, Any] = {
        "vel": rep.violations_v, "acc": rep.violations_a, "jerk": rep.violations_j, "position": out_pos,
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


def sphere_phase_collision(panda_spheres: np.ndarray, ghost_spheres: np.ndarray, margin: float = 0.0) -> PhaseCollision:
    """Sphere-model check of one phase: ``panda_spheres (T, N, 4)`` against ``ghost_spheres (T, M, 4)``
    (or a static ``(M, 4)``), via :func:`hybrid_planner.robot.collision.phase_collides`."""
    from ..robot.collision import min_clearance, phase_collides

    A = as_array("panda_spheres", panda_spheres, (None, None, 4))
    collides, first = phase_collides(A, ghost_spheres, margin)
    d = np.atleast_1d(min_clearance(A, ghost_spheres))
    return PhaseCollision(bool(collides), -1 if first is None else int(first), d, int(np.sum(d < margin)))


def mesh_phase_collision(checker: MeshDistanceChecker, q: np.ndarray, ghost_q: np.ndarray,
                         margin: float = 0.0) -> PhaseCollision:
    """Exact-mesh check of one phase: the arm at ``q (T, 7)`` against the placed ghost Panda at its
    recorded joints ``ghost_q (T, 7)`` (``checker``: a :class:`~hybrid_planner.robot.mesh_distance.MeshDistanceChecker`
    built with the episode's placement). Contact (distance <= 0) always collides."""
    Q = as_array("q", q, (None, N_JOINTS))
    G = as_array("ghost_q", ghost_q, Q.shape)
    d = checker.phase_min_distances(Q, G)
    hit = (d < margin) | (d <= 0.0)
    first = int(np.argmax(hit)) if np.any(hit) else -1
    return PhaseCollision(bool(np.any(hit)), first, d, int(hit.sum()))


# ============================================================================ substep collisions
@dataclass(frozen=True)
class SubstepCollision(PhaseCollision):
    """Collision check of one phase at every physics substep (see the module docstring).

    Row ``r``'s step is the motion that ended at row ``r`` (from row ``r - 1``; row 0 of a later
    phase: the handover step from the previous phase's last row); its substeps ``k = 1..S`` lie at
    phase time ``r - 1 + k / S`` steps (substep ``S`` is row ``r`` itself). Row 0 of the first phase
    has no step: only the row itself is checked.

    Attributes (besides :class:`PhaseCollision`'s, which count rows whose step holds a colliding
    substep; ``min_distance (T,)`` is the least distance over each row's substeps):
        first_time: phase time (steps) of the first colliding substep, NaN if none.
        colliding_substeps: substeps below the margin.
        points: substeps in the phase.
        exact_checks: distances computed exactly (spheres: all; meshes: coal queries, the rest
            certified clear by :func:`mesh_distance_lower_bound`; endpoint rows reused from the
            per-step check are not counted).
    """

    first_time: float = float("nan")
    colliding_substeps: int = 0
    points: int = 0
    exact_checks: int = 0


def ghost_substeps(ghost_q: np.ndarray, ghost_q_start: np.ndarray, substeps: int) -> np.ndarray:
    """The ghost at every substep, linear in joint space between its recorded rows.

    Args:
        ghost_q: (T, 7) rad, its recorded joints at the rows of a phase.
        ghost_q_start: (7,) rad, where it stood one row before row 0 (the previous phase's last row;
            for the first phase ``ghost_q[0]``: no step).
        substeps: S, physics steps per row.

    Returns:
        (T, S, 7) rad: row ``r``, substep ``k`` (1-based) is ``g_{r-1} + (k / S)(g_r - g_{r-1})``.
    """
    from .._validate import check_positive_int

    G = as_array("ghost_q", ghost_q, (None, N_JOINTS))
    g0 = as_array("ghost_q_start", ghost_q_start, (N_JOINTS,))
    S = check_positive_int("substeps", substeps)
    prev = np.concatenate([g0[None], G[:-1]])
    f = np.arange(1, S + 1, dtype=float) / S
    out = prev[:, None] + f[None, :, None] * (G - prev)[:, None]
    out[:, -1] = G  # exactly the recorded row at the row itself
    return out


def _substep_mask(T: int, S: int, start_step: bool) -> np.ndarray:
    """(T, S) bool: the substeps that exist (row 0 without a step: only its last entry, the row)."""
    m = np.ones((T, S), dtype=bool)
    if not start_step:
        m[0, :-1] = False
    return m


def _substep_result(d: np.ndarray, valid: np.ndarray, margin: float, exact: int, contact: bool) -> SubstepCollision:
    """Summarise per-substep distances ``d (T, S)`` (NaN: not computed, certified clear)."""
    T, S = d.shape
    with np.errstate(invalid="ignore"):
        hit = valid & ~np.isnan(d) & ((d < margin) | (contact & (d <= 0.0)))
    dm = np.where(valid, d, np.nan)
    row_min = np.array([np.nanmin(r) if np.any(~np.isnan(r)) else np.nan for r in dm])
    rows = hit.any(axis=1)
    if hit.any():
        r, k = divmod(int(np.argmax(hit.reshape(-1))), S)
        first, t_first = r, r - 1 + (k + 1) / S
    else:
        first, t_first = -1, float("nan")
    return SubstepCollision(bool(hit.any()), int(first), row_min, int(rows.sum()), float(t_first),
                            int(hit.sum()), int(valid.sum()), int(exact))


def sphere_substep_collision(panda_spheres: np.ndarray, ghost_spheres: np.ndarray, margin: float = 0.0, *,
                             start_step: bool = True) -> SubstepCollision:
    """Sphere-model check of one phase at every substep.

    Args:
        panda_spheres: (T, S, N, 4) m, the arm's world spheres at each substep.
        ghost_spheres: (T, S, M, 4) m, the ghost's placed world spheres at each substep.
        margin: m; a substep collides when a signed distance is below it (as :func:`sphere_phase_collision`).
        start_step: row 0 holds a step (a later phase's handover); False: only row 0 itself counts.
    """
    from ..robot.collision import min_clearance

    A = as_array("panda_spheres", panda_spheres, (None, None, None, 4))
    B = as_array("ghost_spheres", ghost_spheres, A.shape[:2] + (None, 4))
    T, S = A.shape[:2]
    a, b = A.reshape((T * S,) + A.shape[2:]), B.reshape((T * S,) + B.shape[2:])
    # screen with the Gram form (a batched matrix product; ~1e-7 m near contact), then compute the
    # substeps near the margin with the library's clearance, so that they match the per-step check exactly
    ca, cb = a[..., :3], b[..., :3]
    g = (np.einsum("tni,tni->tn", ca, ca)[:, :, None] + np.einsum("tmi,tmi->tm", cb, cb)[:, None, :]
         - 2.0 * ca @ cb.transpose(0, 2, 1))
    d = (np.sqrt(np.maximum(g, 0.0)) - a[..., 3][:, :, None] - b[..., 3][:, None, :]).min(axis=(1, 2))
    near = np.flatnonzero(d < margin + 1e-5)
    if near.size:
        d[near] = np.atleast_1d(min_clearance(a[near], b[near]))
    d = d.reshape(T, S)
    valid = _substep_mask(T, S, start_step)
    return _substep_result(d, valid, margin, int(valid.sum()), contact=False)


@dataclass(frozen=True, eq=False)
class LinkReach:
    """A proven bound on how far any point of a robot's links moves for a change of its joints.

    For the serial chain, a point ``p`` of link ``L`` moving along the straight joint-space path
    from ``q`` to ``q + Δq`` has velocity ``sum_j Δq_j a_j x (p - o_j)`` (``a_j`` the unit axis of
    revolute joint ``j`` through ``o_j``), of norm at most ``sum_j |Δq_j| dist(p, axis_j)``. So
    ``|p(q + Δq) - p(q)| <= sum_j |Δq_j| R[L, j]`` for every ``R[L, j]`` that bounds that distance
    over all configurations: :func:`link_reach` uses, for ``j`` the link's own joint, the largest
    distance of its mesh vertices to the axis, and for an earlier joint the distance of the next
    joint's origin to ``j``'s axis (fixed in joint ``j``'s frame) plus the lengths of the joint
    placements on the way plus the vertices' largest distance from the link's joint origin (the
    triangle inequality). A convex hull's points are convex combinations of the vertices, so the
    same bound holds for ``geometry="convex"``. An isometric placement (``mirror_x``,
    ``rotate_180``) moves nothing closer or further, so the ghost's bound is the same.

    Attributes:
        names: link names (the checker's order).
        radius: (L, 7) m, ``R[L, j]`` (0 where joint ``j`` does not move link ``L``).
    """

    names: tuple[str, ...]
    radius: np.ndarray

    def displacement(self, dq: np.ndarray) -> np.ndarray:
        """``(...,)`` m: the largest displacement of any link point for joint changes ``dq (..., 7)`` rad."""
        D = np.abs(np.asarray(dq, dtype=float))
        if D.shape[-1:] != (N_JOINTS,):
            raise ShapeError("dq", f"expected shape (..., {N_JOINTS}) rad, got {D.shape}")
        return (D @ self.radius.T).max(axis=-1)


def _joint_axis(joint_model) -> np.ndarray:
    """The unit axis (3,) of a revolute Pinocchio joint in its own frame."""
    short = joint_model.shortname()
    fixed = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}
    if short in fixed:
        return np.array(fixed[short])
    axis = getattr(joint_model, "axis", None)
    if short.startswith("JointModelRevoluteUnaligned") and axis is not None:
        a = np.asarray(axis, dtype=float)
        return a / np.linalg.norm(a)
    raise InputError("robot", f"link_reach needs revolute joints with one axis, got {short}")


def link_reach(robot: RobotModel | None = None, links: Sequence[str] | None = None) -> LinkReach:
    """The :class:`LinkReach` of ``robot``'s collision meshes (default: the Panda, every link with
    collision geometry, in :func:`hybrid_planner.robot.meshes.link_collision_meshes` order)."""
    from ..robot import load_panda
    from ..robot.meshes import link_collision_meshes

    robot = robot or load_panda()
    model = robot.model
    meshes = link_collision_meshes(robot)
    names = tuple(meshes) if links is None else tuple(links)
    if model.nq != N_JOINTS:
        raise InputError("robot", f"expected {N_JOINTS} joints, got {model.nq}")
    R = np.zeros((len(names), N_JOINTS))
    for li, name in enumerate(names):
        if name not in meshes:
            raise InputError("links", f"link {name!r} has no collision geometry; links: {', '.join(meshes)}")
        frame = model.frames[model.getFrameId(name)]
        k = int(frame.parentJoint)
        V = np.asarray(meshes[name].vertices, dtype=float) @ frame.placement.rotation.T + frame.placement.translation
        r_k = float(np.max(np.linalg.norm(V, axis=1)))  # from joint k's origin, joint k's frame
        # the chain from the link's joint down to the base: k, parent(k), ...
        chain: list[int] = []
        j = k
        while j > 0:
            chain.append(j)
            j = int(model.parents[j])
        for pos, j in enumerate(chain):
            if model.joints[j].nv != 1:
                raise InputError("robot", f"joint {model.names[j]} has {model.joints[j].nv} degrees of freedom")
            a = _joint_axis(model.joints[j])
            iq = int(model.joints[j].idx_q)
            if j == k:
                perp = V - np.outer(V @ a, a)
                R[li, iq] = float(np.max(np.linalg.norm(perp, axis=1)))
                continue
            below = chain[:pos]  # joints between j (exclusive) and the link, link side first
            child = below[-1]  # the child of j on the way to the link
            t = np.asarray(model.jointPlacements[child].translation, dtype=float)
            rest = sum(float(np.linalg.norm(model.jointPlacements[i].translation)) for i in below[:-1])
            R[li, iq] = float(np.linalg.norm(t - (t @ a) * a)) + rest + r_k
    return LinkReach(names, R)


def mesh_distance_lower_bound(d_known: np.ndarray, qa_known: np.ndarray, qb_known: np.ndarray, qa: np.ndarray,
                              qb: np.ndarray, reach_a: LinkReach, reach_b: LinkReach,
                              tol: float = DISTANCE_TOL_M) -> np.ndarray:
    """A proven lower bound on the least mesh distance at configurations where it was not computed.

    ``d(qa, qb) >= d_k - D_a(qa - qa_k) - D_b(qb - qb_k) - tol`` for every known point ``k``
    (``D`` = :meth:`LinkReach.displacement`: no point of either robot moved further), maximised over ``k``.

    Args:
        d_known: (K,) m, exact distances at ``qa_known (K, 7)``, ``qb_known (K, 7)`` rad.
        qa, qb: (P, 7) rad, the arm's and the (recorded, unplaced) ghost's joints to bound.
        reach_a, reach_b: the arm's and the ghost's :class:`LinkReach`.
        tol: m, slack for the distance solver's tolerance.

    Returns:
        (P,) m. Valid where positive (a positive bound certifies separation by that much).
    """
    dk = as_array("d_known", d_known, (None,))
    QA = as_array("qa_known", qa_known, (dk.shape[0], N_JOINTS))
    QB = as_array("qb_known", qb_known, (dk.shape[0], N_JOINTS))
    A = as_array("qa", qa, (None, N_JOINTS))
    B = as_array("qb", qb, (A.shape[0], N_JOINTS))
    move = reach_a.displacement(A[:, None] - QA[None]) + reach_b.displacement(B[:, None] - QB[None])  # (P, K)
    return (dk[None] - move).max(axis=1) - tol


def mesh_substep_collision(checker: MeshDistanceChecker, q_sub: np.ndarray, ghost_sub: np.ndarray,
                           q_start: np.ndarray, ghost_start: np.ndarray, margin: float = 0.0, *,
                           d_rows: np.ndarray | None = None, d_start: float | None = None, start_step: bool = True,
                           reach: tuple[LinkReach, LinkReach] | None = None,
                           exhaustive: bool = False) -> SubstepCollision:
    """Exact-mesh check of one phase at every substep, coal run only where the bound does not clear.

    For each row's step the distances at its two ends are known (the per-step check); a substep
    whose :func:`mesh_distance_lower_bound` from the distances known so far in the step exceeds
    ``max(margin, 0)`` cannot collide and is not computed; otherwise the substep with the least
    bound is computed exactly and the bounds are updated, until every substep is computed or cleared.
    Every colliding substep is therefore found and computed exactly.

    Args:
        checker: a :class:`~hybrid_planner.robot.mesh_distance.MeshDistanceChecker` with the episode's placement.
        q_sub: (T, S, 7) rad, the arm's measured joints at every substep (``q_sub[r, -1]`` = row ``r``).
        ghost_sub: (T, S, 7) rad, the ghost's recorded joints at every substep (:func:`ghost_substeps`).
        q_start, ghost_start: (7,) rad, both robots one row before row 0 (the start of row 0's step).
        margin: m; a substep collides when its distance is below it, or at contact (<= 0).
        d_rows: (T,) m, the per-step check's distances at the rows (computed if None).
        d_start: m, the distance at ``(q_start, ghost_start)`` (computed if None and needed).
        start_step: row 0 holds a step; False (the first phase): only row 0 itself.
        reach: ``(reach_arm, reach_ghost)`` :class:`LinkReach` (default :func:`link_reach` of the checker's robots).
        exhaustive: compute every substep exactly (the brute-force reference).
    """
    QS = as_array("q_sub", q_sub, (None, None, N_JOINTS))
    GS = as_array("ghost_sub", ghost_sub, QS.shape)
    qa0 = as_array("q_start", q_start, (N_JOINTS,))
    qb0 = as_array("ghost_start", ghost_start, (N_JOINTS,))
    T, S = QS.shape[:2]
    thr = max(float(margin), 0.0)
    valid = _substep_mask(T, S, start_step)
    if exhaustive:
        d = checker.phase_min_distances(QS.reshape(-1, N_JOINTS), GS.reshape(-1, N_JOINTS)).reshape(T, S)
        d[~valid] = np.nan
        return _substep_result(d, valid, margin, int(valid.sum()), contact=True)
    if reach is None:
        reach = (link_reach(checker.robot, checker.links_a.names), link_reach(checker.second, checker.links_b.names))
    ra, rb = reach
    d = np.full((T, S), np.nan)
    d[:, -1] = (checker.phase_min_distances(QS[:, -1], GS[:, -1]) if d_rows is None
                else as_array("d_rows", d_rows, (T,)))
    exact = 0
    # each step's start: the previous row (row 0: the given start)
    qa_prev = np.concatenate([qa0[None], QS[:-1, -1]])
    qb_prev = np.concatenate([qb0[None], GS[:-1, -1]])
    d0 = np.nan  # the distance at row 0's step's start (none without a step)
    if start_step:
        if d_start is None:
            d_start = float(checker.phase_min_distances(qa0[None], qb0[None])[0])
            exact += 1
        d0 = float(d_start)
    d_prev = np.concatenate([[d0], d[:-1, -1]])
    # first pass, vectorised: bounds from the two ends of every step
    mv = lambda qa, qb, ka, kb: ra.displacement(qa - ka) + rb.displacement(qb - kb)  # noqa: E731
    lb_end = d[:, -1:] - mv(QS, GS, QS[:, -1:], GS[:, -1:])
    with np.errstate(invalid="ignore"):
        lb_start = np.where(np.isnan(d_prev)[:, None], -np.inf,
                            d_prev[:, None] - mv(QS, GS, qa_prev[:, None], qb_prev[:, None]))
    lb = np.maximum(lb_end, lb_start) - DISTANCE_TOL_M
    open_ = valid & np.isnan(d) & (lb <= thr)
    for r in np.flatnonzero(open_.any(axis=1)):
        ka, kb, kd = [QS[r, -1]], [GS[r, -1]], [d[r, -1]]
        if not np.isnan(d_prev[r]):
            ka.append(qa_prev[r])
            kb.append(qb_prev[r])
            kd.append(d_prev[r])
        todo = np.flatnonzero(valid[r] & np.isnan(d[r]))
        while todo.size:
            b = mesh_distance_lower_bound(np.array(kd), np.array(ka), np.array(kb), QS[r, todo], GS[r, todo], ra, rb)
            keep = b <= thr
            if not keep.any():
                break
            todo, b = todo[keep], b[keep]
            i = int(np.argmin(b))
            k = int(todo[i])
            d[r, k] = float(checker.phase_min_distances(QS[r, k][None], GS[r, k][None])[0])
            exact += 1
            ka.append(QS[r, k])
            kb.append(GS[r, k])
            kd.append(d[r, k])
            todo = np.delete(todo, i)
    return _substep_result(d, valid, margin, exact, contact=True)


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
        sphere_sub, mesh_sub: list of 3 :class:`SubstepCollision` (the checks at every physics
            substep), or None when not checked (mesh off, no substep record, or an old run).
        substep_seconds: wall time of the substep checks (spheres, meshes), s.
    """

    episode_id: int
    pos_err_m: np.ndarray
    ang_err_rad: np.ndarray
    sphere: list[PhaseCollision]
    mesh: list[PhaseCollision] | None
    violations: dict
    plan_ms: list = field(default_factory=list)
    certified: list = field(default_factory=list)
    timings_ms: list = field(default_factory=list)
    statuses: list = field(default_factory=list)
    errors: list = field(default_factory=list)
    snaps: int = 0
    sphere_sub: list[SubstepCollision] | None = None
    mesh_sub: list[SubstepCollision] | None = None
    substep_seconds: dict = field(default_factory=dict)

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

    @property
    def sphere_substep_collisions(self) -> int | None:
        """Phases with a colliding substep (spheres), or None when not checked."""
        return None if self.sphere_sub is None else int(sum(c.collides for c in self.sphere_sub))

    @property
    def mesh_substep_collisions(self) -> int | None:
        return None if self.mesh_sub is None else int(sum(c.collides for c in self.mesh_sub))

    @property
    def success_substep(self) -> bool | None:
        """No phase collided at any substep (spheres), or None when not checked."""
        return None if self.sphere_sub is None else self.sphere_substep_collisions == 0

    @property
    def success_mesh_substep(self) -> bool | None:
        return None if self.mesh_sub is None else self.mesh_substep_collisions == 0

    def to_dict(self) -> dict:
        def pc(c: PhaseCollision) -> dict:
            return {"collides": c.collides, "first_step": c.first_step, "colliding_steps": c.colliding_steps,
                    "min_distance_m": float(np.nanmin(c.min_distance))}

        def sc(c: SubstepCollision) -> dict:
            return {**pc(c), "first_time_steps": None if np.isnan(c.first_time) else float(c.first_time),
                    "colliding_substeps": c.colliding_substeps, "points": c.points, "exact_checks": c.exact_checks}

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
            "sphere_substep": None if self.sphere_sub is None else dict(zip(PHASE_KEYS, [sc(c) for c in self.sphere_sub])),
            "mesh_substep": None if self.mesh_sub is None else dict(zip(PHASE_KEYS, [sc(c) for c in self.mesh_sub])),
            "success_substep": self.success_substep, "success_mesh_substep": self.success_mesh_substep,
            "substep_seconds": dict(self.substep_seconds),
        }


def episode_metrics(record: EpisodeRecord, *, config: EvalConfig | None = None, robot: RobotModel | None = None,
                    sphere_model: SphereModel | None = None, mesh_checker: MeshDistanceChecker | None = None,
                    reach: tuple[LinkReach, LinkReach] | None = None) -> EpisodeMetrics:
    """All metrics of an executed :class:`~hybrid_planner.evaluation.executor.EpisodeRecord`,
    from its measured joints. ``mesh_checker`` (built for the episode's placement) enables the
    exact-mesh check. Spheres: ``sphere_model``, else the episode's, else the shipped model.
    With ``config.substep_check`` and a record carrying its substeps, both checks also run at every
    physics substep (``reach``: the ``(arm, ghost)`` :class:`LinkReach`, default :func:`link_reach`)."""
    import time

    from ..robot import load_panda
    from ..robot.sphere_kinematics import sphere_positions
    from ..robot.spheres import load_sphere_model
    from .config import EvalConfig

    cfg = config or EvalConfig()
    robot = robot or load_panda()
    ep = record.episode
    sphere_model = sphere_model or ep.sphere_model or load_sphere_model("panda")
    Q = record.q  # (3, T, 7)
    if Q.shape[0] != 3:
        raise ShapeError("record", f"expected 3 phases, got {Q.shape[0]}")
    pos, ang = final_pose_errors(Q[:, -1], ep.targets, robot)
    sph: list[PhaseCollision] = []
    mesh: list[PhaseCollision] = []  # stays empty without a checker (the metrics then say None)
    for ph in range(3):
        own = sphere_positions(robot, sphere_model, Q[ph], check_limits=False)
        sph.append(sphere_phase_collision(own, ep.ghost_spheres[ph], cfg.collision_margin))
        if mesh_checker is not None:
            mesh.append(mesh_phase_collision(mesh_checker, Q[ph], ep.ghost_q[ph], cfg.collision_margin))
    sph_sub: list[SubstepCollision] | None = None
    mesh_sub: list[SubstepCollision] | None = None
    seconds: dict = {}
    QS = getattr(record, "q_sub", None) if cfg.substep_check else None
    if QS is not None:
        from ..robot.mesh_distance import apply_placement_spheres

        S = QS.shape[2]
        t0 = time.perf_counter()
        sph_sub = []
        ghost_sub = [ghost_substeps(ep.ghost_q[ph], ep.ghost_q[ph - 1, -1] if ph else ep.ghost_q[0, 0], S)
                     for ph in range(3)]
        for ph in range(3):
            own = sphere_positions(robot, sphere_model, QS[ph].reshape(-1, N_JOINTS), check_limits=False)
            gs = sphere_positions(robot, sphere_model, ghost_sub[ph].reshape(-1, N_JOINTS), check_limits=False)
            gs = apply_placement_spheres(gs, ep.placement, ep.x_offset).reshape((Q.shape[1], S) + gs.shape[1:])
            gs[:, -1] = ep.ghost_spheres[ph]  # the rows themselves: exactly what the per-step check saw
            sph_sub.append(sphere_substep_collision(own.reshape(gs.shape[:2] + own.shape[1:]), gs,
                                                    cfg.collision_margin, start_step=ph > 0))
        seconds["spheres"] = time.perf_counter() - t0
        if mesh_checker is not None:
            t0 = time.perf_counter()
            if reach is None:
                reach = (link_reach(mesh_checker.robot, mesh_checker.links_a.names),
                         link_reach(mesh_checker.second, mesh_checker.links_b.names))
            mesh_sub = []
            for ph in range(3):
                mesh_sub.append(mesh_substep_collision(
                    mesh_checker, QS[ph], ghost_sub[ph], Q[ph - 1, -1] if ph else Q[0, 0],
                    ep.ghost_q[ph - 1, -1] if ph else ep.ghost_q[0, 0], cfg.collision_margin,
                    d_rows=mesh[ph].min_distance, d_start=float(mesh[ph - 1].min_distance[-1]) if ph else None,
                    start_step=ph > 0, reach=reach))
            seconds["meshes"] = time.perf_counter() - t0
    joined = join_phases(Q)
    T = Q.shape[1]
    bounds = (T, 2 * T)
    viol = {k: count_violations(joined, lim, cfg.dt, boundaries=bounds) for k, lim in LIMIT_SETS.items()}
    calls = [c for p in record.phases for c in p.plans]
    return EpisodeMetrics(ep.episode_id, pos, ang, sph, mesh if mesh_checker is not None else None, viol,
                          [c.wall_ms for c in calls], [c.certified for c in calls], [dict(c.timings_ms) for c in calls], [c.status for c in calls],
                          [c.error for c in calls if c.error], int(sum(c.snapped for c in calls)),
                          sph_sub, mesh_sub, seconds)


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
    ``plan_calls_fallback_stop`` and ``episodes_with_fallback_stop`` (calls with status
    :data:`FALLBACK_STOP_STATUS`: the planner found no safe plan and returned a verified stop);
    ``planner_errors`` (calls that raised a library error); ``observation_snaps``.

    Substep keys (None where an episode was not checked at its substeps, e.g. an old run):
    ``success_rate_substep`` (spheres), ``success_rate_mesh_substep``, ``success_rate_both_substep``,
    ``collisions_sphere_substep``, ``collisions_mesh_substep`` (colliding phases), their ``…_by_phase``,
    ``substep_checks`` (substeps in all, exact mesh queries, wall time of each check).
    ``collision_free`` gathers the success rates both ways with explicit names:
    ``{"per_step": {"spheres", "meshes", "both"}, "substep": {"spheres", "meshes", "both"}}``.
    """
    if not metrics:
        raise ShapeError("metrics", "need at least one episode")
    E = len(metrics)
    pos = np.stack([m.pos_err_m for m in metrics])
    ang = np.stack([m.ang_err_rad for m in metrics])
    sph = np.array([[c.collides for c in m.sphere] for m in metrics])
    meshes = [m.mesh for m in metrics if m.mesh is not None]
    mesh = np.array([[c.collides for c in ms] for ms in meshes]) if len(meshes) == E else None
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

    def rate(a):
        return None if a is None else float(np.mean(~a.any(axis=1)))

    def phases(attr):
        if not all(getattr(m, attr, None) is not None for m in metrics):
            return None
        return np.array([[c.collides for c in getattr(m, attr)] for m in metrics])

    sph_sub, mesh_sub = phases("sphere_sub"), phases("mesh_sub")
    both = None if mesh is None else sph | mesh
    both_sub = None if sph_sub is None or mesh_sub is None else sph_sub | mesh_sub
    fallback = [sum(st == FALLBACK_STOP_STATUS for st in m.statuses) for m in metrics]
    sub_checks = None
    if sph_sub is not None:  # every episode has sphere_sub (and mesh_sub, unless mesh_sub is None)
        sphere_subs = [m.sphere_sub for m in metrics if m.sphere_sub is not None]
        mesh_subs = [m.mesh_sub for m in metrics if m.mesh_sub is not None]
        sub_checks = {
            "points": int(sum(c.points for cs in sphere_subs for c in cs)),
            "mesh_exact": None if mesh_sub is None else int(sum(c.exact_checks for cs in mesh_subs for c in cs)),
            "spheres_s": float(sum(m.substep_seconds.get("spheres", 0.0) for m in metrics)),
            "meshes_s": None if mesh_sub is None else float(sum(m.substep_seconds.get("meshes", 0.0) for m in metrics)),
        }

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
        "plan_calls_fallback_stop": int(sum(fallback)),
        "episodes_with_fallback_stop": int(sum(f > 0 for f in fallback)),
        "planner_errors": int(sum(len(m.errors) for m in metrics)),
        "observation_snaps": int(sum(m.snaps for m in metrics)),
        "success_rate_substep": rate(sph_sub),
        "success_rate_mesh_substep": rate(mesh_sub),
        "success_rate_both_substep": rate(both_sub),
        "collisions_sphere_substep": None if sph_sub is None else int(sph_sub.sum()),
        "collisions_mesh_substep": None if mesh_sub is None else int(mesh_sub.sum()),
        "collisions_sphere_substep_by_phase": (None if sph_sub is None else
                                               dict(zip(PHASE_KEYS, sph_sub.sum(axis=0).astype(int).tolist()))),
        "collisions_mesh_substep_by_phase": (None if mesh_sub is None else
                                             dict(zip(PHASE_KEYS, mesh_sub.sum(axis=0).astype(int).tolist()))),
        "substep_checks": sub_checks,
        "collision_free": {"per_step": {"spheres": rate(sph), "meshes": rate(mesh), "both": rate(both)},
                           "substep": {"spheres": rate(sph_sub), "meshes": rate(mesh_sub), "both": rate(both_sub)}},
    }
    return row


#: Summary keys added after the first run files; :func:`upgrade_summary` sets them to None where missing.
SUBSTEP_SUMMARY_KEYS = ("success_rate_substep", "success_rate_mesh_substep", "success_rate_both_substep",
                        "collisions_sphere_substep", "collisions_mesh_substep", "collisions_sphere_substep_by_phase",
                        "collisions_mesh_substep_by_phase", "substep_checks", "plan_calls_fallback_stop",
                        "episodes_with_fallback_stop")


def upgrade_summary(row: dict) -> dict:
    """A summary row of an older run file with the keys added since: missing columns become None
    (``collision_free`` is rebuilt from the per-step rates it had, its substep half None)."""
    out = dict(row)
    if "plan_calls_fallback_stop" not in out and isinstance(out.get("plan_statuses"), dict):
        out["plan_calls_fallback_stop"] = int(out["plan_statuses"].get(FALLBACK_STOP_STATUS, 0))
    for k in SUBSTEP_SUMMARY_KEYS:
        out.setdefault(k, None)
    if "collision_free" not in out:
        sph, mesh, both = out.get("success_rate"), out.get("success_rate_mesh"), out.get("success_rate_both")
        out["collision_free"] = {"per_step": {"spheres": sph, "meshes": mesh, "both": both},
                                 "substep": {"spheres": out["success_rate_substep"],
                                             "meshes": out["success_rate_mesh_substep"],
                                             "both": out["success_rate_both_substep"]}}
    return out

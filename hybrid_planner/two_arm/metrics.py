"""Metrics of a two-arm episode, from the measured joints of both arms.

* **Arm-arm collisions** over the whole episode: the 61-sphere models of both arms (arm 1's placed by
  ``rotate_180``) at every step and at every physics substep (both arms *measured* after each substep:
  no interpolation is needed, both are real), and the exact link meshes (coal,
  :class:`~hybrid_planner.robot.mesh_distance.MeshDistanceChecker`) at the steps and — where the proven
  lower bound of :func:`~hybrid_planner.evaluation.metrics.mesh_substep_collision` does not clear —
  at the substeps. The same functions as the single-arm evaluation.
* **Scene collisions**: each arm's spheres against the table plane (z = 0; the base links, which
  stand on it, excluded) and the scene's static obstacles (none in the collision-avoidance scene).
* **Per arm**: final position / angle error of each completed task, tasks completed / failed,
  phase attempts, retreats, waiting time (steps waiting to start or executing a verified stop),
  limit violations of the whole executed motion (cuRobo's and the datasheet's limits), plan times.
* **Per episode**: throughput (task phases completed, both arms, per minute of simulated time),
  replan-round times (all plans of one round: both arms), finished / capped.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ..robot.limits import DT, N_JOINTS

if TYPE_CHECKING:
    from ..evaluation.metrics import LinkReach
    from ..robot.mesh_distance import MeshDistanceChecker
    from ..robot.model import RobotModel
    from .runner import TwoArmRecord

__all__ = ["TwoArmMetrics", "episode_metrics", "summarize", "SCENE_EXCLUDED_LINKS"]

#: Links that stand on the table: not counted against the table plane.
SCENE_EXCLUDED_LINKS = ("panda_link0", "panda_link1")


@dataclass(eq=False)
class TwoArmMetrics:
    """Metrics of one two-arm episode (see the module docstring); :meth:`to_dict` for JSON."""

    episode_id: int
    mode: str
    steps: int
    sim_s: float
    finished: bool
    capped: bool
    sphere_collides: bool
    sphere_min_m: float
    sphere_sub_collides: bool
    sphere_sub_min_m: float
    mesh_collides: bool | None
    mesh_min_m: float | None
    mesh_sub_collides: bool | None
    mesh_sub_min_m: float | None
    scene_collides: bool
    scene_min_m: float
    arms: list = field(default_factory=list)
    round_ms: list = field(default_factory=list)
    plan_ms: list = field(default_factory=list)
    conflicts: int = 0
    plans: int = 0
    plans_certified: int = 0
    plans_safe: int = 0

    @property
    def completed(self) -> int:
        return int(sum(a["completed"] for a in self.arms))

    @property
    def throughput_per_min(self) -> float:
        """Task phases completed (both arms) per minute of simulated time."""
        return self.completed / (self.sim_s / 60.0) if self.sim_s > 0 else 0.0

    @property
    def arm_collision(self) -> bool:
        """Any arm-arm contact: spheres or meshes, at the steps or the substeps."""
        return bool(self.sphere_collides or self.sphere_sub_collides or self.mesh_collides or self.mesh_sub_collides)

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("episode_id", "mode", "steps", "sim_s", "finished", "capped",
                                           "sphere_collides", "sphere_min_m", "sphere_sub_collides", "sphere_sub_min_m",
                                           "mesh_collides", "mesh_min_m", "mesh_sub_collides", "mesh_sub_min_m",
                                           "scene_collides", "scene_min_m", "conflicts", "plans", "plans_certified",
                                           "plans_safe")}
        d.update(arms=self.arms, round_ms=list(self.round_ms), plan_ms=list(self.plan_ms), completed=self.completed,
                 throughput_per_min=self.throughput_per_min, arm_collision=self.arm_collision)
        return d


def _nanmin(x) -> float:
    x = np.asarray(x, float)
    return float(np.nanmin(x)) if x.size and np.any(~np.isnan(x)) else float("nan")


def episode_metrics(record: TwoArmRecord, *, mesh: bool = True, substeps: bool = True, margin: float = 0.0,
                    robot: RobotModel | None = None, checker: MeshDistanceChecker | None = None,
                    reach: tuple[LinkReach, LinkReach] | None = None) -> TwoArmMetrics:
    """The :class:`TwoArmMetrics` of a :class:`~hybrid_planner.two_arm.runner.TwoArmRecord`.

    Args:
        mesh: run the exact-mesh checks (coal).  substeps: also check at every physics substep.
        margin: m; a contact is a distance below it (meshes: also any distance <= 0).
        robot, checker, reach: reuse a robot model, a ``rotate_180`` mesh checker and its link reach.
    """
    from ..evaluation.metrics import (
        LIMIT_SETS,
        count_violations,
        link_reach,
        mesh_phase_collision,
        mesh_substep_collision,
        sphere_phase_collision,
        sphere_substep_collision,
    )
    from ..robot import load_panda
    from ..robot.mesh_distance import MeshDistanceChecker, apply_placement_spheres
    from ..robot.sphere_kinematics import sphere_positions
    from ..robot.spheres import load_sphere_model
    from ..scenes import COLLISION_AVOIDANCE_SCENE
    from .runner import ACTIVITIES

    robot = load_panda() if robot is None else robot
    model = load_sphere_model("panda")
    d = record.tasks.base_distance_m
    Q, QS = record.q, record.q_sub  # (G+1, 2, 7), (G+1, 2, S, 7)
    G1, S = Q.shape[0], QS.shape[2]

    def spheres(arm, q):
        s = sphere_positions(robot, model, q.reshape(-1, N_JOINTS), check_limits=False)
        return s if arm == 0 else apply_placement_spheres(s, "rotate_180", d)

    s0, s1 = spheres(0, Q[:, 0]), spheres(1, Q[:, 1])
    sph = sphere_phase_collision(s0, s1, margin)
    out: dict[str, Any] = dict(sphere_collides=sph.collides, sphere_min_m=_nanmin(sph.min_distance))
    if substeps:
        a = spheres(0, QS[:, 0]).reshape(G1, S, -1, 4)
        b = spheres(1, QS[:, 1]).reshape(G1, S, -1, 4)
        sub = sphere_substep_collision(a, b, margin, start_step=False)
        out.update(sphere_sub_collides=sub.collides, sphere_sub_min_m=_nanmin(sub.min_distance))
    else:
        out.update(sphere_sub_collides=False, sphere_sub_min_m=float("nan"))
    out.update(mesh_collides=None, mesh_min_m=None, mesh_sub_collides=None, mesh_sub_min_m=None)
    if mesh:
        checker = checker or MeshDistanceChecker(robot, placement="rotate_180", x_offset=d, check_limits=False)
        mc = mesh_phase_collision(checker, Q[:, 0], Q[:, 1], margin)
        out.update(mesh_collides=mc.collides, mesh_min_m=_nanmin(mc.min_distance))
        if substeps:
            reach = reach or (link_reach(checker.robot, checker.links_a.names),
                              link_reach(checker.second, checker.links_b.names))
            ms = mesh_substep_collision(checker, QS[:, 0], QS[:, 1], Q[0, 0], Q[0, 1], margin,
                                        d_rows=mc.min_distance, start_step=False, reach=reach)
            out.update(mesh_sub_collides=ms.collides, mesh_sub_min_m=_nanmin(ms.min_distance))
    # the scene: the table plane and the static obstacles
    keep = np.array([ln not in SCENE_EXCLUDED_LINKS for ln in model.links])
    static = COLLISION_AVOIDANCE_SCENE.static_obstacle_spheres()
    scene_min = np.inf
    for s in (s0, s1):
        scene_min = min(scene_min, float((s[:, keep, 2] - s[:, keep, 3]).min()))
        if static.shape[0]:
            from ..robot.collision import min_clearance

            scene_min = min(scene_min, float(np.min(min_clearance(s, static))))
    # per arm
    act = record.activity
    arms = []
    for arm in range(2):
        logs = [p for p in record.phases if p.arm == arm]
        done = [p for p in logs if p.kind == "task" and p.outcome == "completed"]
        wait = int(np.sum(np.isin(act[:, arm], [ACTIVITIES.index("wait"), ACTIVITIES.index("stop")])))
        plans = [p for r in record.rounds for p in r["plans"] if p["arm"] == arm]
        viol = {k: count_violations(Q[:, arm], lim, DT) for k, lim in LIMIT_SETS.items()}
        arms.append({
            "completed": len(done), "failed": sum(s == "failed" for s in record.task_status[arm]),
            "tasks": len(record.task_status[arm]), "attempts": sum(1 for p in logs if p.kind == "task"),
            "retreats": int(record.retreats[arm]),
            "pos_err_cm": [100.0 * p.pos_err_m for p in done], "ang_err_deg": [float(np.degrees(p.ang_err_rad)) for p in done],
            "waiting_s": wait * DT, "retreat_s": int(np.sum(act[:, arm] == ACTIVITIES.index("retreat"))) * DT,
            "violations": viol, "plan_ms": [p["wall_ms"] for p in plans],
            "statuses": [p["status"] for p in plans],
        })
    all_plans = [p for r in record.rounds for p in r["plans"]]
    return TwoArmMetrics(
        episode_id=record.tasks.episode_id, mode=record.config.mode, steps=record.steps, sim_s=record.steps * DT,
        finished=record.finished, capped=record.capped, scene_collides=bool(scene_min < margin),
        scene_min_m=float(scene_min), arms=arms, round_ms=[r["wall_ms"] for r in record.rounds],
        plan_ms=[p["wall_ms"] for p in all_plans], conflicts=int(sum(r["conflict"] for r in record.rounds)),
        plans=len(all_plans), plans_certified=int(sum(p["certified"] for p in all_plans)),
        plans_safe=int(sum(p["safe"] for p in all_plans)), **out)


def _pct(x, q) -> float:
    x = np.asarray(x, float)
    return float(np.percentile(x, q)) if x.size else float("nan")


def summarize(metrics: list[TwoArmMetrics | dict]) -> dict:
    """One table row from the episodes' :class:`TwoArmMetrics` (or their ``to_dict()``) of one mode."""
    ms = [m.to_dict() if isinstance(m, TwoArmMetrics) else m for m in metrics]
    n = len(ms)
    if not n:
        return {"episodes": 0}
    sim_min = sum(m["sim_s"] for m in ms) / 60.0
    completed = sum(m["completed"] for m in ms)
    pos = [e for m in ms for a in m["arms"] for e in a["pos_err_cm"]]
    ang = [e for m in ms for a in m["arms"] for e in a["ang_err_deg"]]
    rounds = [x for m in ms for x in m["round_ms"]]
    plans = [x for m in ms for x in m["plan_ms"]]

    def count(key):
        return int(sum(bool(m[key]) for m in ms))

    return {
        "mode": ms[0]["mode"], "episodes": n,
        "arm_collision_episodes": count("arm_collision"),
        "sphere_collision_episodes": count("sphere_collides"), "sphere_substep_collision_episodes": count("sphere_sub_collides"),
        "mesh_collision_episodes": count("mesh_collides"), "mesh_substep_collision_episodes": count("mesh_sub_collides"),
        "scene_collision_episodes": count("scene_collides"),
        "min_arm_clearance_m": float(np.nanmin([m["sphere_sub_min_m"] if not np.isnan(m["sphere_sub_min_m"])
                                                else m["sphere_min_m"] for m in ms])),
        "finished_episodes": count("finished"), "capped_episodes": count("capped"),
        "tasks_completed": completed, "tasks_failed": int(sum(a["failed"] for m in ms for a in m["arms"])),
        "retreats": int(sum(a["retreats"] for m in ms for a in m["arms"])),
        "sim_minutes": sim_min, "throughput_per_min": completed / sim_min if sim_min else 0.0,
        "waiting_s_per_episode": float(np.mean([sum(a["waiting_s"] for a in m["arms"]) for m in ms])),
        "mean_pos_err_mm": 10.0 * float(np.mean(pos)) if pos else float("nan"),
        "mean_ang_err_deg": float(np.mean(ang)) if ang else float("nan"),
        "jerk_violations_curobo": int(sum(a["violations"]["curobo"]["jerk"] for m in ms for a in m["arms"])),
        "acc_violations_curobo": int(sum(a["violations"]["curobo"]["acc"] for m in ms for a in m["arms"])),
        "vel_violations_datasheet": int(sum(a["violations"]["datasheet"]["vel"] for m in ms for a in m["arms"])),
        "round_ms_median": _pct(rounds, 50), "round_ms_p99": _pct(rounds, 99), "round_ms_max": _pct(rounds, 100),
        "plan_ms_median": _pct(plans, 50), "plan_ms_p99": _pct(plans, 99),
        "rounds": len(rounds), "conflicts": int(sum(m["conflicts"] for m in ms)),
        "plans": int(sum(m["plans"] for m in ms)), "plans_certified": int(sum(m["plans_certified"] for m in ms)),
        "plans_safe": int(sum(m["plans_safe"] for m in ms)),
    }

"""Offline, open-loop metrics of a policy on ground-truth observations of the eval split.

For every eval phase and every chosen observation step t (default: the executor's replanning
steps 0, 8, 16, 24, 32), the policy samples ``n`` proposals from the recorded history. As the
planner does, the proposal's rows ``0..t`` are replaced by the executed joints (Cartesian
models already keep them, see :class:`~hybrid_planner.policies.policy.Proposals`). Per proposal:

* final position error (cm) and angle error (deg) of the end effector at step 33 against the
  phase target — FK of the joints (joint models), the predicted pose and, after IK, the FK of the
  IK joints (Cartesian models);
* ghost hit: any of the Panda's 61 spheres (FK of the proposal) intersects any of the ghost's
  spheres at the same step, with the ghost moving as recorded (:func:`hybrid_planner.robot.collision.phase_collides`);
* smoothness: max |velocity|, |acceleration|, |jerk| per proposal from forward differences at
  DT (the arm at rest before the phase), and whether they stay within cuRobo's planning limits
  (acceleration 15, jerk 500) and the datasheet (:func:`hybrid_planner.smoothness.check_limits`);
* joint-limit violations.

Results are aggregated per phase (pick, place, retract) and overall; :func:`offline_metrics`
returns a JSON-ready dict, :func:`format_metrics` a printable table.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validate import check_positive_int
from ..robot.limits import DATASHEET_LIMITS, PLANNING_LIMITS

if TYPE_CHECKING:
    from .data import PhaseSet
    from .policy import DiffusionPolicy

__all__ = ["offline_metrics", "format_metrics", "PHASE_NAMES"]

PHASE_NAMES = ("pick", "place", "retract")


def _summary(values: np.ndarray) -> dict:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"mean": None, "median": None, "p90": None, "max": None, "n": 0}
    return {"mean": float(v.mean()), "median": float(np.median(v)), "p90": float(np.percentile(v, 90)),
            "max": float(v.max()), "n": int(v.size)}


def offline_metrics(policy: DiffusionPolicy, phases: PhaseSet, *, steps: Sequence[int] = (0, 8, 16, 24, 32),
                    n: int = 4, seed: int = 0, max_phases: int | None = None, progress: bool = False) -> dict:
    """Open-loop metrics of ``policy`` on a :class:`~hybrid_planner.policies.data.PhaseSet` (see module docstring).

    Args:
        policy: a :class:`~hybrid_planner.policies.policy.DiffusionPolicy` (or anything with the same ``sample``).
        phases: ground-truth phases (the eval split).
        steps: observation steps t.
        n: proposals per (phase, t).
        seed: the sampling generator's seed (one generator for the whole run).
        max_phases: use only the first phases (None: all).
    """
    import torch

    from ..robot import load_panda
    from ..robot.collision import phase_collides
    from ..robot.pose import pose_error
    from ..robot.sphere_kinematics import sphere_positions
    from ..robot.spheres import load_sphere_model
    from ..smoothness import check_limits

    n = check_positive_int("n", n)
    robot, spheres = load_panda(), load_sphere_model("panda")
    P = len(phases) if max_phases is None else min(len(phases), check_positive_int("max_phases", max_phases))
    gen = torch.Generator().manual_seed(int(seed))
    rows = []
    t0 = time.perf_counter()
    sample_time = 0.0
    it = range(P)
    if progress:
        from tqdm.auto import tqdm
        it = tqdm(it, desc=f"metrics {policy.name}", unit="phase")
    for i in it:
        for t in steps:
            props = policy.sample(phases.history(i, int(t)), n=n, generator=gen)
            sample_time += props.sample_time_s
            q = np.array(props.joints, dtype=float)
            q[:, : t + 1] = phases.q[i, : t + 1]
            for k in range(n):
                qk = q[k]
                finite = bool(np.all(np.isfinite(qk)))
                row: dict[str, Any] = {"phase": int(phases.phase[i]), "i": i, "t": int(t), "finite": finite}
                if props.space == "cartesian":
                    pp, pa = pose_error(props.poses[k, -1], phases.target[i])
                    row["pred_pos_cm"], row["pred_ang_deg"] = 100 * float(pp), float(np.degrees(pa))
                    row["ik_success"] = bool(np.all(props.ik_success[k]))
                if not finite:
                    rows.append(row)
                    continue
                fp, fa = pose_error(robot.ee_pose(qk[-1], check_limits=False), phases.target[i])
                row["pos_cm"], row["ang_deg"] = 100 * float(fp), float(np.degrees(fa))
                row["in_limits"] = bool(np.all(qk >= robot.limits.q_min - 1e-9) and np.all(qk <= robot.limits.q_max + 1e-9))
                sp = sphere_positions(robot, spheres, qk, check_limits=False)
                row["ghost_hit"] = bool(phase_collides(sp, phases.ghost_spheres[i])[0])
                plan = check_limits(qk, PLANNING_LIMITS, rest_start=True)
                data = check_limits(qk, DATASHEET_LIMITS, rest_start=True)
                row.update(max_v=float(plan.max_abs_v.max()), max_a=float(plan.max_abs_a.max()),
                           max_j=float(plan.max_abs_j.max()), within_curobo=plan.within, within_datasheet=data.within)
                rows.append(row)

    def aggregate(sel):
        if not sel:
            return None
        fin = [r for r in sel if r["finite"]]
        out = {
            "proposals": len(sel),
            "finite_fraction": len(fin) / len(sel),
            "final_pos_cm": _summary([r["pos_cm"] for r in fin]),
            "final_ang_deg": _summary([r["ang_deg"] for r in fin]),
            "ghost_hit_fraction": float(np.mean([r["ghost_hit"] for r in fin])) if fin else None,
            "within_joint_limits_fraction": float(np.mean([r["in_limits"] for r in fin])) if fin else None,
            "smoothness": {
                "max_abs_velocity_rad_s": _summary([r["max_v"] for r in fin]),
                "max_abs_acceleration_rad_s2": _summary([r["max_a"] for r in fin]),
                "max_abs_jerk_rad_s3": _summary([r["max_j"] for r in fin]),
                "within_curobo_fraction": float(np.mean([r["within_curobo"] for r in fin])) if fin else None,
                "within_datasheet_fraction": float(np.mean([r["within_datasheet"] for r in fin])) if fin else None,
            },
        }
        if "pred_pos_cm" in sel[0]:
            out["predicted_pose_pos_cm"] = _summary([r["pred_pos_cm"] for r in sel])
            out["predicted_pose_ang_deg"] = _summary([r["pred_ang_deg"] for r in sel])
            out["ik_success_fraction"] = float(np.mean([r["ik_success"] for r in sel]))
        return out

    result = {
        "model": policy.name,
        "space": policy.space,
        "phases": P,
        "steps": [int(s) for s in steps],
        "proposals_per_observation": n,
        "seed": int(seed),
        "overall": aggregate(rows),
        "per_phase": {name: aggregate([r for r in rows if r["phase"] == ph]) for ph, name in enumerate(PHASE_NAMES)},
        "per_step": {str(int(t)): aggregate([r for r in rows if r["t"] == int(t)]) for t in steps},
        "mean_sample_time_s": sample_time / max(1, P * len(steps)),
        "wall_time_s": time.perf_counter() - t0,
    }
    return result


def format_metrics(m: dict) -> str:
    """A small table of :func:`offline_metrics`' result."""
    lines = [f"{m['model']} ({m['space']}): {m['phases']} phases x steps {m['steps']} x {m['proposals_per_observation']} proposals",
             f"{'phase':<9}{'pos cm med':>11}{'pos cm p90':>11}{'ang deg med':>12}{'ghost hit':>10}{'jerk med':>10}{'in cuRobo':>10}"]
    for name, a in [("overall", m["overall"]), *m["per_phase"].items()]:
        if not a or not a["final_pos_cm"]["n"]:
            continue
        lines.append(f"{name:<9}{a['final_pos_cm']['median']:>11.2f}{a['final_pos_cm']['p90']:>11.2f}"
                     f"{a['final_ang_deg']['median']:>12.2f}{a['ghost_hit_fraction']:>10.3f}"
                     f"{a['smoothness']['max_abs_jerk_rad_s3']['median']:>10.0f}{a['smoothness']['within_curobo_fraction']:>10.3f}")
    return "\n".join(lines)

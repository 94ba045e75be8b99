"""Verification of generated datasets: statistics from the generation log and checks of the data.

:func:`generation_stats` summarises the per-attempt log (rejection fractions per obstacle
mode, the naive collision rate, planning times). :func:`verify_dataset` recomputes from the
stored data: goal errors, limits (datasheet and cuRobo), clearance against the obstacles
(spheres, with interpolated sub-steps) and the exact-mesh (coal) check against the ghost.
"""

from __future__ import annotations

import os
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from ..robot.limits import DATASHEET_LIMITS, DT, PLANNING_LIMITS, STEPS_PER_PHASE
from .storage import PHASES, Dataset, load_dataset, write_json_atomic

if TYPE_CHECKING:
    from .generate import GenerationConfig

__all__ = ["generation_stats", "verify_dataset", "verify_all", "format_summary"]


def _frac(num: int, den: int):
    return None if den == 0 else num / den


def generation_stats(cfg: GenerationConfig, logs: list) -> dict:
    """Statistics of the attempts in ``logs`` (a list of per-attempt dicts from the chunks)."""
    n_att = len(logs)
    kept = sum(1 for e in logs if e["kept"])
    entries = [p for e in logs for p in e["phases"]]
    out = {"attempts": n_att, "episodes_kept": kept, "episode_keep_fraction": _frac(kept, n_att),
           "phase_attempts": len(entries)}
    drops: dict[str, int] = {}
    for e in logs:
        if not e["kept"]:
            k = PHASES[e["dropped_at_phase"]] if e.get("dropped_at_phase") is not None else "unknown"
            drops[k] = drops.get(k, 0) + 1
    out["episodes_dropped_at_phase"] = drops
    if cfg.name == "ghost":
        st = [p["plan"] for p in entries]
        out["phase_rejected_fraction"] = _frac(sum(1 for s in st if not s["success"]), len(st))
        out["failure_statuses"] = _count(s["status"] for s in st if not s["success"])
        out["time_per_phase_s"] = _times(st)
        return out
    modes = [m for m in ("naive", "static_initial", "time_indexed") if any(m in p for p in entries)]
    per_mode = {}
    for m in modes:
        st = [p[m] for p in entries if m in p]
        failed = [s for s in st if not s["success"]]
        coll = [s for s in st if s["success"] and s["collides_moving"]]
        n = len(st)
        per_mode[m] = {
            "phases": n,
            "expert_failed_fraction": _frac(len(failed), n),
            "collides_moving_fraction_of_successful": _frac(len(coll), n - len(failed)),
            "rejected_fraction": _frac(len(failed) + len(coll), n),
            "failure_statuses": _count(s["status"] for s in failed),
            "time_per_phase_s": _times(st),
        }
    out["per_mode"] = per_mode
    if "naive" in per_mode:
        st = [p["naive"] for p in entries if "naive" in p]
        planned = [s for s in st if s["collides_moving"] is not None]
        out["naive_collision_rate"] = _frac(sum(1 for s in planned if s["collides_moving"]), len(planned))
        out["naive_collision_rate_definition"] = (
            "fraction of phase attempts (start, target) whose ghost-unaware expert plan (no obstacles) comes "
            "closer than check_margin to the moving ghost at some step or interpolated sub-step")
    return out


def _count(it) -> dict:
    d: dict = {}
    for s in it:
        d[s] = d.get(s, 0) + 1
    return d


def _times(st) -> dict:
    t = np.array([s["time_ik_s"] + s["time_opt_s"] for s in st]) if st else np.zeros(0)
    if t.size == 0:
        return {}
    return {"mean": float(t.mean()), "median": float(np.median(t)), "p95": float(np.percentile(t, 95)),
            "max": float(t.max()), "ik_mean": float(np.mean([s["time_ik_s"] for s in st])),
            "opt_mean": float(np.mean([s["time_opt_s"] for s in st]))}


def _limit_stats(q: np.ndarray, limits) -> dict:
    from ..smoothness import finite_differences

    # q: (E, 3, 34, 7); every phase at rest at both ends
    mv = np.zeros(7)
    ma = np.zeros(7)
    mj = np.zeros(7)
    for ph in q.reshape(-1, STEPS_PER_PHASE, 7):
        v, a, j = finite_differences(ph, DT, rest_start=True, rest_end=True)
        mv = np.maximum(mv, np.abs(v).max(0))
        ma = np.maximum(ma, np.abs(a).max(0))
        mj = np.maximum(mj, np.abs(j).max(0))
    tol = 1e-6
    return {"limits": limits.name, "max_abs_velocity": mv.tolist(), "max_abs_acceleration": ma.tolist(),
            "max_abs_jerk": mj.tolist(), "ratio_velocity": (mv / limits.v_max).tolist(),
            "ratio_acceleration": (ma / limits.a_max).tolist(), "ratio_jerk": (mj / limits.j_max).tolist(),
            "within": bool(np.all(mv <= limits.v_max * (1 + tol)) and np.all(ma <= limits.a_max * (1 + tol))
                           and np.all(mj <= limits.j_max * (1 + tol)))}


def verify_dataset(ds: Dataset, *, mesh_check: bool = True, max_mesh_episodes: int | None = None,
                   substeps: int = 4) -> dict:
    """Recompute checks from the stored data of ``ds``."""
    from ..robot import load_panda
    from ..robot.pose import pose_error

    t0 = time.perf_counter()
    robot = load_panda()
    q = ds.arrays["q"].astype(np.float64)
    E = q.shape[0]
    out = {"name": ds.name, "episodes": E, "rows": E * 3 * STEPS_PER_PHASE}
    if ds.name == "collision_avoidance":
        out["split"] = {"train": int(len(ds.split("train"))), "eval": int(len(ds.split("eval")))}
    # goals
    ee_last = robot.ee_pose(q[:, :, -1].reshape(-1, 7), check_limits=False)
    pe, ae = pose_error(ee_last, ds.arrays["targets"].reshape(-1, 7))
    out["goal_error"] = {"max_pos_mm": float(pe.max() * 1e3), "max_ang_deg": float(np.rad2deg(ae.max())),
                         "within_1mm_0.1deg": bool(pe.max() <= 1e-3 and np.rad2deg(ae.max()) <= 0.1)}
    out["start_at_home"] = bool(np.allclose(q[:, 0, 0], np.array(ds.meta["config"]["scene"]["home_q"]), atol=1e-5))
    out["phases_continuous"] = bool(np.allclose(q[:, 1:, 0], q[:, :-1, -1], atol=1e-6))
    out["limits"] = {"datasheet": _limit_stats(q, DATASHEET_LIMITS), "curobo": _limit_stats(q, PLANNING_LIMITS)}
    # clearance (spheres, interpolated), batched over episodes
    clear = _phase_clearances(ds, q, substeps, robot)
    out["clearance_m"] = {"min": float(clear.min()), "p5": float(np.percentile(clear, 5)),
                          "median": float(np.median(clear)), "mean": float(clear.mean()),
                          "phases_below_0": int(np.sum(clear < 0.0)), "substeps": substeps,
                          "against": "moving ghost spheres" if ds.name == "collision_avoidance" else "bar + random sphere"}
    if mesh_check and ds.name == "collision_avoidance":
        out["mesh_check"] = _mesh_check(ds, max_mesh_episodes)
    out["verify_time_s"] = time.perf_counter() - t0
    return out


def _phase_clearances(ds: Dataset, q: np.ndarray, substeps: int, robot, batch: int = 8) -> np.ndarray:
    """(E * 3,) least robot-to-obstacle sphere distance per phase over steps and sub-steps."""
    from ..robot.sphere_kinematics import sphere_positions

    T = STEPS_PER_PHASE
    idx = np.repeat(np.arange(T - 1), substeps)
    al = np.tile(np.arange(substeps) / substeps, T - 1)
    idx, al = np.r_[idx, T - 1], np.r_[al, 0.0]
    nxt = np.minimum(idx + 1, T - 1)
    M = len(idx)
    E = q.shape[0]
    out = np.empty((E, 3))
    sm = ds.sphere_model
    for e0 in range(0, E, batch):
        eps = range(e0, min(E, e0 + batch))
        qb = q[e0:e0 + batch]  # (B, 3, T, 7)
        qs = (1 - al)[None, None, :, None] * qb[:, :, idx] + al[None, None, :, None] * qb[:, :, nxt]
        B = qb.shape[0]
        rs = sphere_positions(robot, sm, qs.reshape(-1, 7), check_limits=False).reshape(B, 3, M, -1, 4)
        if ds.name == "collision_avoidance":
            g = np.stack([ds.ghost_spheres_episode(ep) for ep in eps]).reshape(B, 3, T, -1, 4)
            obs = (1 - al)[None, None, :, None, None] * g[:, :, idx] + al[None, None, :, None, None] * g[:, :, nxt]
        else:
            st = np.stack([ds.static_obstacles(ep) for ep in eps])  # (B, N, 4)
            obs = np.broadcast_to(st[:, None, None], (B, 3, M) + st.shape[1:])
        a = rs[..., :3].reshape(-1, rs.shape[-2], 3)
        b = np.ascontiguousarray(obs[..., :3]).reshape(-1, obs.shape[-2], 3)
        d2 = (a * a).sum(-1)[:, :, None] + (b * b).sum(-1)[:, None, :] - 2.0 * a @ b.transpose(0, 2, 1)
        d = (np.sqrt(np.maximum(d2, 0.0)) - rs[..., 3].reshape(a.shape[0], -1)[:, :, None]
             - obs[..., 3].reshape(b.shape[0], -1)[:, None, :]).reshape(B, 3, M, -1)
        out[e0:e0 + B] = d.min(axis=(2, 3))
    return out.ravel()


def _mesh_check(ds: Dataset, max_episodes: int | None) -> dict:
    """Exact convex-mesh (coal) distances of every kept step against the placed ghost's meshes."""
    from ..robot import load_panda
    from ..robot.mesh_distance import MeshDistanceChecker
    from ..scenes import ghost_step_index

    robot = load_panda()
    checker = MeshDistanceChecker(robot, placement=ds.placement, check_limits=False)
    ghost = ds.ghost_source
    E = ds.episodes if max_episodes is None else min(ds.episodes, max_episodes)
    colliding, dmin = 0, np.inf
    t0 = time.perf_counter()
    for ep in range(E):
        gq = ghost.arrays["q"][int(ds.arrays["ghost_episode"][ep])].astype(np.float64).reshape(-1, 7)
        idx = ghost_step_index(np.arange(3 * STEPS_PER_PHASE), int(ds.arrays["ghost_offset"][ep]), gq.shape[0])
        qa = ds.arrays["q"][ep].astype(np.float64).reshape(-1, 7)
        d = checker.phase_min_distances(qa, gq[idx])
        dmin = min(dmin, float(d.min()))
        colliding += int(sum(np.any(d[p * STEPS_PER_PHASE:(p + 1) * STEPS_PER_PHASE] <= 0.0) for p in range(3)))
    return {"episodes_checked": E, "phases_checked": 3 * E, "kept_phases_colliding_exact_mesh": colliding,
            "min_mesh_distance_m": dmin, "geometry": checker.geometry, "time_s": time.perf_counter() - t0,
            "note": "convex hulls of the URDF collision meshes at the recorded steps (no sub-steps)"}


def verify_all(directory: str | os.PathLike | None = None, *, mesh_check: bool = True,
               max_mesh_episodes: int | None = None, out_json: str | None = None) -> dict:
    """Verify both datasets (those present) and write the JSON report."""
    report: dict[str, Any] = {"datasets": {}, "episodes": {}}
    for name in ("ghost", "collision_avoidance"):
        try:
            ds = load_dataset(name, directory)
        except Exception as exc:  # noqa: BLE001 — report the missing or damaged dataset
            from ..errors import MissingFileError

            report["datasets"][name] = {"error": str(exc), "missing": isinstance(exc, MissingFileError)}
            continue
        r = verify_dataset(ds, mesh_check=mesh_check, max_mesh_episodes=max_mesh_episodes)
        r["generation"] = ds.meta.get("stats", {})
        r["generation_runs"] = ds.meta.get("runs", [])
        report["datasets"][name] = r
        report["episodes"][name] = ds.episodes
    ca = report["datasets"].get("collision_avoidance", {})
    gen = ca.get("generation", {})
    if "per_mode" in gen:
        report["rejected_fraction_per_mode"] = {m: v["rejected_fraction"] for m, v in gen["per_mode"].items()
                                                if m != "naive"}
        report["naive_collision_rate"] = gen.get("naive_collision_rate")
    if "mesh_check" in ca:
        report["kept_phases_colliding_exact_mesh"] = ca["mesh_check"]["kept_phases_colliding_exact_mesh"]
    report["throughput"] = _throughput(report)
    if out_json:
        write_json_atomic(out_json, report)
    return report


def _throughput(report) -> dict:
    out = {}
    for name, r in report["datasets"].items():
        runs = r.get("generation_runs", []) if isinstance(r, dict) else []
        wall = sum(x["wall_s"] for x in runs)
        ph = sum(x["new_phase_attempts"] for x in runs)
        if wall > 0:
            out[name] = {"wall_s": wall, "phase_attempts": ph, "phase_attempts_per_s": ph / wall,
                         "workers": sorted({x["workers"] for x in runs}),
                         "note": "a collision-avoidance phase attempt plans 3 times (naive, static_initial, time_indexed)"}
    return out


def format_summary(report: dict) -> str:
    lines = []
    for name, r in report["datasets"].items():
        if "error" in r:
            lines.append(f"{name}: {r['error']}")
            continue
        lines.append(f"{name}: {r['episodes']} episodes, {r['rows']} rows")
        g = r["goal_error"]
        lines.append(f"  goal error max {g['max_pos_mm']:.4f} mm, {g['max_ang_deg']:.4f} deg")
        for lim in ("curobo", "datasheet"):
            L = r["limits"][lim]
            lines.append(f"  vs {lim:9s}: max ratio v {max(L['ratio_velocity']):.3f} a {max(L['ratio_acceleration']):.3f}"
                         f" j {max(L['ratio_jerk']):.3f} within={L['within']}")
        c = r["clearance_m"]
        lines.append(f"  clearance ({c['against']}): min {c['min']:.4f} m, median {c['median']:.4f} m, "
                     f"phases < 0: {c['phases_below_0']}")
        if "mesh_check" in r:
            m = r["mesh_check"]
            lines.append(f"  exact meshes (coal): {m['kept_phases_colliding_exact_mesh']} of {m['phases_checked']} kept phases "
                         f"collide, min distance {m['min_mesh_distance_m']:.4f} m")
        gen = r.get("generation", {})
        if "per_mode" in gen:
            for m, v in gen["per_mode"].items():
                lines.append(f"  mode {m:14s}: rejected {v['rejected_fraction']:.3f} (expert failed "
                             f"{v['expert_failed_fraction']:.3f}), mean plan time {v['time_per_phase_s'].get('mean', float('nan')):.3f} s")
            lines.append(f"  naive collision rate: {gen.get('naive_collision_rate')}")
        elif "phase_rejected_fraction" in gen:
            lines.append(f"  phases rejected: {gen['phase_rejected_fraction']:.3f}, mean plan time "
                         f"{gen['time_per_phase_s'].get('mean', float('nan')):.3f} s")
    for name, t in report.get("throughput", {}).items():
        lines.append(f"throughput {name}: {t['phase_attempts_per_s']:.2f} phase attempts/s with workers {t['workers']} "
                     f"({t['wall_s']:.0f} s)")
    return "\n".join(lines)

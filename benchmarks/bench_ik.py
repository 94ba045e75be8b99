"""Benchmark of :func:`hybrid_planner.robot.ik.solve_ik` on targets sampled in the scenes' areas.

1,000 seeded top-down targets, split evenly over the pick and place areas of both shipped scenes,
each solved from the home configuration. A target counts as reached when FK of the returned
configuration is within 1 mm and 0.1 deg of it (measured here, not taken from the solver) and the
joints are within limits. The baseline, run in the same process on the same targets, is a plain
cold-start damped least squares (constant damping, no restarts, no null-space term, world-frame
error, joint limits enforced only by projection).

    python benchmarks/bench_ik.py [--n 1000] [--seed 0] [--json benchmarks/results/ik.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from dataclasses import asdict

import numpy as np
import pinocchio as pin

from hybrid_planner.robot.ik import IKConfig, solve_ik
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.scenes import COLLISION_AVOIDANCE_SCENE, GHOST_RECORDING_SCENE, sample_targets

POS_TOL_M = 1e-3
ANG_TOL_RAD = math.radians(0.1)


def make_targets(n: int, seed: int) -> tuple[np.ndarray, list[str]]:
    """(n, 7) targets and their area labels, n split evenly over the four areas."""
    rng = np.random.default_rng(seed)
    areas = [(f"{s.name}.{a}", getattr(s, a)) for s in (GHOST_RECORDING_SCENE, COLLISION_AVOIDANCE_SCENE)
             for a in ("pick_area", "place_area")]
    counts = [n // 4 + (1 if k < n % 4 else 0) for k in range(4)]
    poses, labels = [], []
    for (label, area), c in zip(areas, counts):
        poses.append(sample_targets(area, rng, c))
        labels += [label] * c
    return np.vstack(poses), labels


def reached(robot, q: np.ndarray, target: np.ndarray) -> tuple[bool, float, float]:
    """(within 1 mm and 0.1 deg and limits, position error m, angle error rad) from FK of ``q``."""
    T = robot.frame_transforms(q, check_limits=False)
    R_t = pin.Quaternion(target[3], target[4], target[5], target[6]).toRotationMatrix()
    pe = float(np.linalg.norm(T[:3, 3] - target[:3]))
    ae = float(np.linalg.norm(pin.log3(T[:3, :3].T @ R_t)))
    in_limits = bool(np.all(q >= robot.limits.q_min - 1e-12) and np.all(q <= robot.limits.q_max + 1e-12))
    return (pe <= POS_TOL_M and ae <= ANG_TOL_RAD and in_limits), pe, ae


def baseline_dls(robot, target: np.ndarray, q0: np.ndarray, damping: float = 0.05, iterations: int = 150,
                 tol_pos: float = 1e-5, tol_ang: float = 1e-4) -> np.ndarray:
    """Plain DLS: dq = J^T (J J^T + damping^2 I)^-1 [p_t - p; log3(R_t R^T)], world-aligned, from ``q0``."""
    model, data, fid = robot.model, robot.model.createData(), robot.ee_frame_id
    R_t = pin.Quaternion(target[3], target[4], target[5], target[6]).toRotationMatrix()
    q = q0.copy()
    lam2 = damping**2 * np.eye(6)
    for _ in range(iterations):
        pin.computeJointJacobians(model, data, q)
        oMf = pin.updateFramePlacement(model, data, fid)
        e = np.concatenate([target[:3] - oMf.translation, pin.log3(R_t @ oMf.rotation.T)])
        if np.linalg.norm(e[:3]) <= tol_pos and np.linalg.norm(e[3:]) <= tol_ang:
            break
        J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        q = np.clip(q + J.T @ np.linalg.solve(J @ J.T + lam2, e), robot.limits.q_min, robot.limits.q_max)
    return q


def _summary(times: np.ndarray, ok: np.ndarray) -> dict:
    return {
        "success_rate": float(ok.mean()),
        "n_success": int(ok.sum()),
        "time_median_s": float(np.median(times)),
        "time_p95_s": float(np.percentile(times, 95)),
        "time_max_s": float(times.max()),
        "time_total_s": float(times.sum()),
    }


def run(n: int = 1000, seed: int = 0) -> dict:
    """Run both solvers on the same targets and return the report."""
    robot = load_panda()
    targets, labels = make_targets(n, seed)
    cfg = IKConfig()
    solve_ik(targets[0], seed=0)  # warm-up (model loading, imports)
    times, ok, pos, ang, restarts, statuses = [], [], [], [], [], []
    for k, target in enumerate(targets):
        t0 = time.perf_counter()
        res = solve_ik(target, seed_q=HOME_Q, seed=seed * 1_000_003 + k, config=cfg)
        times.append(time.perf_counter() - t0)
        good, pe, ae = reached(robot, res.q, target)
        ok.append(good and res.success)
        pos.append(pe), ang.append(ae), restarts.append(res.restarts), statuses.append(res.status)
    b_times, b_ok = [], []
    for target in targets:
        t0 = time.perf_counter()
        q = baseline_dls(robot, target, np.array(HOME_Q))
        b_times.append(time.perf_counter() - t0)
        b_ok.append(reached(robot, q, target)[0])
    times, ok, b_times, b_ok = map(np.asarray, (times, ok, b_times, b_ok))
    labels_arr = np.array(labels)
    ours = _summary(times, ok)
    ours.update({
        "pos_error_max_m": float(np.max(pos)),
        "ang_error_max_deg": float(np.degrees(np.max(ang))),
        "restarts_mean": float(np.mean(restarts)),
        "restarts_max": int(np.max(restarts)),
        "statuses": {s: statuses.count(s) for s in sorted(set(statuses))},
        "per_area_success": {a: float(ok[labels_arr == a].mean()) for a in dict.fromkeys(labels)},
    })
    base = _summary(b_times, b_ok)
    base["per_area_success"] = {a: float(b_ok[labels_arr == a].mean()) for a in dict.fromkeys(labels)}
    return {
        "benchmark": "ik",
        "n_targets": int(n),
        "seed": int(seed),
        "criterion": {"pos_tol_m": POS_TOL_M, "ang_tol_deg": math.degrees(ANG_TOL_RAD)},
        "config": asdict(cfg),
        "solve_ik": ours,
        "baseline_plain_dls": base,
        "ratios": {
            "success_rate": ours["success_rate"] / max(base["success_rate"], 1e-12),
            "time_median": ours["time_median_s"] / base["time_median_s"],
            "time_p95": ours["time_p95_s"] / base["time_p95_s"],
        },
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": os.cpu_count(),
                    "pinocchio": pin.__version__},
        "timestamp": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }


def _print(report: dict) -> None:
    o, b, r = report["solve_ik"], report["baseline_plain_dls"], report["ratios"]
    print(f"IK benchmark: {report['n_targets']} targets (seed {report['seed']}), success = <= 1 mm and <= 0.1 deg")
    print(f"  solve_ik        success {o['success_rate'] * 100:6.2f}%  median {o['time_median_s'] * 1e3:7.2f} ms"
          f"  p95 {o['time_p95_s'] * 1e3:7.2f} ms  max {o['time_max_s'] * 1e3:7.1f} ms"
          f"  restarts mean {o['restarts_mean']:.2f} max {o['restarts_max']}")
    print(f"  baseline DLS    success {b['success_rate'] * 100:6.2f}%  median {b['time_median_s'] * 1e3:7.2f} ms"
          f"  p95 {b['time_p95_s'] * 1e3:7.2f} ms")
    print(f"  ratios (solve_ik / baseline): success {r['success_rate']:.3f}, median time {r['time_median']:.3f},"
          f" p95 time {r['time_p95']:.3f}")
    print(f"  worst errors: {o['pos_error_max_m'] * 1e3:.2e} mm, {o['ang_error_max_deg']:.2e} deg; statuses {o['statuses']}")
    for a, s in o["per_area_success"].items():
        print(f"    {a:<34} solve_ik {s * 100:6.2f}%   baseline {b['per_area_success'][a] * 100:6.2f}%")


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, default=1000, help="number of targets (default 1000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=os.path.join(os.path.dirname(__file__), "results", "ik.json"),
                   help="where to write the JSON report")
    args = p.parse_args(argv)
    if args.n < 4:
        p.error("--n must be >= 4 (one per area)")
    report = run(args.n, args.seed)
    _print(report)
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    tmp = args.json + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(report, fh, indent=2)
    os.replace(tmp, args.json)
    print(f"  wrote {args.json}")
    return report


if __name__ == "__main__":
    main()

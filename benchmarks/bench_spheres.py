"""Benchmark: sphere kinematics and exact mesh distances for one 34-step phase.

Times (median over repeats, same process):
  * ``sphere_positions`` for q (34, 7) — numpy chain FK and the Pinocchio backend — against a
    naive baseline that calls ``robot.points_world`` once per sphere;
  * ``sphere_jacobians`` for (34, 7) — numpy and Pinocchio backends — against per-link
    ``robot.point_jacobians``;
  * the sphere-proxy phase check (``collision.phase_collides``) and the exact coal check of a
    full trajectory against the mirrored ghost (``MeshDistanceChecker.phase_min_distances``),
    convex and mesh geometry.

Usage: ``python benchmarks/bench_spheres.py [--repeats 50] [--json benchmarks/results/spheres.json]``
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

from hybrid_planner.robot.collision import phase_collides
from hybrid_planner.robot.limits import STEPS_PER_PHASE
from hybrid_planner.robot.mesh_distance import MeshDistanceChecker, apply_placement_spheres
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.robot.spheres import load_sphere_model
from hybrid_planner.robot.sphere_kinematics import sphere_jacobians, sphere_positions

from results_file import write_results  # benchmarks/results_file.py (this folder)


def median_ms(fn, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def naive_positions(robot, spheres, Q):
    """Baseline: one ``points_world`` call (one FK pass over the trajectory) per sphere."""
    out = np.empty((len(Q), spheres.n_spheres, 4))
    for s, (link, c, r) in enumerate(zip(spheres.links, spheres.centers_link, spheres.radii)):
        out[:, s, :3] = robot.points_world(Q, link, c[None])[:, 0]
        out[:, s, 3] = r
    return out


def per_link_jacobians(robot, spheres, Q):
    """Baseline: ``robot.point_jacobians`` once per link."""
    out = np.empty((len(Q), spheres.n_spheres, 3, robot.nq))
    for link in spheres.link_names:
        idx = spheres.indices_of(link)
        out[:, idx] = robot.point_jacobians(Q, link, spheres.centers_link[idx])
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--json", default=os.path.join(os.path.dirname(__file__), "results", "spheres.json"))
    args = ap.parse_args(argv)
    robot, spheres = load_panda(), load_sphere_model()
    T = STEPS_PER_PHASE
    q_end = HOME_Q + np.array([0.4, 0.6, 0.0, 0.6, 0.0, 0.0, 0.0])
    Q = np.linspace(HOME_Q, q_end, T)
    G = Q[::-1].copy()  # the ghost's recorded joints
    n = args.repeats

    ref = naive_positions(robot, spheres, Q)
    assert np.allclose(sphere_positions(robot, spheres, Q), ref, atol=1e-12)  # benchmark sanity, not validation
    res: dict = {"steps": T, "n_spheres": spheres.n_spheres, "repeats": n}
    res["positions_numpy_ms"] = median_ms(lambda: sphere_positions(robot, spheres, Q), n)
    res["positions_pinocchio_ms"] = median_ms(lambda: sphere_positions(robot, spheres, Q, backend="pinocchio"), n)
    res["positions_naive_per_sphere_ms"] = median_ms(lambda: naive_positions(robot, spheres, Q), max(3, n // 10))
    res["positions_speedup_vs_naive"] = res["positions_naive_per_sphere_ms"] / res["positions_numpy_ms"]
    res["jacobians_numpy_ms"] = median_ms(lambda: sphere_jacobians(robot, spheres, Q), n)
    res["jacobians_pinocchio_ms"] = median_ms(lambda: sphere_jacobians(robot, spheres, Q, backend="pinocchio"), max(3, n // 5))
    res["jacobians_per_link_baseline_ms"] = median_ms(lambda: per_link_jacobians(robot, spheres, Q), max(3, n // 5))
    res["jacobians_speedup_vs_per_link"] = res["jacobians_per_link_baseline_ms"] / res["jacobians_numpy_ms"]

    def sphere_phase():
        a = sphere_positions(robot, spheres, Q)
        b = apply_placement_spheres(sphere_positions(robot, spheres, G), "mirror_x")
        return phase_collides(a, b)

    res["sphere_phase_check_ms"] = median_ms(sphere_phase, n)
    for geometry in ("convex", "mesh"):
        checker = MeshDistanceChecker(robot, placement="mirror_x", geometry=geometry)
        reps = max(3, n // (5 if geometry == "convex" else 25))
        res[f"mesh_phase_check_{geometry}_ms"] = median_ms(lambda: checker.phase_min_distances(Q, G), reps)
        results = checker.phase_results(Q, G)
        res[f"mesh_phase_pairs_checked_{geometry}"] = int(sum(r.pairs_checked for r in results))
    res["mesh_vs_sphere_phase_ratio_convex"] = res["mesh_phase_check_convex_ms"] / res["sphere_phase_check_ms"]
    res["machine"] = {"python": platform.python_version(), "processor": platform.processor() or platform.machine(),
                      "cpus": os.cpu_count()}

    print(f"sphere_positions (34, 7): numpy {res['positions_numpy_ms']:.3f} ms, pinocchio {res['positions_pinocchio_ms']:.3f} ms, "
          f"naive per-sphere points_world {res['positions_naive_per_sphere_ms']:.2f} ms "
          f"-> {res['positions_speedup_vs_naive']:.0f}x")
    print(f"sphere_jacobians (34, 7): numpy {res['jacobians_numpy_ms']:.3f} ms, pinocchio {res['jacobians_pinocchio_ms']:.2f} ms, "
          f"per-link point_jacobians {res['jacobians_per_link_baseline_ms']:.2f} ms -> {res['jacobians_speedup_vs_per_link']:.0f}x")
    print(f"phase check (34 steps, mirrored ghost): spheres {res['sphere_phase_check_ms']:.3f} ms, "
          f"coal convex {res['mesh_phase_check_convex_ms']:.2f} ms ({res['mesh_phase_pairs_checked_convex']} pair queries), "
          f"coal mesh {res['mesh_phase_check_mesh_ms']:.2f} ms ({res['mesh_phase_pairs_checked_mesh']} pair queries)")
    write_results(res, args.json)
    return res


if __name__ == "__main__":
    main()

"""``hybrid-planner check-ik``: IK and clearances for one episode's targets, on the shipped defaults.

(It was called ``hybrid-planner demo``; that name still runs it, with a deprecation note. The demo of
the library is ``examples/compare_refinement.py``.) Samples an episode's targets in the collision-avoidance scene, solves collision-aware IK for
each, and reports sphere clearances to the ghost Panda standing opposite (sphere proxy and exact
meshes through coal). Deterministic for a given ``--seed``.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

__all__ = ["add_arguments", "run", "check_ik"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0, help="seed for target sampling and IK restarts (default 0)")
    parser.add_argument("--scene", default="collision_avoidance", help="scene name (collision_avoidance, ghost_recording)")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON")


def check_ik(seed: int = 0, scene_name: str = "collision_avoidance") -> dict:
    """Run the check and return its results as a dict (printed by :func:`run`)."""
    import numpy as np

    from .robot import HOME_Q, load_panda
    from .robot.collision import closest_pair
    from .robot.ik import solve_ik
    from .robot.mesh_distance import MeshDistanceChecker
    from .robot.sphere_kinematics import sphere_positions
    from .robot.spheres import load_sphere_model
    from .scenes import get_scene, place_ghost_spheres, sample_episode_targets

    rng = np.random.default_rng(seed)
    robot = load_panda()
    spheres = load_sphere_model("panda")
    scene = get_scene(scene_name)
    targets = sample_episode_targets(scene, rng, robot)
    if scene.has_ghost:
        # the ghost at its home pose, placed opposite (its recorded motion comes with the datasets)
        obstacles = place_ghost_spheres(scene, sphere_positions(robot, spheres, HOME_Q))
        checker = MeshDistanceChecker(robot, robot, placement=scene.ghost_placement)
    else:
        obstacles = scene.static_obstacle_spheres()
        checker = None
    out: dict[str, Any] = {"seed": seed, "scene": scene.name, "n_spheres": spheres.n_spheres, "phases": {}}
    seed_q = np.asarray(HOME_Q)
    for phase, target in targets.items():
        t0 = time.perf_counter()
        res = solve_ik(target, seed_q=seed_q, robot=robot, seed=rng, obstacle_spheres=obstacles)
        own = sphere_positions(robot, spheres, res.q)
        cp = closest_pair(own, obstacles)
        row = {
            "target": np.round(target, 4).tolist(),
            "ik_status": res.status,
            "ik_pos_error_mm": res.pos_error_m * 1e3,
            "ik_ang_error_deg": float(np.degrees(res.ang_error_rad)),
            "ik_time_ms": (time.perf_counter() - t0) * 1e3,
            "q": np.round(res.q, 4).tolist(),
            "sphere_clearance_m": float(cp.distance),
            "closest_spheres": [spheres.links[int(cp.index_a)], int(cp.index_b)],
        }
        if checker is not None:
            row["mesh_distance_m"] = float(checker.distance_to_robot(res.q, HOME_Q).distance)
        out["phases"][phase] = row
        seed_q = res.q
    return out


def run(args: argparse.Namespace) -> int:
    res = check_ik(args.seed, args.scene)
    print(f"hybrid-planner check-ik — scene {res['scene']!r}, seed {res['seed']}, {res['n_spheres']} spheres per Panda")
    print(f"{'phase':8s} {'target (x, y, z) m':>24s} {'IK':>10s} {'err mm':>7s} {'err deg':>8s} {'ms':>6s} "
          f"{'sphere clr m':>12s} {'mesh dist m':>11s}  closest link")
    for phase, r in res["phases"].items():
        xyz = "(" + ", ".join(f"{v:.3f}" for v in r["target"][:3]) + ")"
        mesh = f"{r['mesh_distance_m']:.4f}" if "mesh_distance_m" in r else "-"
        print(f"{phase:8s} {xyz:>24s} {r['ik_status']:>10s} {r['ik_pos_error_mm']:7.3f} {r['ik_ang_error_deg']:8.4f} "
              f"{r['ik_time_ms']:6.1f} {r['sphere_clearance_m']:12.4f} {mesh:>11s}  {r['closest_spheres'][0]}")
    print("sphere clearance: smallest surface distance between the arm's spheres and the ghost's (ghost at home);"
          " mesh dist: the same between the exact collision meshes (coal).")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)
        print(f"wrote {args.json}")
    return 0

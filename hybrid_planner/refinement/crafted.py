"""Crafted colliding refinement problems (for tests and benchmarks, until the eval split exists).

A problem: the Panda moves from :data:`~hybrid_planner.robot.HOME_Q` to the IK solution of a
top-down target in front of it along a minimum-jerk joint path (the proposal); a ghost Panda
standing opposite (the thesis's mirror ``(x, y, z) -> (1 - x, y, z)``) leaves its home, reaches
for the point the Panda's hand passes at a random time ``t_c`` (plus a random offset), and goes
back home, so the proposal collides around ``t_c``. Deterministic for a seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validate import rng_from
from ..robot import HOME_Q, load_panda
from ..robot.ik import solve_ik
from ..robot.limits import PLANNING_LIMITS, STEPS_PER_PHASE
from ..robot.pose import yaw_down_quat
from ..robot.sphere_kinematics import sphere_positions
from ..robot.spheres import load_sphere_model
from ..smoothness import check_limits, min_jerk  # min_jerk: re-exported (tests, benchmarks)

__all__ = ["CraftedProblem", "min_jerk", "crafted_problem", "crafted_problems", "mirror_x"]


@dataclass(frozen=True)
class CraftedProblem:
    """One phase to refine.

    Attributes:
        proposal: (34, 7) rad, minimum-jerk from home to the goal (within the planning limits).
        obstacles: (34, 61, 4) the ghost's world spheres per step.
        target_pose: (7,) the target.  goal_q: (7,) its IK solution (the proposal's last row).
        ghost_q: (34, 7) the ghost's joints (in its own frame).
        seed: the seed that made it.
    """

    proposal: np.ndarray
    obstacles: np.ndarray
    target_pose: np.ndarray
    goal_q: np.ndarray
    ghost_q: np.ndarray
    seed: int


def mirror_x(spheres: np.ndarray) -> np.ndarray:
    """The thesis's ghost placement ``(x, y, z) -> (1 - x, y, z)`` applied to spheres (..., 4)
    (:func:`~hybrid_planner.robot.mesh_distance.apply_placement_spheres`, the one implementation)."""
    from ..robot.mesh_distance import apply_placement_spheres

    return apply_placement_spheres(spheres, "mirror_x")


def crafted_problem(seed: int, *, max_tries: int = 50) -> CraftedProblem:
    """A colliding but collision-free-at-both-ends problem, deterministic for ``seed``."""
    robot, spheres = load_panda(), load_sphere_model("panda")
    rng = rng_from(int(seed))
    T = STEPS_PER_PHASE
    for _ in range(max_tries):
        target = np.concatenate([[rng.uniform(0.35, 0.6), rng.uniform(-0.35, 0.35), rng.uniform(0.15, 0.4)],
                                 yaw_down_quat(rng.uniform(-0.8, 0.8))])
        ik = solve_ik(target, seed_q=HOME_Q, seed=rng)
        if not ik.success:
            continue
        prop = min_jerk(HOME_Q, ik.q, T)
        if not check_limits(prop, PLANNING_LIMITS, rest_start=True, rest_end=True).within:
            continue
        tc = int(rng.integers(10, 24))
        hand = robot.ee_pose(prop[tc])[:3] + rng.normal(0.0, 0.03, 3)
        gt = np.concatenate([[1.0 - hand[0], hand[1], hand[2] + 0.05], yaw_down_quat(rng.uniform(-0.5, 0.5))])
        gik = solve_ik(gt, seed_q=HOME_Q, seed=rng)
        if not gik.success:
            continue
        ghost_q = np.vstack([min_jerk(HOME_Q, gik.q, tc + 1), min_jerk(gik.q, HOME_Q, T - tc)[1:]])
        ghost = mirror_x(sphere_positions(robot, spheres, ghost_q))
        P = sphere_positions(robot, spheres, prop)
        d = np.linalg.norm(P[:, :, None, :3] - ghost[:, None, :, :3], axis=-1) - P[:, :, None, 3] - ghost[:, None, :, 3]
        dmin = d.min(axis=(1, 2))
        if dmin.min() >= 0.0 or dmin[0] < 0.05 or dmin[-1] < 0.05:
            continue
        return CraftedProblem(prop, ghost, target, ik.q, ghost_q, int(seed))
    raise RuntimeError(f"no crafted problem found for seed {seed} in {max_tries} tries")


def crafted_problems(n: int, seed: int = 0) -> list[CraftedProblem]:
    """``n`` problems with seeds ``seed, seed + 1, ...``."""
    return [crafted_problem(seed + i) for i in range(n)]

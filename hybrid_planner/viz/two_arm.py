"""Meshcat view of a two-arm episode (:mod:`hybrid_planner.two_arm`): both Pandas, their paths, who yields.

.. code-block:: python

    from hybrid_planner.two_arm import run_episode, sample_two_arm_tasks
    from hybrid_planner.viz.two_arm import write_two_arm_html
    write_two_arm_html(run_episode(sample_two_arm_tasks(0)), "two_arms.html")

The viewer's episode model has one actuated Panda and a second one placed ``rotate_180``: arm 0 is
drawn as the actuated Panda, arm 1 as the second Panda (its measured joints), both animated. Arm 0's
end-effector path is the ``executed`` path, arm 1's the ``refined`` one (colours of docs/viz.md); the
targets of both arms appear at the steps their phases start, and each step's note says what each arm
did (``task``, ``stop`` — yielding on a verified stop — ``retreat`` — yielding by detour — ``wait``, ...).
Needs Meshcat (extra ``viz``) to write the page; :func:`two_arm_view` alone needs nothing more.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError

if TYPE_CHECKING:
    from ..two_arm.runner import TwoArmRecord
    from .episode import EpisodeView
    from .html import HtmlReport

__all__ = ["two_arm_view", "write_two_arm_html"]


def _world_pose(arm: int, pose: np.ndarray, d: float) -> np.ndarray:
    """A pose in ``arm``'s base frame as a world pose (arm 1: turned by 180 degrees about z, shifted by d)."""
    from ..robot.pose import matrix_to_quat, quat_to_matrix

    if arm == 0:
        return np.array(pose, float)
    R = np.diag([-1.0, -1.0, 1.0]) @ quat_to_matrix(pose[3:])
    q = matrix_to_quat(R)
    q = q if q[0] >= 0 else -q
    return np.r_[d - pose[0], -pose[1], pose[2], q]


def two_arm_view(record: TwoArmRecord, *, title: str | None = None) -> EpisodeView:
    """The :class:`~hybrid_planner.viz.episode.EpisodeView` of a
    :class:`~hybrid_planner.two_arm.runner.TwoArmRecord` (base distance 1 m, the viewer's placement)."""
    from ..robot.mesh_distance import apply_placement
    from ..robot.sphere_kinematics import sphere_positions
    from ..robot.spheres import load_sphere_model
    from ..two_arm.runner import ACTIVITIES
    from .episode import EpisodeView, PathSegment, ee_points

    d = float(record.tasks.base_distance_m)
    if abs(d - 1.0) > 1e-9:
        raise InputError("record", f"the viewer places the second Panda 1 m away; this episode has {d} m")
    from ..robot import load_panda

    robot = load_panda()
    q0, q1 = record.q[:, 0], record.q[:, 1]
    ghost = sphere_positions(robot, load_sphere_model("panda"), q1, check_limits=False)
    ghost[..., :3] = apply_placement(ghost[..., :3], "rotate_180", d)
    start_q = record.tasks.start_q
    assert start_q is not None  # TwoArmTasks fills it in
    tg, steps = [], []
    for p in sorted(record.phases, key=lambda p: p.start):
        t = record.tasks.tasks[p.arm][p.task].target if p.kind == "task" else robot.ee_pose(start_q[p.arm])
        tg.append(_world_pose(p.arm, t, d))
        steps.append(p.start)
    act = record.activity
    notes = [f"arm 0: {ACTIVITIES[act[s, 0]]}, arm 1: {ACTIVITIES[act[s, 1]]}" for s in range(act.shape[0])]
    yields = [s for s in range(act.shape[0]) if ACTIVITIES[act[s, 0]] in ("stop", "retreat")
              or ACTIVITIES[act[s, 1]] in ("stop", "retreat")]
    p1 = apply_placement(ee_points(q1, robot), "rotate_180", d)
    return EpisodeView(
        q=q0, ghost_spheres=ghost, ghost_q=q1, ghost_placement="rotate_180",
        targets=np.array(tg) if tg else None, target_steps=np.array(steps) if tg else None,
        phases=np.ones(q0.shape[0], dtype=int),
        paths={"executed": [PathSegment(ee_points(q0, robot), label="arm 0")],
               "refined": [PathSegment(p1, label="arm 1")]},
        title=title or f"two arms, {record.config.mode}, episode {record.tasks.episode_id}",
        info={"mode": record.config.mode, "steps": record.steps, "finished": record.finished,
              "retreats": list(record.retreats), "steps with a yield": len(yields)},
        step_notes=notes)


def write_two_arm_html(record: TwoArmRecord, path: str | os.PathLike, *, title: str | None = None) -> HtmlReport:
    """Write the self-contained animated page of a two-arm episode (:func:`~hybrid_planner.viz.write_html`)."""
    from .html import write_html

    return write_html(two_arm_view(record, title=title), path)

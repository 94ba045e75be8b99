"""Two real Pandas in one cell, both planned (issue 18): tasks, the coordinator, the closed loop, metrics.

.. code-block:: python

    from hybrid_planner.two_arm import TwoArmPlanner, TwoArmConfig, sample_two_arm_tasks, run_episode

    tasks = sample_two_arm_tasks(0)                       # pick / place / retract for each arm, seeded
    record = run_episode(tasks, TwoArmConfig(mode="coordinated"))   # both arms driven in PyBullet
    print(record.metrics().summary_line())

Modules, one job each: :mod:`~hybrid_planner.two_arm.tasks` (what each arm does, checked),
:mod:`~hybrid_planner.two_arm.coordinator` (:class:`TwoArmPlanner`, :func:`plan_pair`: each arm
planned against the other's committed plan, priority, the conflict and deadlock rule),
:mod:`~hybrid_planner.two_arm.sim` (two actuated Pandas in PyBullet),
:mod:`~hybrid_planner.two_arm.runner` (the closed loop), :mod:`~hybrid_planner.two_arm.metrics`
(collisions between the arms and with the scene, errors, throughput, waiting) and
:mod:`~hybrid_planner.two_arm.experiment` (many episodes, three modes, one table). docs/two_arms.md.
"""

from __future__ import annotations

from .._lazy import lazy_exports

__all__ = ["ArmTask", "TwoArmTasks", "sample_two_arm_tasks", "validate_tasks", "task_order", "BasesTooCloseError",
           "TargetOutOfReachError", "TaskOrderError", "TwoArmConfig", "TwoArmPlanner", "plan_pair", "priority_order",
           "PairResult", "ArmPlan", "MODES", "TwoPandaSim", "run_episode", "TwoArmRecord", "TwoArmMetrics",
           "episode_metrics", "summarize", "run_experiment"]

_WHERE = {
    **{n: "tasks" for n in ("ArmTask", "TwoArmTasks", "sample_two_arm_tasks", "validate_tasks", "task_order",
                            "BasesTooCloseError", "TargetOutOfReachError", "TaskOrderError")},
    **{n: "coordinator" for n in ("TwoArmConfig", "TwoArmPlanner", "plan_pair", "priority_order", "PairResult",
                                  "ArmPlan", "MODES")},
    "TwoPandaSim": "sim", "run_episode": "runner", "TwoArmRecord": "runner",
    "TwoArmMetrics": "metrics", "episode_metrics": "metrics", "summarize": "metrics",
    "run_experiment": "experiment",
}


__getattr__, __dir__ = lazy_exports(__name__, _WHERE, __all__, globals())

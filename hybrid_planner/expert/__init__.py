"""The expert optimiser that generates the datasets (stands in for cuRobo)."""

from .optimizer import (
                        EXPERT_STATUSES,
                        OBSTACLE_MODES,
                        ExpertConfig,
                        ExpertResult,
                        min_clearance_profile,
                        obstacle_schedule,
                        plan_joint_goal,
                        plan_phase,
)

__all__ = ["EXPERT_STATUSES", "OBSTACLE_MODES", "ExpertConfig", "ExpertResult", "min_clearance_profile",
           "obstacle_schedule", "plan_joint_goal", "plan_phase"]

"""hybrid_planner: collision-free motion planning of a Franka Panda beside a second, moving Panda."""

from .errors import (
    HybridPlannerError,
    InputError,
    NonFiniteError,
    OptionalDependencyError,
    OutOfRangeError,
    QuaternionError,
    ShapeError,
    UnknownNameError,
)
from .limits import DATASHEET_LIMITS, DT, PLANNING_LIMITS, STEPS_PER_PHASE, JointLimits
from .robot import EE_FRAME, HOME_Q, RobotModel, load_panda

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "HybridPlannerError", "InputError", "NonFiniteError", "OptionalDependencyError", "OutOfRangeError",
    "QuaternionError", "ShapeError", "UnknownNameError",
    "DATASHEET_LIMITS", "PLANNING_LIMITS", "DT", "STEPS_PER_PHASE", "JointLimits",
    "EE_FRAME", "HOME_Q", "RobotModel", "load_panda",
]

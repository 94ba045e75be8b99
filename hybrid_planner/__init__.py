"""hybrid_planner: collision-free motion planning of a Franka Panda beside a second, moving Panda."""

from .errors import (
    CapExceededError,
    DeviceUnavailableError,
    FileFormatError,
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
from .refine import Certificate, RefineConfig, RefineResult, SafetyAssumption, build_refinement_qp, certify, refine
from .forecast import make_forecast
from .planner import LinearInterpolationPolicy, Observation, Planner, PlanResult, PolicyNotAvailableError, plan

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "HybridPlannerError", "InputError", "NonFiniteError", "OptionalDependencyError", "OutOfRangeError",
    "QuaternionError", "ShapeError", "UnknownNameError", "CapExceededError", "FileFormatError",
    "DeviceUnavailableError",
    "DATASHEET_LIMITS", "PLANNING_LIMITS", "DT", "STEPS_PER_PHASE", "JointLimits",
    "EE_FRAME", "HOME_Q", "RobotModel", "load_panda",
    "refine", "build_refinement_qp", "certify", "RefineConfig", "RefineResult", "Certificate", "SafetyAssumption",
    "make_forecast",
    "plan", "Planner", "Observation", "PlanResult", "LinearInterpolationPolicy", "PolicyNotAvailableError",
]

"""hybrid_planner: collision-free motion planning of a Franka Panda beside a second, moving Panda."""

import sys
import types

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
from .robot.limits import DATASHEET_LIMITS, DT, PLANNING_LIMITS, STEPS_PER_PHASE, JointLimits

__version__ = "0.1.0"

# The heavy layers (Pinocchio, the refinement with scipy and numba, the planner) load on first use
# (PEP 562), so that ``import hybrid_planner`` and ``hybrid-planner --help`` stay fast; ``from
# hybrid_planner import Planner`` works as usual.
_LAZY = {
    "EE_FRAME": "robot", "HOME_Q": "robot", "RobotModel": "robot", "load_panda": "robot",
    "Certificate": "refine", "RefineConfig": "refine", "RefineResult": "refine", "SafetyAssumption": "refine",
    "build_refinement_qp": "refine", "certify": "refine", "refine": "refine",
    "make_forecast": "forecast",
    "LinearInterpolationPolicy": "planner", "Observation": "planner", "Planner": "planner", "PlanResult": "planner",
    "PolicyNotAvailableError": "planner", "plan": "planner", "MonitorResult": "planner",
    "Policy": "policy_api", "Proposal": "policy_api",
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'hybrid_planner' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


class _Package(types.ModuleType):
    """The package module: importing the submodule ``hybrid_planner.refine`` must not replace the
    public function ``hybrid_planner.refine`` (the eager ``from .refine import refine`` of old kept
    the function too)."""

    def __setattr__(self, name, value):
        if name == "refine" and isinstance(value, types.ModuleType):
            value = value.refine
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


__all__ = [
    "__version__",
    "HybridPlannerError", "InputError", "NonFiniteError", "OptionalDependencyError", "OutOfRangeError",
    "QuaternionError", "ShapeError", "UnknownNameError", "CapExceededError", "FileFormatError",
    "DeviceUnavailableError",
    "DATASHEET_LIMITS", "PLANNING_LIMITS", "DT", "STEPS_PER_PHASE", "JointLimits",
    "EE_FRAME", "HOME_Q", "RobotModel", "load_panda",
    "refine", "build_refinement_qp", "certify", "RefineConfig", "RefineResult", "Certificate", "SafetyAssumption",
    "make_forecast",
    "plan", "Planner", "Observation", "PlanResult", "MonitorResult", "LinearInterpolationPolicy", "PolicyNotAvailableError",
    "Policy", "Proposal",
]

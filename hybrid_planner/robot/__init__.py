"""The robot layer: the Panda model and everything that is a property of the robot.

=======================  ==================================================================
``model``                :class:`RobotModel` (Pinocchio), :func:`load_panda`, ``HOME_Q``, ``EE_FRAME``
``limits``               joint limits (:data:`DATASHEET_LIMITS`, :data:`PLANNING_LIMITS`), ``DT``
``pose``                 poses (x, y, z, w, i, j, k), quaternions, pose errors
``spheres``              the collision-sphere model (:class:`SphereModel`) and its loading
``sphere_kinematics``    batched sphere centres and Jacobians (numpy / Pinocchio)
``fast_kinematics``      the same, compiled (numba, extra ``fast``)
``collision``            sphere-sphere distances and collision tests (numpy)
``meshes``               the collision meshes in link frames (trimesh)
``mesh_distance``        exact mesh distances through coal; the ghost placement
``ik``                   inverse kinematics (damped least squares)
``sphere_fit``           fitting spheres to the meshes (offline) and its command line
=======================  ==================================================================

``from hybrid_planner.robot import RobotModel, load_panda, HOME_Q, EE_FRAME, ...`` keeps working:
the names of :mod:`hybrid_planner.robot.model` load on first use (PEP 562), so that importing
``hybrid_planner.robot.limits`` (numpy only) does not load Pinocchio.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .model import (
        EE_FRAME,
        HOME_Q,
        PANDA_COLLISION_LINKS,
        RobotModel,
        load_panda,
        panda_package_dir,
        panda_urdf_path,
    )

__all__ = ["RobotModel", "panda_urdf_path", "panda_package_dir", "load_panda", "EE_FRAME", "HOME_Q",
           "PANDA_COLLISION_LINKS"]


def __getattr__(name: str) -> Any:
    if name not in __all__:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from . import model

    value = getattr(model, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

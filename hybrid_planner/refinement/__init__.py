"""QP refinement internals: config, geometry, QP builder, certificate, SCP loop.

The public entry point is :mod:`hybrid_planner.refine`.
"""

from .certificate import Certificate
from .config import REFINE_STATUSES, TARGET_MODES, RefineConfig, RefineResult
from .qp import Linearization, RefinementQP
from .scp import Refiner, build_refinement_qp, certify, get_refiner, refine

__all__ = ["Certificate", "REFINE_STATUSES", "TARGET_MODES", "RefineConfig", "RefineResult", "Linearization",
           "RefinementQP", "Refiner", "build_refinement_qp", "certify", "get_refiner", "refine"]

"""QP refinement of a proposed trajectory: collision-free under the sphere model, within limits, on target.

``refine(proposal, obstacles, ...)`` runs sequential convex programming around a (34, 7) joint
proposal with OSQP through its own API (set up once per problem shape, updated in place,
warm-started); ``build_refinement_qp(...)`` returns the QP of one iteration for inspection;
``certify(...)`` checks any trajectory independently of any solver. See docs/refinement.md.

Example::

    from hybrid_planner.refine import refine, RefineConfig
    res = refine(proposal, ghost_forecast, target_pose=target, config=RefineConfig(margin_m=0.02))
    if res.certified:
        execute(res.q)
    else:
        print(res.status, res.message)   # res.q is the best iterate, flagged
"""

from .refinement.certificate import Certificate, SafetyAssumption
from .refinement.config import REFINE_STATUSES, TARGET_MODES, RefineConfig, RefineResult
from .refinement.qp import Linearization, RefinementQP
from .refinement.scp import MAX_OBSTACLE_SPHERES, Refiner, build_refinement_qp, certify, get_refiner, refine
from .solvers import SOLVER_CHOICES

__all__ = ["refine", "build_refinement_qp", "certify", "Refiner", "get_refiner", "RefineConfig", "RefineResult",
           "Certificate", "SafetyAssumption", "RefinementQP", "Linearization", "REFINE_STATUSES", "TARGET_MODES", "SOLVER_CHOICES",
           "MAX_OBSTACLE_SPHERES"]

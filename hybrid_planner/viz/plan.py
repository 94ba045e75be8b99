"""Debug one's own ``plan()`` call: the observation and its :class:`~hybrid_planner.planner.PlanResult`
in Meshcat (live) or as one self-contained page.

.. code-block:: python

    from hybrid_planner import Observation, Planner
    from hybrid_planner.viz import show_plan

    result = Planner().plan(obs)
    show_plan(obs, result, html="plan.html")      # the page: opens offline
    viewer = show_plan(obs, result)               # live Meshcat on 127.0.0.1; viewer.url, viewer.close()

What is drawn, over the phase's 34 steps (animated; the page's keys step through it):

* the arm moving along the plan (``result.q``: rows ``0..t`` executed, then planned);
* the executed rows (blue), the proposal (orange, ``result.proposal``) and the refined plan (green)
  as end-effector trails;
* the other arm as spheres: purple at the steps that were seen (``0..t``), pink at the forecast steps
  (``result.obstacles``: what the plan was made against), with red highlights where the plan's spheres
  intersect them;
* the target frame;
* in the page's panel: the verdict (``result.status``, certified / safe, the certificate's assumption
  ``result.certificate.assumption``, least clearance, target error, what was not met, the time per
  stage), a chart of the least clearance per step of the proposal and of the plan with the margin, and
  per step whether it was executed, is certified (inside the horizon) or lies beyond it.

The live viewer uses Meshcat's own page (no panel): ``print(result)`` gives the same verdict.
Needs the ``viz`` extra (``pip install 'hybrid-planner[viz]'``); without it
:class:`~hybrid_planner.errors.OptionalDependencyError` says so.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError, OptionalDependencyError, ShapeError
from ..robot.limits import N_JOINTS, STEPS_PER_PHASE
from .episode import EpisodeView, PathSegment, ee_points

if TYPE_CHECKING:
    from ..observation import Observation
    from ..planner import PlanResult
    from ..robot.model import RobotModel
    from ..robot.spheres import SphereModel
    from .html import HtmlReport
    from .live import LiveViewer
    from .scene import Scene, SceneOptions

__all__ = ["plan_view", "plan_scene", "show_plan"]


def _require_viz():
    try:
        import meshcat  # noqa: F401
        import umsgpack  # noqa: F401
    except ImportError:
        raise OptionalDependencyError("meshcat", "viz") from None


def _check(obs, result):
    from ..planner import Observation, PlanResult

    if not isinstance(obs, Observation):
        raise InputError("obs", f"expected the Observation that was planned from, got {type(obs).__name__}")
    if not isinstance(result, PlanResult):
        raise InputError("result", f"expected a PlanResult (what Planner.plan returns), got {type(result).__name__}")
    q = np.asarray(result.q, dtype=float)
    if q.ndim != 2 or q.shape[1] != N_JOINTS or q.shape[0] != STEPS_PER_PHASE:
        raise ShapeError("result.q", f"expected ({STEPS_PER_PHASE}, {N_JOINTS}) joints, got {q.shape}")
    n = obs.t + 1
    if not np.allclose(q[:n], obs.joints, atol=1e-6):
        raise InputError("result", f"was not planned from this observation: its rows 0..{obs.t} differ from "
                                   f"obs.joints (pass the Observation given to plan())")
    ob = np.asarray(result.obstacles, dtype=float)
    if ob.ndim != 3 or ob.shape[0] != STEPS_PER_PHASE or ob.shape[2] != 4:
        raise ShapeError("result.obstacles", f"expected ({STEPS_PER_PHASE}, N, 4) spheres, got {ob.shape}")
    return q, ob


def _clearance(q: np.ndarray, obstacles: np.ndarray, robot, spheres) -> np.ndarray:
    """(T,) least signed distance (m) of the arm's spheres at each row of ``q`` to that row's obstacles."""
    from ..robot.collision import signed_distances
    from ..robot.sphere_kinematics import sphere_positions

    R = sphere_positions(robot, spheres, q, check_limits=False)  # (T, S, 4)
    return np.array([signed_distances(R[t], obstacles[t]).min() for t in range(q.shape[0])])


def _yes(b) -> str:
    return "yes" if b else "no"


def plan_view(obs: Observation, result: PlanResult, *, robot: RobotModel | None = None,
              sphere_model: SphereModel | None = None) -> EpisodeView:
    """The :class:`EpisodeView` of a ``plan()`` call, the arrays :func:`plan_scene` draws.

    Its ``min_clearance`` is to the other arm's drawn spheres; the scene's per-step clearance (and the
    chart) is to every sphere the plan was made against (``result.obstacles``).

    Args:
        obs: the :class:`~hybrid_planner.planner.Observation` given to ``plan()``.
        result: the :class:`~hybrid_planner.planner.PlanResult` it returned.
        robot, sphere_model: the arm's model and spheres (default: the shipped Panda and its 61 spheres).

    Raises:
        InputError: ``obs`` / ``result`` of the wrong type, or ``result`` planned from another observation.
        ShapeError: ``result`` with arrays of the wrong shape.
    """
    from ..robot import load_panda
    from ..robot.spheres import load_sphere_model

    q, ob = _check(obs, result)
    robot = robot or load_panda()
    spheres = sphere_model or load_sphere_model("panda")
    t = int(obs.t)
    n_ghost = obs.ghost_spheres.shape[1]
    # the other arm's spheres; further columns (copies held after the phase, spheres grown along arcs,
    # static obstacles) count in the clearances but are not drawn
    ghost = ob[:, :n_ghost] if ob.shape[1] >= n_ghost else ob
    cert = result.certificate
    a = None if cert is None else cert.assumption
    last = STEPS_PER_PHASE - 1 if a is None else int(a.last_step)

    plan_c = _clearance(q, ob, robot, spheres)
    curves = {"refined": plan_c}
    paths = {"executed": [PathSegment(ee_points(obs.joints, robot), label=f"executed, steps 0..{t}")],
             "refined": [PathSegment(ee_points(q[t:], robot), label="plan")]}
    prop_c = None
    if result.proposal is not None:
        prop = np.asarray(result.proposal, dtype=float)
        if prop.shape == q.shape and np.all(np.isfinite(prop)):
            paths["proposal"] = [PathSegment(ee_points(prop[t:], robot), label="proposal")]
            prop_c = _clearance(prop, ob, robot, spheres)
            curves["proposal"] = prop_c

    step_notes = []
    for s in range(STEPS_PER_PHASE):
        if s <= t:
            where = "executed; the other arm as seen"
        elif s <= last:
            where = f"planned, inside the certified horizon; the other arm: {result.forecast or 'forecast'} forecast"
        else:
            where = f"planned, beyond the certified horizon (steps {t}..{last}); replanned before it runs"
        step_notes.append(where + ("" if prop_c is None or s <= t else
                                   f" · the proposal's clearance {100 * prop_c[s]:.1f} cm"))

    notes = [f"status: {result.status} · certified: {_yes(result.certified)} · safe: {_yes(result.safe)}",
             f"forecast: {result.forecast or '-'} · plan at step {t} of {STEPS_PER_PHASE - 1}"
             + (f" · chosen proposal {result.candidate}" if result.candidate else "")]
    if cert is None:
        notes.append("no certificate (no finite proposal)")
    else:
        notes += cert.summary_lines()
    tm = result.timings or {}
    if tm:
        parts = ", ".join(f"{k[:-2]} {1e3 * v:.1f}" for k, v in tm.items() if k != "total_s" and v)
        notes.append(f"time (ms): {parts}" + (f"; total {1e3 * tm['total_s']:.1f}" if "total_s" in tm else "")
                     + (" (out of time)" if result.out_of_time else ""))
    if result.message:
        notes.append("message: " + result.message)

    return EpisodeView(
        q=q, ghost_spheres=ghost, ghost_forecast_from=min(t + 1, STEPS_PER_PHASE), targets=obs.target[None],
        target_steps=np.array([0]), phases=np.ones(STEPS_PER_PHASE, dtype=int), paths=paths, title=f"plan() at step {t}: {result.status}", info={"forecast": result.forecast or "-",
                                                             "certified": _yes(result.certified)},
        notes=notes, step_notes=step_notes, clearance_curves=curves,
        clearance_margin=None if a is None else float(a.margin_m),
        clearance_window=None if a is None else (min(t, last), last))


def plan_scene(obs: Observation, result: PlanResult, options: SceneOptions | None = None, *,
               robot: RobotModel | None = None, sphere_model: SphereModel | None = None) -> Scene:
    """The :class:`~hybrid_planner.viz.Scene` of a ``plan()`` call (what :func:`show_plan` writes or
    serves): :func:`plan_view`, built, with each step's least clearance taken against every sphere the
    plan was made against (``result.obstacles``, as the certificate does)."""
    _require_viz()
    from .scene import build_scene

    view = plan_view(obs, result, robot=robot, sphere_model=sphere_model)
    scene = build_scene(view, options, robot=robot)
    for t, c in enumerate(view.clearance_curves["refined"]):
        scene.steps[t]["clearance"] = None if not np.isfinite(c) else round(float(c), 4)
    return scene


def show_plan(obs: Observation, result: PlanResult, *, html: str | os.PathLike | None = None, port: int | None = None,
              zmq_port: int | None = None, open_browser: bool = False, options: SceneOptions | None = None,
              robot: RobotModel | None = None, sphere_model: SphereModel | None = None) -> HtmlReport | LiveViewer:
    """Show a ``plan()`` call: live in Meshcat, or as a standalone page with ``html="page.html"``.

    Args:
        obs: the :class:`~hybrid_planner.planner.Observation` given to ``plan()``.
        result: the :class:`~hybrid_planner.planner.PlanResult` it returned.
        html: write a self-contained animated page there instead of serving (folders are created).
        port, zmq_port, open_browser: the live viewer's ports on 127.0.0.1 (default: the first free) and
            whether to open a browser (see :func:`~hybrid_planner.viz.serve`).
        options: a :class:`~hybrid_planner.viz.SceneOptions` (default: everything).
        robot, sphere_model: as in :func:`plan_view`.

    Returns:
        With ``html``: the :class:`~hybrid_planner.viz.HtmlReport` (path, bytes, seconds, scene). Live:
        the running :class:`~hybrid_planner.viz.LiveViewer` (``.url``; ``close()`` or a ``with`` block stops it).

    Raises:
        OptionalDependencyError: Meshcat is not installed (``pip install 'hybrid-planner[viz]'``).
        InputError, ShapeError: see :func:`plan_view`; ``html`` not a path.
    """
    _require_viz()
    if html is not None and not isinstance(html, (str, os.PathLike)):
        raise InputError("html", f"expected a file path (str or os.PathLike) or None, got {type(html).__name__}")
    if html is not None and not os.fspath(html):
        raise InputError("html", "expected a file path, got an empty string")
    scene = plan_scene(obs, result, options, robot=robot, sphere_model=sphere_model)
    if html is not None:
        from .html import write_html

        return write_html(scene, html)
    from .live import serve

    return serve(scene, port=port, zmq_port=zmq_port, open_browser=open_browser)

"""Between two replans: is the plan being executed still clear under what the other arm did since?

A plan's certificate holds *if the other arm moves as the forecast said* (its
:class:`~hybrid_planner.refine.SafetyAssumption`). The executor runs the plan for several steps
(8 in the thesis's protocol) before it replans; meanwhile the other arm keeps moving, and where it
leaves the forecast the certificate no longer proves anything. :meth:`Planner.monitor
<hybrid_planner.planner.Planner.monitor>` answers, at any step between two replans, whether the
rest of the steps the plan's certificate covers are still clear — against a *new* forecast made from
the observation of this step, with the same margins. When they are not, the loop should replan at
once (the evaluation's executor does: ``EvalConfig(monitor=True)``).

The check costs one forecast and one certificate (a few ms: no search, no QP), so a loop can afford
it at every control step.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["MonitorResult"]


@dataclass(frozen=True)
class MonitorResult:
    """The verdict of :meth:`Planner.monitor <hybrid_planner.planner.Planner.monitor>`.

    Attributes:
        clear: the plan's remaining covered steps keep ``margin_m`` at the samples and ``path_margin_m``
            proven between them from every obstacle sphere of the new forecast (True also when no covered
            step is left to check).
        step: the phase step of the observation (the plan's rows up to it are taken as executed): the
            first step checked.
        last_step: the last step checked (the last step the plan's certificate covered); ``last_step <=
            step`` when nothing was left.
        min_clearance_m: least clearance at the samples under the new forecast (m; +inf when nothing was checked).
        forecast: the forecast the new obstacles came from (as ``PlanResult.forecast``).
        margin_m, path_margin_m: the margins checked (the refinement's, as in the plan's certificate).
        timings: seconds: ``forecast_s``, ``check_s``, ``total_s``.
    """

    clear: bool
    step: int
    last_step: int
    min_clearance_m: float
    forecast: str
    margin_m: float
    path_margin_m: float
    timings: dict

    def __str__(self) -> str:
        if self.last_step <= self.step:
            return f"step {self.step}: nothing left to check (the plan's certificate ended at step {self.last_step})"
        verdict = "still clear" if self.clear else "NO LONGER CLEAR: replan"
        return (f"step {self.step}: {verdict} over steps {self.step}..{self.last_step} under the "
                f"{self.forecast!r} forecast made now (least clearance {self.min_clearance_m * 100:.2f} cm, "
                f"margin {self.margin_m * 100:.2f} cm; {self.timings['total_s'] * 1e3:.1f} ms)")

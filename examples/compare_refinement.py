"""The demo: the default planner and the shipped diffusion model, raw vs refined, in PyBullet.

Every configuration runs the same evaluation episodes of the collision-avoidance dataset (pick,
place, retract beside a moving second Panda) through the executor of
:mod:`hybrid_planner.evaluation` (replan every 8 steps — a refined plan also checked at every step
between and replanned at once when it is no longer clear, ``EvalConfig(monitor=True)`` — blend after a
replan, 20 physics substeps per step, metrics from the simulated joints). The default run compares

* ``linear+refine(auto)`` — the default planner, ``Planner()`` / ``plan(obs)``: the IK +
  minimum-jerk ("linear") proposal, the QP refinement, the ``auto`` forecast;
* ``linear`` — the same proposal unrefined (the non-learned baseline);
* ``joint-transformer`` and ``joint-transformer+refine(auto)`` — the shipped joint-space transformer
  diffusion model raw and refined, and both refined proposals with the ``library`` forecast (what
  ``auto`` falls back to when the other arm has published no plan),

prints narrow tables (collision-free episodes, final error, planning time; accuracy per phase;
where collisions happen), the targets (met / not met; ``oracle`` rows never count), and a summary
that says what was compared, the headline numbers, what every label means and where the files are.
It writes:

* one run file per configuration (``<out>/<name>.json`` + ``.npz``, docs/evaluation.md);
* the figures (``<out>/figures/``);
* ``<out>/rows.json`` (or ``--json PATH``): one row per configuration (keys ``model``, ``refine``,
  ``forecast``, ``episodes``, ``success_rate``, ``collisions_sphere``, ``collisions_mesh``,
  ``pos_err_cm`` and ``ang_err_deg`` with ``pick``/``place``/``retract``/``avg``,
  ``limit_violations`` with ``vel``/``acc``/``jerk``, ``plan_ms`` with ``median``/``p95``, and
  more). A configuration that cannot run here (no shipped checkpoint) is a row with
  ``"available": false``, its ``reason``, and null metrics — never invented numbers;
* ``<out>/results.md`` (or ``--markdown PATH``): the results page (wide tables, targets, figures).

Usage::

    python examples/compare_refinement.py             # the demo: 6 configurations x 10 episodes, < 3 min
    python examples/compare_refinement.py --ablation  # every model, every forecast (oracle included),
                                                      # blending ablations; 5 episodes (the old default)
    python examples/compare_refinement.py --full      # the ablation on all 101 eval episodes, plus no
                                                      # blending / blending every replan for every model,
                                                      # refined without blending, replanning every step
    python examples/compare_refinement.py --models joint-transformer --forecasts static --episodes 20

Giving ``--models`` or ``--forecasts`` runs the ablation's rows for them (what
``scripts/make_results.sh`` does); the ones not given default to all.
"""

from __future__ import annotations

import argparse
import os
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from hybrid_planner.evaluation import EvalConfig, load_eval_episodes
from hybrid_planner.evaluation.planners import (FORECASTS, MODELS, Unavailable, config_name, make_planner,
                                                set_torch_threads)
from hybrid_planner.evaluation.run import run_config

#: The demo's rows: the shipped diffusion model, the forecasts a user can use, its episodes.
DEMO_MODELS = ("joint-transformer",)
DEMO_FORECASTS = ("auto", "library")
DEMO_EPISODES = 10
#: ``--ablation`` (and ``--models`` / ``--forecasts``): every model and forecast, 5 episodes.
DEFAULT_EPISODES = 5
ALL_FORECASTS = ("auto", "static", "constant_velocity", "library", "oracle")
#: The label of the default planner's row (``Planner()``: linear proposal, refinement, auto forecast).
DEFAULT_PLANNER_LABEL = "linear+refine(auto)"
#: Forecasts that know the future: shown for reference, never counted toward a target.
REFERENCE_FORECASTS = ("oracle",)
#: Width of the printed tables and text.
WIDTH = 120
REPO_ROOT = Path(__file__).resolve().parents[1]
THESIS = {  # thesis tables 4.1 (cm, deg: avg) and 4.2 (success rate)
    "joint-unet": (3.4, 4.52, 0.802), "cartesian-unet": (3.7, 4.56, 0.762),
    "joint-transformer": (2.2, 4.73, 0.881), "cartesian-transformer": (1.5, 2.22, 0.822),
}
TARGETS = {"refined_success": 0.99, "refined_pos_err_mm": 5.0, "raw_success": 0.881}
NULL_METRICS = ("episodes", "success_rate", "collisions_sphere", "collisions_mesh", "pos_err_cm", "ang_err_deg",
                "limit_violations", "plan_ms")


def configurations(models, forecasts, *, full: bool, ablation: bool = True) -> list[dict]:
    """The rows to run, in table order: the baseline and each model raw and refined with each forecast;
    with ``ablation`` also the expert reference first and the blending ablation (of the baseline and
    the joint transformer, ``full``: of every model), with ``full`` also refined without blending and
    replanning every step."""
    def row(m, refine=False, forecast=None, blend=True, replan_every=8, blend_smooth=False):
        return dict(model=m, refine=refine, forecast=forecast, blend=blend, replan_every=replan_every,
                    blend_smooth=blend_smooth)

    rows = [row("expert")] if (ablation or full) else []
    for m in ("linear",) + tuple(models):
        rows.append(row(m))
        rows += [row(m, True, f) for f in forecasts]
    if not (ablation or full):
        return rows
    # blending ablation (thesis fig. 4.8): raw proposals switch plans hardest
    abl = ("linear",) + (tuple(models) if full else tuple(m for m in models if m == "joint-transformer"))
    rows += [row(m, blend=False) for m in abl]
    rows += [row(m, blend_smooth=True) for m in abl]
    if full:
        rows += [row(m, True, forecasts[0], blend=False) for m in ("linear",) + tuple(models)]
        # replanning every step: what a forecast that only has to hold for 0.1 s buys
        rows += [row(m, True, f, replan_every=1) for m in ("linear",) + tuple(m for m in models if m == "joint-transformer")
                 for f in forecasts if f != "oracle"]
    return rows


def is_reference(row) -> bool:
    """A row that is a reference, not a planner a user can run: the expert, or a forecast that knows
    the future (``oracle``)."""
    return row["model"] == "expert" or (bool(row.get("refine")) and row.get("forecast") in REFERENCE_FORECASTS)


def _fmt_err(row, k):
    if row.get("pos_err_cm") is None:
        return "—"
    pe, ae = row["pos_err_cm"][k], row["ang_err_deg"][k]
    return f"{pe:.3f} cm ({ae:.3f}°)" if pe < 0.1 else f"{pe:.2f} cm ({ae:.2f}°)"


def _label(row):
    return config_name(row["model"], row["refine"], row["forecast"], blend=row.get("blend", True),
                       replan_every=row.get("replan_every", 8), blend_smooth=row.get("blend_smooth", False))


def _blend(r) -> str:
    return "no" if not r.get("blend", True) else ("every replan" if r.get("blend_smooth") else "yes")


def table_accuracy(rows) -> str:
    """Thesis table 4.1 shape (markdown)."""
    out = ["| configuration | refine | forecast | blend | pick | place | retract | avg. |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if not r.get("available", True):
            out.append(f"| {_label(r)} | {'yes' if r['refine'] else 'no'} | {r['forecast'] or '—'} | "
                       f"{_blend(r)} | not available: {r['reason']} | | | |")
            continue
        out.append(f"| {_label(r)} | {'yes' if r['refine'] else 'no'} | {r['forecast'] or '—'} | "
                   f"{_blend(r)} | " + " | ".join(_fmt_err(r, k) for k in ("pick", "place", "retract", "avg")) + " |")
    return "\n".join(out)


def table_success(rows) -> str:
    """Thesis table 4.2 shape plus extra columns (markdown)."""
    out = ["| configuration | episodes | success (spheres) | success (meshes) | collisions spheres / meshes | "
           "violations vel / acc / jerk (cuRobo; at handovers) | jerk viol. (datasheet) | max jerk / 500 | plan ms median / p95 | certified |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if not r.get("available", True):
            out.append(f"| {_label(r)} | — | not available: {r['reason']} | | | | | | | |")
            continue
        E = r["episodes"]
        ok = round(r["success_rate"] * E)
        sm = "—" if r["success_rate_mesh"] is None else f"{100 * r['success_rate_mesh']:.1f} %"
        cm = "—" if r["collisions_mesh"] is None else r["collisions_mesh"]
        lv = r["limit_violations"]
        lb = r.get("limit_violations_at_phase_boundaries") or {}
        cert = "—" if r.get("certified_fraction") is None else f"{100 * r['certified_fraction']:.0f} %"
        pm = r["plan_ms"]
        out.append(f"| {_label(r)} | {E} | 1 − {E - ok}/{E} = {100 * r['success_rate']:.1f} % | {sm} | "
                   f"{r['collisions_sphere']} / {cm} | {lv['vel']} / {lv['acc']} / {lv['jerk']} "
                   f"({lb.get('vel', 0)} / {lb.get('acc', 0)} / {lb.get('jerk', 0)}) | "
                   f"{r['limit_violations_datasheet']['jerk']} | {r['max_ratio']['jerk']:.2f} | "
                   f"{pm['median']:.1f} / {pm['p95']:.1f} | {cert} |")
    return "\n".join(out)


def collision_timing_counts(res) -> list[tuple[int, int, int, int]]:
    """For the sphere model and the exact meshes: (colliding phases, first colliding at the handover
    (step 0), in motion, at the target (steps 32-33))."""
    A = res.arrays
    cells = []
    for key in ("sphere", "mesh"):
        first = A[f"{key}_first_step"][A[f"{key}_collides"]]
        cells.append((len(first), int(np.sum(first == 0)), int(np.sum((first > 0) & (first < 32))),
                      int(np.sum(first >= 32))))
    return cells


def table_collision_timing(results: dict) -> str:
    """Where the colliding phases first collide: at the phase's first row (the handover: the arm still
    where the last phase left it, the ghost one step on), in the last two steps (at the target), or
    in motion; sphere model, and in parentheses exact meshes."""
    out = ["| configuration | colliding phases | at the handover (step 0) | in motion | at the target (steps 32–33) |",
           "|---|---|---|---|---|"]
    for name, res in results.items():
        (n, a, b, c), (nm, am, bm, cm) = collision_timing_counts(res)
        if res.config.mesh_check:
            out.append(f"| {name} | {n} ({nm}) | {a} ({am}) | {b} ({bm}) | {c} ({cm}) |")
        else:
            out.append(f"| {name} | {n} | {a} | {b} | {c} |")
    return "\n".join(out)


def target_checks(rows) -> list[str]:
    """The issue's targets, each measured: met or not. Rows whose forecast knows the future
    (``oracle``) are listed as a reference and never counted as met or not met."""
    ran = [r for r in rows if r.get("available", True)]
    lines = []
    refined = [r for r in ran if r["refine"] and r.get("blend", True)]
    for r in refined:
        both = r["success_rate_both"] if r["success_rate_both"] is not None else r["success_rate"]
        err_mm = 10 * r["pos_err_cm"]["avg"]
        jerk = r["limit_violations"]["jerk"]
        measured = (f"collision-free under both checks {100 * both:.1f} % (target ≥ 99 %), jerk violations {jerk} "
                    f"(target 0), mean final error {err_mm:.2f} mm (target ≤ 5 mm)")
        if is_reference(r):
            lines.append(f"- {_label(r)}: {measured} — knows the future; reference only (not counted)")
            continue
        met = both >= TARGETS["refined_success"] and jerk == 0 and err_mm <= TARGETS["refined_pos_err_mm"]
        lines.append(f"- {_label(r)}: {measured} — **{'met' if met else 'not met'}**")
    raw = [r for r in ran if not r["refine"] and r["model"] in MODELS and r.get("blend", True)
           and not r.get("blend_smooth") and r.get("replan_every", 8) == 8]
    if raw:
        best = max(raw, key=lambda r: r["success_rate"])
        met = best["success_rate"] >= TARGETS["raw_success"]
        lines.append(f"- best raw diffusion model: {best['model']} {100 * best['success_rate']:.1f} % collision-free "
                     f"(target ≥ thesis 88.1 %) — **{'met' if met else 'not met'}**")
    else:
        lines.append("- raw diffusion models: no shipped checkpoint, nothing measured (target ≥ 88.1 % unverified)")
    return lines


# ============================================================================ terminal output (≤ 120 columns)
def _pct(x) -> str:
    return "—" if x is None else f"{100 * x:.1f}"


def _free(r) -> tuple:
    """Collision-free fractions: spheres, meshes (per step), both checks at the physics substeps."""
    both_sub = r.get("success_rate_both_substep")
    if both_sub is None:
        both_sub = r.get("success_rate_both")
    return r["success_rate"], r.get("success_rate_mesh"), both_sub


def _mark(r) -> str:
    return _label(r) + (" *" if is_reference(r) and r["model"] != "expert" else "")


def text_table(header: list[str], body: list[list[str]], align: str) -> str:
    """A plain table: columns padded to their widest cell, ``align`` one of ``l``/``r`` per column."""
    cols = list(zip(*([header] + body))) if body else [[h] for h in header]
    w = [max(len(c) for c in col) for col in cols]

    def fmt(cells):
        return "  ".join(c.ljust(w[i]) if align[i] == "l" else c.rjust(w[i]) for i, c in enumerate(cells)).rstrip()

    out = [fmt(header), "  ".join("-" * x for x in w)]
    out += [fmt(b) for b in body]
    return "\n".join(out)


def text_main(rows) -> str:
    """Collision-free episodes, final error, smoothness, planning time: one line per configuration."""
    header = ["configuration", "episodes", "collision-free %", "final error", "jerk", "plan ms", "certified"]
    sub = ["", "", "spheres / meshes / both@5ms", "cm (avg)", "viol.", "median / p95", "plans"]
    body = []
    for r in rows:
        if not r.get("available", True):
            body.append([_mark(r), "—", f"not available: {r['reason']}"[:40], "", "", "", ""])
            continue
        s, m, b = _free(r)
        pm = r["plan_ms"]
        cert = "—" if r.get("certified_fraction") is None else f"{100 * r['certified_fraction']:.0f} %"
        body.append([_mark(r), str(r["episodes"]), f"{_pct(s)} / {_pct(m)} / {_pct(b)}",
                     f"{r['pos_err_cm']['avg']:.2f}", str(r["limit_violations"]["jerk"]),
                     f"{pm['median']:.1f} / {pm['p95']:.1f}", cert])
    t = text_table(header, [sub] + body, "lrrrrrr")
    lines = t.split("\n")
    return "\n".join([lines[0], lines[2], lines[1]] + lines[3:])  # both header lines above the rule


def text_accuracy(rows) -> str:
    """Final position (angle) error per phase, mean over episodes (thesis table 4.1 shape)."""
    header = ["configuration", "pick", "place", "retract", "avg."]
    body = []
    for r in rows:
        if not r.get("available", True):
            body.append([_mark(r), "not available", "", "", ""])
            continue
        body.append([_mark(r)] + [_fmt_err(r, k) for k in ("pick", "place", "retract", "avg")])
    return text_table(header, body, "lrrrr")


def text_collision_timing(results: dict) -> str:
    """First colliding step of each colliding phase (sphere model; exact meshes in parentheses)."""
    header = ["configuration", "colliding phases", "at the handover (step 0)", "in motion", "at the target (32-33)"]
    body = []
    for name, res in results.items():
        cells = collision_timing_counts(res)
        mesh = res.config.mesh_check
        body.append([name + (" *" if res.refine and res.forecast in REFERENCE_FORECASTS else "")]
                    + [f"{a} ({b})" if mesh else str(a) for a, b in zip(cells[0], cells[1])])
    return text_table(header, body, "lrrrr")


def text_targets(rows) -> str:
    """:func:`target_checks` for the terminal: no markdown, wrapped."""
    return "\n".join(wrap(t.replace("**", ""), "") for t in target_checks(rows))


def wrap(text: str, indent: str = "", width: int = WIDTH) -> str:
    return "\n".join(textwrap.wrap(text, width, initial_indent=indent, subsequent_indent=indent + "  ",
                                    break_on_hyphens=False))


#: Every label the output may print, in words (only those that appear are printed).
LABELS = {
    "expert": "the dataset's expert trajectories (an offline optimiser that saw the whole future) played back; "
              "a reference, not a planner",
    "linear": "the non-learned proposal: IK for the target, then a minimum-jerk joint path to it "
              "(LinearInterpolationPolicy); unrefined it is the baseline, refined with auto it is Planner()",
    "joint-transformer": "the shipped diffusion model: transformer denoiser, joint space (thesis best: 88.1 %)",
    "joint-unet": "diffusion model: FiLM U-Net denoiser, joint space",
    "cartesian-unet": "diffusion model: FiLM U-Net denoiser, end-effector (Cartesian) space + IK",
    "cartesian-transformer": "diffusion model: transformer denoiser, end-effector (Cartesian) space + IK",
    "+refine(F)": "the proposal refined by the QP (sphere clearance, joint limits, jerk), within the 90 ms "
                  "deadline, against forecast F of the other arm; a label without it is the raw proposal",
    "auto": "Planner()'s default forecast: the other arm's committed plan when it publishes one, else its "
            "recorded motions (library) when it stands where they can be placed, else bounded",
    "library": "the other arm is assumed to follow one of its recorded motions that fits what was seen",
    "static": "the other arm is assumed to stay where it is now",
    "constant_velocity": "the other arm is assumed to keep its current joint velocity",
    "bounded": "the other arm may do anything within its velocity limits (grown spheres)",
    "oracle": "the true future of the other arm; knows the future; reference only, never counted toward a target",
    "*": "marks a row that knows the future (oracle): reference only",
    "noblend": "no blending after a replan (the new plan replaces the old at once)",
    "blendall": "blending after every replan, as the thesis (default: only after a non-smooth switch)",
    "replan1": "replanning every step instead of every 8",
    "collision-free %": "episodes in which no phase collided with the other arm: under the 61-sphere model "
                        "(spheres), the exact link meshes (meshes), and both, checked at the 5 ms physics "
                        "substeps (both@5ms, the strictest)",
    "final error": "distance of the end effector to the phase's target at the phase's end, mean over phases "
                   "and episodes (cm; angle in degrees)",
    "jerk viol.": "(step, joint) entries of the executed joints over cuRobo's jerk limit (500 rad/s³)",
    "plan ms": "wall time of one plan() call (median / 95th percentile over every replan)",
    "certified": "plan() calls whose plan was certified: collision-free with margin against the forecast, "
                 "within limits, target reached (PlanResult.certified; holds if the forecast is right)",
    "met / not met": "the library's targets: refined ≥ 99 % collision-free under both checks, 0 jerk "
                     "violations, ≤ 5 mm final error; raw diffusion ≥ the thesis's 88.1 %",
}


def _labels_used(rows) -> list[str]:
    names = " ".join(_label(r) for r in rows)
    out = []
    for k in LABELS:
        if k == "+refine(F)":
            if "+refine(" in names:
                out.append(k)
        elif k == "*":
            if any(is_reference(r) and r["model"] != "expert" for r in rows):
                out.append(k)
        elif k in ("collision-free %", "final error", "jerk viol.", "plan ms", "certified", "met / not met"):
            out.append(k)
        elif k in ("auto", "library", "static", "constant_velocity", "bounded", "oracle"):
            if f"({k})" in names:
                out.append(k)
        elif k in ("noblend", "blendall", "replan1"):
            if f"+{k}" in names:
                out.append(k)
        elif any(r["model"] == k for r in rows):
            out.append(k)
    return out


def _headline(r) -> str:
    s, m, b = _free(r)
    return (f"{_pct(b)} % collision-free (both checks @5 ms), final error {r['pos_err_cm']['avg']:.2f} cm, "
            f"plan {r['plan_ms']['median']:.1f} ms median")


def summary_text(rows, *, source: str, n_episodes: int, out: Path, fig_paths: dict, json_path, md_path,
                 wall_s: float, mode: str) -> str:
    """The closing summary for a newcomer: what was compared, the headline numbers, the labels, the files."""
    ran = {_label(r): r for r in rows if r.get("available", True)}
    lines = ["=" * WIDTH, "Summary", "=" * WIDTH]
    what = ("the default planner Planner() (linear proposal + QP refinement + auto forecast) against its raw "
            "proposal, and the shipped joint-transformer diffusion model raw and refined, each refined with the "
            "auto and the library forecast" if mode == "demo" else
            f"{len(rows)} configurations: the expert reference, the baseline and the diffusion models raw and refined "
            "with each forecast" + (", and the blending / replanning ablations" if mode != "demo" else ""))
    lines.append(wrap(f"Compared, in PyBullet closed loop on {n_episodes} eval episodes each (pick, place, retract "
                      f"beside a second Panda that moves): {what}. Source: {source}.", ""))
    lines.append("")
    lines.append("Headline numbers (collision-free: both checks at the 5 ms physics substeps):")
    pick = [(DEFAULT_PLANNER_LABEL, "the default: Planner(), plan(obs)"), ("linear", "its proposal, unrefined"),
            ("joint-transformer+refine(auto)", "the diffusion model, refined"),
            ("joint-transformer", "the diffusion model, raw")]
    chosen = [(ran[label], what) for label, what in pick if label in ran]
    if not chosen:
        chosen = [(r, "") for r in rows if r.get("available", True) and not is_reference(r)][:4]
    body = [[_mark(r), what, f"{_pct(_free(r)[2])} %", f"{r['pos_err_cm']['avg']:.2f} cm", f"{r['plan_ms']['median']:.1f}"]
            for r, what in chosen]
    lines += ["  " + x for x in text_table(["configuration", "what it is", "collision-free", "final error",
                                            "plan ms (median)"], body, "llrrr").split("\n")]
    if DEFAULT_PLANNER_LABEL in ran and "linear" in ran:
        a, b = _free(ran[DEFAULT_PLANNER_LABEL])[2], _free(ran["linear"])[2]
        if a is not None and b is not None:
            lines.append(wrap(f"Refinement takes the same proposal from {_pct(b)} % to {_pct(a)} % collision-free. With "
                              f"{n_episodes} episodes a row's percentage moves in steps of {100 / max(n_episodes, 1):.0f} "
                              f"points: the demo shows the effect, docs/results.md measures it (101 episodes, "
                              f"and held-out sets).", "  "))
    lines.append("")
    lines.append("What the labels mean:")
    for k in _labels_used(rows):
        lines.append(wrap(f"{k}: {LABELS[k]}", "  "))
    lines.append("")
    lines.append("Where the files are:")
    lines.append(wrap(f"run files: {out}/<configuration>.json + .npz, one pair per configuration ({len(ran)}); "
                      f"watch one: hybrid-planner viz --run {out}/{_safe(DEFAULT_PLANNER_LABEL)}.json --html run.html",
                      "  "))
    if fig_paths:
        lines.append(f"  figures:   {Path(next(iter(fig_paths.values()))).parent}/ ("
                     + ", ".join(Path(p).name for p in fig_paths.values()) + ")")
        lines[-1] = wrap(lines[-1].strip(), "  ")
    if md_path:
        lines.append(wrap(f"tables:    {md_path} (the tables above, wider, with the figures)", "  "))
    if json_path:
        lines.append(wrap(f"rows:      {json_path} (one JSON row per configuration)", "  "))
    lines.append("  more:      --ablation (every model and forecast, the expert), --full (all 101 episodes)")
    lines.append("")
    lines.append(wrap(f"Done in {wall_s:.0f} s. {load_note(rows)}", ""))
    return "\n".join(lines)


LOAD_AT_START = os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def load_note(rows) -> str:
    """The machine's load, and what it does to a planner with a deadline."""
    if LOAD_AT_START is None:
        return ""
    cores = os.cpu_count() or 1
    now = os.getloadavg()[0]
    text = f"Load average (1 min) at the start {LOAD_AT_START:.1f}, at the end {now:.1f}, on {cores} cores."
    stops = sum(r.get("plan_calls_fallback_stop") or 0 for r in rows if r.get("available", True) and r.get("refine"))
    if max(LOAD_AT_START, now) > cores:
        text += (" Other work was running: the refinement has a 90 ms deadline per plan() call, so on a loaded "
                 "machine it is cut short more often (fallback stops here: "
                 f"{stops}), and its rows lose collision-free episodes and final accuracy; rerun on an idle machine.")
    elif stops:
        text += f" {stops} refined plan() calls ended in a fallback stop (no safe plan within the deadline)."
    return text


def _safe(label: str) -> str:
    from hybrid_planner.evaluation.run import safe_name

    return safe_name(label)


def make_figures(results: dict, fig_dir: Path, train_targets=None, prefix: str = "results_") -> dict:
    """The comparison's figures; returns name -> path."""
    from hybrid_planner.evaluation import figures

    fig_dir.mkdir(parents=True, exist_ok=True)
    runs = {k: v for k, v in results.items()}
    blend = {k: v for k, v in runs.items()
             if v.config.blend and not v.config.blend_smooth and v.config.replan_every == 8}
    paths = {}
    raw = [v for v in blend.values() if not v.refine]
    refined = [v for v in blend.values() if v.refine]
    # the headline forecast of the figures: the best honest one that ran (library, else static, ...)
    have = {v.forecast for v in refined}
    head = next((f for f in ("auto", "library", "static", "constant_velocity", "oracle") if f in have), None)
    head_refined = [v for v in refined if v.forecast == head]
    # accuracy maps (7 rows at most): the first raw rows and up to 3 refined rows with the headline
    # forecast, so a refined diffusion model is shown next to its raw proposal
    n_ref = min(3, len(head_refined))
    acc = raw[:7 - n_ref] + head_refined[:n_ref]
    paths["accuracy"] = figures.accuracy_maps(acc, fig_dir / f"{prefix}accuracy.png", train_targets=train_targets)
    paths["smoothness_raw"] = figures.smoothness_profiles(raw[:6], fig_dir / f"{prefix}smoothness_raw.png",
                                                          title="Executed smoothness, pick phase: raw proposals vs the expert (thesis fig. 4.6)")
    ref_pick = [v for v in raw if v.model == "expert"] + [v for v in refined if v.forecast == head][:5]
    if len(ref_pick) > 1:
        paths["smoothness_refined"] = figures.smoothness_profiles(
            ref_pick, fig_dir / f"{prefix}smoothness_refined.png",
            title=f"Executed smoothness, pick phase: refined ({head} forecast) vs the expert")
    noblend = [v for v in runs.values() if not v.config.blend and v.config.replan_every == 8 and not v.refine]
    # the blending ablation of the best raw proposal model that has one (the baseline otherwise)
    noblend.sort(key=lambda v: (v.model == "linear", -v.summary["success_rate"]))
    if noblend:
        nb = noblend[0]
        same = [v for v in runs.values() if v.model == nb.model and not v.refine and v.config.replan_every == 8
                and v.config.blend]
        trio = sorted(same, key=lambda v: v.config.blend_smooth, reverse=True) + [nb]
        if len(trio) > 1:
            paths["blending"] = figures.smoothness_profiles(
                trio, fig_dir / f"{prefix}blending.png",
                title=f"{nb.model}: blending every replan (thesis), only non-smooth plans (default), never (fig. 4.8)")
    # joint 4: a refined diffusion model with the headline forecast (the baseline's only without one)
    j4 = next((v for v in head_refined if v.model not in ("expert", "linear")),
              head_refined[0] if head_refined else (raw[-1] if raw else None))
    if j4 is not None:
        paths["joint4"] = figures.joint_smoothness(j4, fig_dir / f"{prefix}joint4.png", joint=3)
    paths["collisions"] = figures.collision_heatmap(list(runs.values()), fig_dir / f"{prefix}collisions.png")
    logd = raw[:3] + [v for v in refined if v.forecast == head][:2]
    paths["log_distance"] = figures.log_distance(logd, fig_dir / f"{prefix}log_distance.png")
    return paths


def repo_relative(text: str) -> str:
    """``text`` with the absolute paths of the package and of the repository written relative to the
    repository root (``hybrid_planner/data/...``): a generated page carries no machine's paths."""
    import hybrid_planner

    pkg = str(Path(hybrid_planner.__file__).resolve().parent)
    return text.replace(pkg + os.sep, "hybrid_planner" + os.sep).replace(str(REPO_ROOT) + os.sep, "")


def markdown_page(rows, fig_paths, md_path: Path, *, source: str, command: str, wall_s: float, cfg: EvalConfig,
                  results: dict | None = None) -> str:
    rel = {k: os.path.relpath(p, md_path.parent) for k, p in fig_paths.items()}
    unavailable = [r for r in rows if not r.get("available", True)]
    in_docs = Path(md_path).resolve().parent == REPO_ROOT / "docs"
    made_by = (f"Generated by `bash scripts/make_results.sh` (which runs `{command}`); do not edit by hand."
               if in_docs else f"Generated by `{command}`.")
    lines = [
        "# Results: closed-loop evaluation in PyBullet",
        "",
        f"{made_by} Method, metrics and the run-file format: "
        + ("[evaluation.md](evaluation.md)." if in_docs else "docs/evaluation.md. Rows marked *reference* are not "
           "planners a user can run (the expert's recordings; the oracle forecast, which knows the future)."),
        "",
        f"- episodes: {source}",
        f"- executor: replan every {cfg.replan_every} steps (plans at steps {', '.join(map(str, cfg.plan_steps))} of "
        f"each 34-step phase{'; refined plans checked at every step between, replanned early when no longer clear' if cfg.monitor else ''}), blending {tuple(round(w, 3) for w in cfg.blend_weights)} after a replan, "
        f"{cfg.substeps} PyBullet substeps of {1e3 * cfg.physics_dt:g} ms per step of {cfg.dt:g} s, position control "
        f"({cfg.command_mode} command interpolation, gains {cfg.resolved_position_gain:g}/{cfg.velocity_gain:g}, "
        f"torque caps 87/12 N m, velocity caps 2.175/2.61 rad/s)",
        f"- ghost: recorded Panda placed by `{cfg.ghost_placement}`, x offset {cfg.ghost_x_offset:g} m; collisions "
        f"against its 61 spheres and its exact link meshes (coal, {cfg.mesh_geometry} hulls)",
        f"- wall time of the runs: {wall_s / 60:.1f} min on this machine (2 shared CPU cores)",
        f"- code: {_code_version(results or {})}",
        "",
        "## Accuracy (thesis table 4.1)",
        "",
        "Final distance (angle) of the end effector to the phase's target, mean over episodes.",
        "",
        table_accuracy(rows),
        "",
        "## Collision-free episodes, smoothness, planning time (thesis table 4.2 plus columns)",
        "",
        "Success: no phase collided (at most one collision counted per phase). Violations: (step, joint) entries "
        "of the executed joints over cuRobo's limits (velocity = datasheet, acceleration 15 (joint 2: 7.5), "
        "jerk 500 rad/s³), over the whole episode with rest before and after; in parentheses those whose finite "
        "difference spans a phase handover (the step between a phase's last row and the next phase's row 0, in which "
        "the arm holds still while the ghost moves on); the datasheet's jerk (3750–10000) is the outer bound. Planning time: wall time of each `plan()` call.",
        "",
        table_success(rows),
        "",
        "## Where the collisions happen",
        "",
        "First colliding step of each colliding phase, sphere model (exact meshes in parentheses). A collision "
        "at step 0 is a handover: the arm still stands where the previous phase ended while the ghost moves on; "
        "one at steps 32–33 happens at the target, where the arm has to be.",
        "",
        table_collision_timing(results or {}),
        "",
        "## Targets (issue #6)",
        "",
        *target_checks(rows),
        "",
    ]
    if unavailable:
        lines += ["## Not measured", "",
                  "These rows did not run here; no numbers are shown for them:", ""]
        lines += [f"- {_label(r)}: {r['reason']}" for r in unavailable]
        lines += [""]
    lines += ["## Thesis, for comparison", "",
              "| model | avg. error | success |", "|---|---|---|"]
    lines += [f"| {m} | {e:.1f} cm ({a:.2f}°) | {100 * s:.1f} % |" for m, (e, a, s) in THESIS.items()]
    lines += ["", "## Figures", ""]
    captions = {
        "accuracy": "Final position error over the pick and place areas (fig. 4.5); blue: target yaw, green: reached yaw.",
        "smoothness_raw": "Per-step max over joints of |v|, |a|, |jerk| of the executed joints, pick phase (fig. 4.6).",
        "smoothness_refined": "The same for the refined configurations (the headline forecast: auto, else library, where it ran).",
        "blending": "With and without blending after a replan (fig. 4.8).",
        "joint4": "Joint 4, pick phase, with datasheet (red) and cuRobo (orange) limits (fig. 4.7).",
        "collisions": "Colliding phases per configuration (fig. 4.9).",
        "log_distance": "Log distance of the end effector to its target over the episode (A.1–A.4).",
    }
    for k, p in rel.items():
        lines += [f"**{captions.get(k, k)}**", "", f"![{k}]({p})", ""]
    text = repo_relative("\n".join(lines))
    md_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.write_text(text)
    return text


def _availability(c) -> str:
    try:
        make_planner(c["model"], refine=c["refine"], forecast=c["forecast"])
    except Unavailable as exc:
        return str(exc)
    return "no run file"


def _code_version(results: dict) -> str:
    import subprocess

    fps = sorted({str(r.extra.get("code_fingerprint")) for r in results.values()})
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10,
                              cwd=Path(__file__).resolve().parent).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        head = ""
    return f"git {head or 'unknown'} when the page was written; code fingerprint of the runs: {', '.join(fps)}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Without --ablation, --full, --models or --forecasts: the demo (6 configurations, "
                                        f"{DEMO_EPISODES} episodes, under 3 min on 2 cores).")
    ap.add_argument("--episodes", type=int, default=None,
                    help=f"evaluation episodes (default: demo {DEMO_EPISODES}, ablation {DEFAULT_EPISODES}, --full all 101)")
    ap.add_argument("--ablation", action="store_true",
                    help="every model and forecast (oracle included) and the blending ablation, 5 episodes")
    ap.add_argument("--full", action="store_true", help="all 101 eval episodes, every row, blending ablations for every model")
    ap.add_argument("--models", nargs="*", default=None, choices=MODELS,
                    help=f"diffusion policies (demo: {' '.join(DEMO_MODELS)}; ablation: all four)")
    ap.add_argument("--forecasts", nargs="*", default=None, choices=FORECASTS,
                    help=f"refinement forecasts (demo: {' '.join(DEMO_FORECASTS)}; ablation: {' '.join(ALL_FORECASTS)}; "
                         "auto: the Planner's default choice)")
    ap.add_argument("--source", default="dataset", choices=("dataset", "synthetic"))
    ap.add_argument("--no-mesh", action="store_true", help="skip the exact-mesh check")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/compare_refinement", help="run files go here")
    ap.add_argument("--figures", default=None, help="figure folder (default <out>/figures)")
    ap.add_argument("--prefix", default="results_", help="figure file prefix")
    ap.add_argument("--json", metavar="PATH", help="write one row per configuration as JSON (default <out>/rows.json)")
    ap.add_argument("--markdown", metavar="PATH", help="write the results page (markdown; default <out>/results.md)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads for the policies (default 1, see docs/policies.md)")
    ap.add_argument("--no-resume", action="store_true", help="re-run configurations whose run file matches")
    ap.add_argument("--from-runs", action="store_true",
                    help="run nothing: rebuild the tables, figures and page from the run files in --out as they are")
    args = ap.parse_args(argv)

    t_start = time.perf_counter()
    mode = "full" if args.full else ("ablation" if args.ablation or args.models is not None or args.forecasts is not None
                                     else "demo")
    models = list(args.models) if args.models is not None else list(DEMO_MODELS if mode == "demo" else MODELS)
    forecasts = (list(args.forecasts) if args.forecasts is not None
                 else list(DEMO_FORECASTS if mode == "demo" else ALL_FORECASTS))
    if models:
        set_torch_threads(args.threads)
    n = None if mode == "full" else (args.episodes or (DEMO_EPISODES if mode == "demo" else DEFAULT_EPISODES))
    if args.full and args.episodes:
        n = args.episodes
    cfg = EvalConfig(mesh_check=not args.no_mesh, seed=args.seed)
    out = Path(args.out)
    json_path = Path(args.json) if args.json else out / "rows.json"
    md_path = Path(args.markdown) if args.markdown else out / "results.md"
    if args.from_runs:
        episodes, source = [], None
    else:
        episodes, source = load_eval_episodes(n, seed=args.seed, config=cfg, prefer=args.source)
        source = repo_relative(source)
        print(f"episodes: {source}", flush=True)
    todo = configurations(models, forecasts, full=mode == "full", ablation=mode != "demo")
    if not args.from_runs:
        print(f"running {len(todo)} configurations on {len(episodes)} episodes each "
              f"({'the demo' if mode == 'demo' else mode}); progress below", flush=True)
    rows, results = [], {}
    for c in todo:
        label = _label(c)
        re = c.get("replan_every", 8)
        if args.from_runs:
            from hybrid_planner.evaluation.run import load_run, safe_name

            js = out / f"{safe_name(label)}.json"
            if not js.is_file():
                reason = "no run file" if c["model"] in ("expert", "linear") else _availability(c)
                rows.append({**c, "name": label, "available": False, "reason": reason, **{k: None for k in NULL_METRICS}})
                continue
            res = load_run(js)
            source = source or repo_relative(res.source)
        else:
            try:
                planner = make_planner(c["model"], refine=c["refine"], forecast=c["forecast"], seed=args.seed,
                                       sphere_model=episodes[0].sphere_model, ghost_placement=cfg.ghost_placement,
                                       ghost_x_offset=cfg.ghost_x_offset)
            except Unavailable as exc:
                print(f"  {label}: not available: {exc}", flush=True)
                rows.append({**c, "name": label, "available": False, "reason": str(exc), **{k: None for k in NULL_METRICS}})
                continue
            run_cfg = cfg.with_(blend=c["blend"], replan_every=re, blend_smooth=c.get("blend_smooth", False),
                                blend_weights=cfg.blend_weights[:max(0, re - 1)])
            warm = getattr(getattr(planner, "planner", None), "warmup", None)
            if callable(warm):  # the cold start (numba kernels, the policy's first sample) is paid here, not
                cold = warm()   # inside the first closed-loop plan() calls and their deadline
                if cold.get("total_s", 0) > 1.0:
                    print(f"  {label}: cold start {cold['total_s']:.1f} s (paid before its episodes: "
                          f"Planner.warmup())", flush=True)
            res = run_config(label, planner, episodes, run_cfg, model=c["model"], refine=c["refine"],
                             forecast=c["forecast"], out_dir=out, resume=not args.no_resume, source=source)
        results[label] = res
        rows.append({**res.summary, "blend": c["blend"], "blend_smooth": c.get("blend_smooth", False),
                     "replan_every": re, "available": True, "run_file": str(res.paths[0]) if res.paths else None})
    wall = time.perf_counter() - t_start
    if args.from_runs:
        wall = sum(r.wall_s for r in results.values())
    n_eps = max((r["episodes"] for r in rows if r.get("available", True)), default=0)

    print()
    print(f"Collision-free episodes, final error, smoothness, planning time ({n_eps} episodes each; "
          "* knows the future: reference only):")
    print(text_main(rows))
    print()
    print("Final position (angle) error per phase, mean over episodes (thesis table 4.1 shape):")
    print(text_accuracy(rows))
    print()
    print("Where the collisions happen: first colliding step of each colliding phase (exact meshes in parentheses):")
    print(text_collision_timing(results))
    print()
    print("Targets (rows marked 'reference only' know the future and are never counted):")
    print(text_targets(rows))

    train = None
    try:
        from hybrid_planner.datasets.storage import load_dataset

        ds = load_dataset("collision_avoidance")
        train = ds.arrays["targets"][ds.split("train")]
    except Exception:
        pass
    fig_dir = Path(args.figures) if args.figures else out / "figures"
    figs = make_figures(results, fig_dir, train_targets=train, prefix=args.prefix) if results else {}
    from hybrid_planner.datasets.storage import write_json_atomic

    write_json_atomic(json_path, rows)
    cmd = "python examples/compare_refinement.py " + " ".join(argv if argv is not None else sys.argv[1:])
    markdown_page(rows, figs, md_path, source=source, command=cmd.strip(), wall_s=wall, cfg=cfg, results=results)
    print()
    print(summary_text(rows, source=source, n_episodes=n_eps, out=out, fig_paths=figs, json_path=json_path,
                       md_path=md_path, wall_s=time.perf_counter() - t_start, mode=mode))
    return 0


if __name__ == "__main__":
    sys.exit(main())

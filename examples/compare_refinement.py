"""Closed-loop ablation in PyBullet: the four diffusion policies raw and QP-refined (with each ghost
forecast), a non-learned baseline proposal, and the expert as a reference.

Every configuration runs the same evaluation episodes through the executor of
:mod:`hybrid_planner.evaluation` (replan every 8 steps, blend after a replan, 20 physics substeps
per step, metrics from the simulated joints). Prints two tables shaped like thesis tables 4.1
(final position / angle error per phase) and 4.2 (collision-free episodes), with extra columns
(exact-mesh collisions, limit violations, planning time), saves the figures, and writes:

* one run file per configuration (``<out>/<name>.json`` + ``.npz``, docs/evaluation.md);
* ``--json PATH``: a list with one row per configuration (keys ``model``, ``refine``, ``forecast``,
  ``episodes``, ``success_rate``, ``collisions_sphere``, ``collisions_mesh``, ``pos_err_cm`` and
  ``ang_err_deg`` with ``pick``/``place``/``retract``/``avg``, ``limit_violations`` with
  ``vel``/``acc``/``jerk``, ``plan_ms`` with ``median``/``p95``, and more). A configuration that
  cannot run here (no shipped checkpoint) is a row with ``"available": false``, its ``reason``,
  and null metrics — never invented numbers;
* ``--markdown PATH``: the results page (tables, targets met or not, figures).

Usage::

    python examples/compare_refinement.py                 # default: 5 eval episodes, every row, a few minutes
    python examples/compare_refinement.py --full          # all 101 eval episodes, every row, plus the ablations:
                                                          # no blending / blending every replan for every model,
                                                          # refined without blending, replanning every step
    python examples/compare_refinement.py --models joint-transformer --forecasts static --episodes 20
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from hybrid_planner.evaluation import EvalConfig, load_eval_episodes
from hybrid_planner.evaluation.planners import (FORECASTS, MODELS, Unavailable, config_name, make_planner,
                                                set_torch_threads)
from hybrid_planner.evaluation.run import run_config

DEFAULT_EPISODES = 5
THESIS = {  # thesis tables 4.1 (cm, deg: avg) and 4.2 (success rate)
    "joint-unet": (3.4, 4.52, 0.802), "cartesian-unet": (3.7, 4.56, 0.762),
    "joint-transformer": (2.2, 4.73, 0.881), "cartesian-transformer": (1.5, 2.22, 0.822),
}
TARGETS = {"refined_success": 0.99, "refined_pos_err_mm": 5.0, "raw_success": 0.881}
NULL_METRICS = ("episodes", "success_rate", "collisions_sphere", "collisions_mesh", "pos_err_cm", "ang_err_deg",
                "limit_violations", "plan_ms")


def configurations(models, forecasts, *, full: bool) -> list[dict]:
    """The rows to run, in table order."""
    def row(m, refine=False, forecast=None, blend=True, replan_every=8, blend_smooth=False):
        return dict(model=m, refine=refine, forecast=forecast, blend=blend, replan_every=replan_every,
                    blend_smooth=blend_smooth)

    rows = [row("expert")]
    for m in ("linear",) + tuple(models):
        rows.append(row(m))
        rows += [row(m, True, f) for f in forecasts]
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


def table_collision_timing(results: dict) -> str:
    """Where the colliding phases first collide: at the phase's first row (the handover: the arm still
    where the last phase left it, the ghost one step on), in the last two steps (at the target), or
    in motion; sphere model, and in parentheses exact meshes."""
    out = ["| configuration | colliding phases | at the handover (step 0) | in motion | at the target (steps 32–33) |",
           "|---|---|---|---|---|"]
    for name, res in results.items():
        A = res.arrays
        cells = []
        for key in ("sphere", "mesh"):
            first = A[f"{key}_first_step"][A[f"{key}_collides"]]
            cells.append((len(first), int(np.sum(first == 0)), int(np.sum((first > 0) & (first < 32))),
                          int(np.sum(first >= 32))))
        (n, a, b, c), (nm, am, bm, cm) = cells
        if res.config.mesh_check:
            out.append(f"| {name} | {n} ({nm}) | {a} ({am}) | {b} ({bm}) | {c} ({cm}) |")
        else:
            out.append(f"| {name} | {n} | {a} | {b} | {c} |")
    return "\n".join(out)


def target_checks(rows) -> list[str]:
    """The issue's targets, each measured: met or not."""
    ran = [r for r in rows if r.get("available", True)]
    lines = []
    refined = [r for r in ran if r["refine"] and r.get("blend", True)]
    for r in refined:
        both = r["success_rate_both"] if r["success_rate_both"] is not None else r["success_rate"]
        err_mm = 10 * r["pos_err_cm"]["avg"]
        jerk = r["limit_violations"]["jerk"]
        met = both >= TARGETS["refined_success"] and jerk == 0 and err_mm <= TARGETS["refined_pos_err_mm"]
        lines.append(f"- {_label(r)}: collision-free under both checks {100 * both:.1f} % (target ≥ 99 %), "
                     f"jerk violations {jerk} (target 0), mean final error {err_mm:.2f} mm (target ≤ 5 mm) — "
                     f"**{'met' if met else 'not met'}**")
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
    head = next((f for f in ("library", "static", "constant_velocity", "oracle") if f in have), None)
    # accuracy maps: the reference, each raw proposal, and the refined rows with the headline forecast
    acc = raw + [v for v in refined if v.forecast == head]
    paths["accuracy"] = figures.accuracy_maps(acc[:7], fig_dir / f"{prefix}accuracy.png", train_targets=train_targets)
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
    j4 = next((v for v in refined if v.forecast == head), raw[-1] if raw else None)
    if j4 is not None:
        paths["joint4"] = figures.joint_smoothness(j4, fig_dir / f"{prefix}joint4.png", joint=3)
    paths["collisions"] = figures.collision_heatmap(list(runs.values()), fig_dir / f"{prefix}collisions.png")
    logd = raw[:3] + [v for v in refined if v.forecast == head][:2]
    paths["log_distance"] = figures.log_distance(logd, fig_dir / f"{prefix}log_distance.png")
    return paths


def markdown_page(rows, fig_paths, md_path: Path, *, source: str, command: str, wall_s: float, cfg: EvalConfig,
                  results: dict | None = None) -> str:
    rel = {k: os.path.relpath(p, md_path.parent) for k, p in fig_paths.items()}
    unavailable = [r for r in rows if not r.get("available", True)]
    lines = [
        "# Results: closed-loop evaluation in PyBullet",
        "",
        "Generated by `bash scripts/make_results.sh` (which runs "
        f"`{command}`); do not edit by hand. Method, metrics and the run-file format: "
        "[evaluation.md](evaluation.md).",
        "",
        f"- episodes: {source}",
        f"- executor: replan every {cfg.replan_every} steps (plans at steps {', '.join(map(str, cfg.plan_steps))} of "
        f"each 34-step phase), blending {tuple(round(w, 3) for w in cfg.blend_weights)} after a replan, "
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
        "smoothness_refined": "The same for the refined configurations (the headline forecast: library where it ran).",
        "blending": "With and without blending after a replan (fig. 4.8).",
        "joint4": "Joint 4, pick phase, with datasheet (red) and cuRobo (orange) limits (fig. 4.7).",
        "collisions": "Colliding phases per configuration (fig. 4.9).",
        "log_distance": "Log distance of the end effector to its target over the episode (A.1–A.4).",
    }
    for k, p in rel.items():
        lines += [f"**{captions.get(k, k)}**", "", f"![{k}]({p})", ""]
    text = "\n".join(lines)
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
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=None, help=f"evaluation episodes (default {DEFAULT_EPISODES}; --full: all)")
    ap.add_argument("--full", action="store_true", help="all 101 eval episodes, every row, blending ablations for every model")
    ap.add_argument("--models", nargs="*", default=list(MODELS), choices=MODELS, help="diffusion policies (default all four)")
    ap.add_argument("--forecasts", nargs="*", default=["auto", "static", "constant_velocity", "library", "oracle"],
                    choices=FORECASTS, help="refinement forecasts (auto: the Planner's default choice)")
    ap.add_argument("--source", default="dataset", choices=("dataset", "synthetic"))
    ap.add_argument("--no-mesh", action="store_true", help="skip the exact-mesh check")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/compare_refinement", help="run files go here")
    ap.add_argument("--figures", default=None, help="figure folder (default <out>/figures)")
    ap.add_argument("--prefix", default="results_", help="figure file prefix")
    ap.add_argument("--json", metavar="PATH", help="write one row per configuration as JSON")
    ap.add_argument("--markdown", metavar="PATH", help="write the results page (markdown)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads for the policies (default 1, see docs/policies.md)")
    ap.add_argument("--no-resume", action="store_true", help="re-run configurations whose run file matches")
    ap.add_argument("--from-runs", action="store_true",
                    help="run nothing: rebuild the tables, figures and page from the run files in --out as they are")
    args = ap.parse_args(argv)

    t_start = time.perf_counter()
    if args.models:
        set_torch_threads(args.threads)
    n = None if args.full else (args.episodes or DEFAULT_EPISODES)
    if args.full and args.episodes:
        n = args.episodes
    cfg = EvalConfig(mesh_check=not args.no_mesh, seed=args.seed)
    out = Path(args.out)
    if args.from_runs:
        episodes, source = [], None
    else:
        episodes, source = load_eval_episodes(n, seed=args.seed, config=cfg, prefer=args.source)
        print(f"episodes: {source}", flush=True)
    rows, results = [], {}
    for c in configurations(args.models, args.forecasts, full=args.full):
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
            source = source or res.source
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
            res = run_config(label, planner, episodes, run_cfg, model=c["model"], refine=c["refine"],
                             forecast=c["forecast"], out_dir=out, resume=not args.no_resume, source=source)
        results[label] = res
        rows.append({**res.summary, "blend": c["blend"], "blend_smooth": c.get("blend_smooth", False),
                     "replan_every": re, "available": True, "run_file": str(res.paths[0]) if res.paths else None})
    wall = time.perf_counter() - t_start
    if args.from_runs:
        wall = sum(r.wall_s for r in results.values())

    print()
    print("Accuracy (thesis table 4.1 shape):")
    print(table_accuracy(rows))
    print()
    print("Collision-free episodes and extras (thesis table 4.2 shape):")
    print(table_success(rows))
    print()
    print("Where the collisions happen (first colliding step; meshes in parentheses):")
    print(table_collision_timing(results))
    print()
    print("Targets:")
    print("\n".join(target_checks(rows)))

    train = None
    try:
        from hybrid_planner.datasets.storage import load_dataset

        ds = load_dataset("collision_avoidance")
        train = ds.arrays["targets"][ds.split("train")]
    except Exception:
        pass
    fig_dir = Path(args.figures) if args.figures else out / "figures"
    figs = make_figures(results, fig_dir, train_targets=train, prefix=args.prefix) if results else {}
    for k, p in figs.items():
        print(f"figure {k}: {p}")
    if args.json:
        from hybrid_planner.datasets.storage import write_json_atomic

        write_json_atomic(args.json, rows)
        print(f"rows: {args.json}")
    if args.markdown:
        cmd = "python examples/compare_refinement.py " + " ".join(argv if argv is not None else sys.argv[1:])
        markdown_page(rows, figs, Path(args.markdown), source=source, command=cmd.strip(), wall_s=wall, cfg=cfg,
                      results=results)
        print(f"results page: {args.markdown}")
    print(f"done in {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The default ``plan(obs)`` in closed loop, on the test split and the fresh sets — the headline numbers.

Runs, in PyBullet through :mod:`hybrid_planner.evaluation` (replan every 8 steps, 20 physics
substeps per step), on the episode sets of the protocol (``docs/evaluation.md`` → Protocol):
``test`` (51 eval episodes no setting was tuned on), ``fresh`` (50 episodes from unseen seeds with
freshly generated ghost recordings, ``mirror_x``) and ``fresh_rotate180`` (the same, ``rotate_180``):

* ``default`` — what ``plan(obs)`` does: the linear proposal (IK goal + minimum-jerk), QP
  refinement, the ``auto`` forecast, the 90 ms deadline with the verified stop, the 8-step receding
  horizon — in the default loop, which also checks the running plan at every step between two
  replans (``Planner.monitor``) and replans at once when it is no longer clear, and while the running
  plan is safe but not certified (a stop, a path short of the target) tries at each of those steps to
  take the phase on to its target (``Planner.resume``; early replans and every resume try count as plan
  calls; the checks are timed apart);
* ``default-no-resume`` — the session-11 loop: monitored, not resumed;
* ``default-no-monitor`` — the same in the thesis's loop (plans only every 8 steps);
* ``default-transformer`` — the same with the shipped joint transformer proposing;
* ``static-before`` — ``plan(obs)`` before this change: the joint transformer, the ``static``
  forecast, no deadline, whole phase;
* ``library-before`` — the safe but slow configuration before: ``library``, no deadline, whole phase;
* ``oracle-check`` — the default with the true future as its forecast: every plan it calls certified
  is checked against the other arm's true motion (the claim "safe if the forecast is right" with a
  right forecast), independently of the certificate; ``oracle-check-no-monitor`` the same in the
  thesis's loop.

Reported per configuration and set: collision-free episodes under the sphere and the exact-mesh
check, at the steps and at the substeps; the mean final position error over the phases whose
target is free at the end (no configuration within the target tolerance clears the true ghost at
the last step by the margin: :func:`~hybrid_planner.refinement.certificate.target_clearance_bound`);
plan-call latency (median, p99, max; t = 0 calls and replans) with the stage split; statuses and
``fallback_stop`` counts. Beside the times, the calibration workload's (``benchmarks/calibration.py``).

    python benchmarks/bench_closed_loop.py                        # everything (18-25 min on 2 cores)
    python benchmarks/bench_closed_loop.py --sets test --configs default --n 5
    python benchmarks/bench_closed_loop.py --markdown docs/results.md   # also rewrite the page's headline section
    python benchmarks/bench_closed_loop.py --markdown docs/results.md --from-json   # only rewrite it from the JSON
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from calibration import calibration_ms  # noqa: E402  (the shared workload)

RESULTS = Path(__file__).resolve().parent / "results"
SETS = ("test", "fresh", "fresh_rotate180")
BEFORE = {"deadline_s": None, "horizon_steps": None, "reachable_steps": 0}
NO_MONITOR = {"monitor": False}  # the thesis's loop: plans only every 8 steps
CONFIGS = {
    # = Planner() (DEFAULT_POLICY is "linear") in the default loop, which checks the running plan at every
    # step between replans (Planner.monitor) and replans at once when it is no longer clear, and resumes a
    # phase that a safe but uncertified plan (a stop) left short (Planner.resume)
    "default": dict(model="linear", forecast="auto", kwargs={}),
    "default-no-resume": dict(model="linear", forecast="auto", kwargs={}, eval={"resume": False}),
    "default-no-monitor": dict(model="linear", forecast="auto", kwargs={}, eval=NO_MONITOR),
    "default-transformer": dict(model="joint-transformer", forecast="auto", kwargs={}),
    "static-before": dict(model="joint-transformer", forecast="static", kwargs=BEFORE, eval=NO_MONITOR),
    "library-before": dict(model="joint-transformer", forecast="library", kwargs=BEFORE, eval=NO_MONITOR),
    "oracle-check": dict(model="linear", forecast="oracle", kwargs={}),
    "oracle-check-no-monitor": dict(model="linear", forecast="oracle", kwargs={}, eval=NO_MONITOR),
}
BEGIN, END = "<!-- bench_closed_loop:begin -->", "<!-- bench_closed_loop:end -->"


def free_targets(episodes, margin_m: float) -> np.ndarray:
    """(E, 3) bool: the phase's target is not provably occupied by the true ghost at its last step."""
    from hybrid_planner.refine import RefineConfig, get_refiner
    from hybrid_planner.refinement.certificate import target_clearance_bound

    r = get_refiner(RefineConfig(margin_m=margin_m))
    out = np.zeros((len(episodes), 3), dtype=bool)
    for e, ep in enumerate(episodes):
        for ph in range(3):
            out[e, ph] = target_clearance_bound(r.geometry, ep.targets[ph], ep.ghost_spheres[ph][-1], r.config) >= margin_m
    return out


def certified_violations(run, episodes, horizon: int | None, path_margin_m: float, placement: str) -> dict:
    """Plans the run called certified that come closer than ``path_margin_m`` to the ghost's *true*
    spheres over the steps their certificate covers, at the steps and 8 samples between them — where
    both arms move as real arms do, joint-linearly (the ghost's spheres from its recorded joints by
    forward kinematics, on their arcs: not the chords the certificate interpolates)."""
    from hybrid_planner.robot.mesh_distance import placement_matrix
    from hybrid_planner.robot import load_panda
    from hybrid_planner.robot.spheres import load_sphere_model
    from hybrid_planner.robot.sphere_kinematics import sphere_positions

    from hybrid_planner.planner import covered_until

    robot, sm = load_panda(), load_sphere_model("panda")
    M = placement_matrix(placement)
    A = run.arrays
    steps = A["plan_steps"]
    n_cert = n_bad = 0
    worst = np.inf
    calls = [(e, ph, int(t), A["plans"][e, ph, k]) for e in range(len(episodes)) for ph in range(3)
             for k, t in enumerate(steps) if bool(A["plan_certified"][e, ph, k] == 1)]
    if "early_index" in A:  # early replans (EvalConfig.monitor)
        calls += [(int(e), int(ph), int(t), A["early_plans"][i]) for i, (e, ph, t) in enumerate(A["early_index"])
                  if A["early_certified"][i] == 1]
    for e, ph, t, plan in calls:
        ep = episodes[e]
        gq = np.asarray(ep.ghost_q[ph], dtype=np.float64)
        n_cert += 1
        q = plan.astype(np.float64)
        until = covered_until(t, horizon)  # the steps the plan's certificate covers
        end = 33 if until is None else until
        a = np.repeat(np.arange(t, end), 9)
        w = np.tile(np.arange(9) / 9.0, end - t)[:, None]
        qs = np.vstack([(1 - w) * q[a] + w * q[a + 1], q[end:end + 1]])
        gs = sphere_positions(robot, sm, np.vstack([(1 - w) * gq[a] + w * gq[a + 1], gq[end:end + 1]]),
                              check_limits=False)
        gs[..., :3] = gs[..., :3] @ M[:3, :3].T + M[:3, 3]
        own = sphere_positions(robot, sm, qs, check_limits=False)
        d = (np.linalg.norm(own[:, :, None, :3] - gs[:, None, :, :3], axis=-1) - own[:, :, None, 3]
             - gs[:, None, :, 3]).min()
        worst = min(worst, float(d))
        n_bad += int(d < path_margin_m - 1e-6)
    return {"certified_plans": n_cert, "violations": n_bad, "min_true_clearance_m": worst}


def latency(run) -> dict:
    A = run.arrays
    ms = A["plan_ms"]
    steps = A["plan_steps"]
    ok = np.isfinite(ms)
    t0 = ok & (steps[None, None, :] == 0)

    def st(x):
        x = x[np.isfinite(x)]
        return {"median": float(np.median(x)), "p99": float(np.percentile(x, 99)), "max": float(x.max()), "calls": int(x.size)}

    early = np.asarray(A["early_ms"], dtype=float) if "early_ms" in A else np.zeros(0)
    if "early_resumed" in A:  # a resumed plan's time is its resume try's, counted with every try below
        early = early[~np.asarray(A["early_resumed"], dtype=bool)]
    tries = np.asarray(A["resume_ms"], dtype=float) if "resume_ms" in A else np.zeros(0)
    between = np.concatenate([early, tries])  # plan calls off the grid: early replans and resume tries
    out = {"all": st(np.concatenate([ms[ok], between])), "t0": st(ms[t0]),
           "replans": st(np.concatenate([ms[ok & ~t0], between])), "stages": run.summary.get("plan_ms_parts", {})}
    if early.size:
        out["early_replans"] = st(early)
    if tries.size:  # planner.resume (EvalConfig.resume): every try, found or not
        out["resume_tries"] = st(tries)
        out["resume_found"] = int(np.asarray(A["resume_found"]).sum())
    mon = np.asarray(A["monitor_ms"], dtype=float) if "monitor_ms" in A else np.zeros(0)
    if mon.size:  # the checks between replans (EvalConfig.monitor): not plan calls, timed apart
        out["monitor"] = st(mon)
    return out


def evaluate(config_name: str, set_name: str, n, out_dir: Path, resume: bool, config: dict | None = None) -> dict:
    """One configuration (a name of :data:`CONFIGS`, or ``config``: ``{model, forecast, kwargs}`` and optionally
    ``refine``, a dict of :class:`~hybrid_planner.refine.RefineConfig` settings) on one set."""
    from hybrid_planner.evaluation.config import EvalConfig
    from hybrid_planner.evaluation.episodes import FRESH_SETS, load_episode_set
    from hybrid_planner.evaluation.planners import config_name as label, make_planner, set_torch_threads
    from hybrid_planner.evaluation.run import run_config
    from hybrid_planner.planner import DEFAULT_HORIZON_STEPS
    from hybrid_planner.refine import RefineConfig

    set_torch_threads(1)
    c = CONFIGS[config_name] if config is None else config
    placement = FRESH_SETS[set_name].placement if set_name in FRESH_SETS else "mirror_x"
    cfg = EvalConfig(ghost_placement=placement, **c.get("eval", {}))
    eps, desc = load_episode_set(set_name, n, cfg, progress=True)
    refine_config = RefineConfig(**c["refine"]) if c.get("refine") else None  # overrides of the refinement's defaults
    planner = make_planner(c["model"], refine=True, forecast=c["forecast"], planner_kwargs=c["kwargs"],
                           refine_config=refine_config, sphere_model=eps[0].sphere_model, ghost_placement=placement)
    name = f"{config_name}:" + label(c["model"], True, c["forecast"],
                                     deadline_s=c["kwargs"].get("deadline_s", "default"),
                                     horizon_steps=c["kwargs"].get("horizon_steps", "default"))
    inner = getattr(planner, "planner", None)
    if hasattr(inner, "warmup"):  # the cold start (numba's compilation, the first sample) is not a replan
        inner.warmup()
    cal0 = calibration_ms()
    run = run_config(name, planner, eps, cfg, out_dir=out_dir / set_name, resume=resume, progress=True, source=desc)
    s = run.summary
    free = free_targets(eps, RefineConfig().margin_m)
    pos = np.asarray(run.arrays["pos_err_m"])
    row = {
        "config": config_name, "set": set_name, "label": name, "episodes": len(eps), "source": desc,
        "collision_free": s["collision_free"],
        "collisions": {"spheres_per_step": s["collisions_sphere"], "meshes_per_step": s["collisions_mesh"],
                       "spheres_substep": s["collisions_sphere_substep"], "meshes_substep": s["collisions_mesh_substep"]},
        "final_error_mm": {"mean_free_targets": float(1e3 * pos[free].mean()) if free.any() else None,
                           "median_free_targets": float(1e3 * np.median(pos[free])) if free.any() else None,
                           "mean_all": float(1e3 * pos.mean()), "phases_free": int(free.sum()), "phases": int(free.size)},
        "latency_ms": latency(run), "plan_statuses": s["plan_statuses"],
        "min_sphere_distance_m": float(np.nanmin(run.arrays["sphere_min_dist"])),
        "fallback_stop_calls": s.get("plan_calls_fallback_stop"), "certified_fraction": s["certified_fraction"],
        "limit_violations": s["limit_violations"], "calibration_ms": [cal0, calibration_ms()],
        "wall_s": run.wall_s,
    }
    if "early_index" in run.arrays and len(run.arrays["early_index"]):
        row["early_replans"] = int(len(run.arrays["early_index"]))
    if "monitor_ms" in run.arrays and len(run.arrays["monitor_ms"]):
        row["monitor_checks"] = int(len(run.arrays["monitor_ms"]))
    if c["forecast"] == "oracle":
        row["certified_vs_truth"] = certified_violations(run, eps, DEFAULT_HORIZON_STEPS, RefineConfig().path_margin_m,
                                                        placement)
    return row


def pct(x):
    return "—" if x is None else f"{100 * x:.1f} %"


def markdown(rows: list[dict]) -> str:
    lines = [BEGIN, "", "## The default `plan(obs)` on the test split and the fresh sets", "",
             "Generated by `python benchmarks/bench_closed_loop.py --markdown docs/results.md` "
             "(`benchmarks/results/closed_loop.json`). Protocol: `docs/evaluation.md` → Protocol — every setting of the "
             "default (deadline, horizon, forecast choice) was chosen on the validation sets (the validation half and the fresh "
             "validation sets); none of these episodes was "
             "seen. Collision-free: episodes without any contact between the arm and the other Panda, under the sphere "
             "model and the exact meshes, counted at the 0.1 s steps and at the 5 ms physics substeps. Final error: mean "
             "over the phases whose target the true ghost does not occupy at the end.", "",
             "| configuration | set | episodes | spheres, steps / substeps | meshes, steps / substeps | final error, free targets (mean / median) | plan ms median / p99 / max | fallback_stop calls | calibration ms |",
             "|---|---|---:|---|---|---|---|---:|---:|"]
    for r in rows:
        cf = r["collision_free"]
        lat = r["latency_ms"]["all"]
        fe = r["final_error_mm"]
        lines.append(
            f"| {r['config']} | {r['set']} | {r['episodes']} | {pct(cf['per_step']['spheres'])} / {pct(cf['substep']['spheres'])} "
            f"| {pct(cf['per_step']['meshes'])} / {pct(cf['substep']['meshes'])} "
            f"| {fe['mean_free_targets']:.1f} / {fe['median_free_targets']:.1f} mm ({fe['phases_free']} of {fe['phases']}) "
            f"| {lat['median']:.0f} / {lat['p99']:.0f} / {lat['max']:.0f} | {r['fallback_stop_calls']} "
            f"| {np.median(r['calibration_ms']):.1f} |")
    for which, loop in (("default", "the default loop: a plan every 8 steps, and the running plan checked at every "
                                    "step between (`Planner.monitor`, `EvalConfig(monitor=True)`), replanned at once "
                                    "when its certificate fails under a forecast made at that step; while it is safe "
                                    "but not certified (a stop, a path short of the target), a try at each of those "
                                    "steps to take the phase on to its target (`Planner.resume`, `EvalConfig(resume=True)`)"),
                        ("default-no-resume", "the session-11 loop: monitored, not resumed"),
                        ("default-no-monitor", "the thesis's loop: a plan every 8 steps, nothing between")):
        heads = [r for r in rows if r["config"] == which and r["set"] in SETS]
        if not heads:
            continue

        def met(ok):
            return "**met**" if ok else "**not met**"

        cf = [(r["set"], min(r["collision_free"]["substep"]["spheres"], r["collision_free"]["substep"]["meshes"])) for r in heads]
        fe = [(r["set"], r["final_error_mm"]["mean_free_targets"]) for r in heads]
        lat = [(r["set"], r["latency_ms"]["all"]) for r in heads]
        lines += ["", f"**Targets (issue 13) for `{which}`** ({loop}):", "",
                  "* collision-free ≥ 99.5 % under spheres and meshes at the substeps, on each set: "
                  + met(all(v >= 0.995 for _, v in cf)) + " — " + ", ".join(f"{s} {100 * v:.1f} %" for s, v in cf),
                  "* mean final error ≤ 5 mm over phases whose target is free: "
                  + met(all(v <= 5.0 for _, v in fe)) + " — " + ", ".join(f"{s} {v:.1f} mm" for s, v in fe),
                  "* plan calls median ≤ 40 ms, p99 ≤ 100 ms, max ≤ 150 ms: "
                  + met(all(x["median"] <= 40 and x["p99"] <= 100 and x["max"] <= 150 for _, x in lat)) + " — "
                  + ", ".join(f"{s} {x['median']:.0f} / {x['p99']:.0f} / {x['max']:.0f} ms" for s, x in lat)]
        mons = [(r["set"], r["latency_ms"]["monitor"], r.get("early_replans", 0), r["latency_ms"]["all"]["calls"])
                for r in heads if "monitor" in r["latency_ms"]]
        if mons:
            lines.append("* the checks between replans (not plan calls; one per 0.1 s step), median / p99 / max, and the "
                         "early replans they caused: " + ", ".join(
                             f"{s} {m['median']:.0f} / {m['p99']:.0f} / {m['max']:.0f} ms, {n} early of {c} calls"
                             for s, m, n, c in mons))
        tries = [(r["set"], r["latency_ms"]["resume_tries"], r["latency_ms"]["resume_found"]) for r in heads
                 if "resume_tries" in r["latency_ms"]]
        if tries:
            lines.append("* the resume tries (plan calls, in the figures above), median / p99 / max, and how many found a "
                         "plan: " + ", ".join(f"{s} {m['median']:.0f} / {m['p99']:.0f} / {m['max']:.0f} ms, {f} of "
                                              f"{m['calls']}" for s, m, f in tries))
    checks = [r for r in rows if "certified_vs_truth" in r]
    if checks:
        lines += ["", "**Certified plans against the true motion** (`oracle-check`, `oracle-check-no-monitor`: the default "
                  "with the true future as its forecast; each certified plan checked against the other arm's true spheres at the steps and 8 "
                  "samples between, over the steps its certificate covers):", ""]
        for r in checks:
            c = r["certified_vs_truth"]
            lines.append(f"* `{r['config']}`, {r['set']}: {c['violations']} of {c['certified_plans']} certified plans closer than the "
                         f"proven path margin; least true clearance {100 * c['min_true_clearance_m']:.2f} cm.")
    lines += ["", "Stage split of the default (median ms; p95 in brackets), all calls:", ""]
    for r in rows:
        if r["config"] != "default":
            continue
        parts = r["latency_ms"]["stages"]
        txt = ", ".join(f"{k.replace('_ms', '')} {v['median']:.1f} ({v['p95']:.1f})" for k, v in parts.items())
        lines.append(f"* {r['set']}: {txt}")
    lines += ["", END]
    return "\n".join(lines)


def write_markdown(path: Path, block: str) -> None:
    text = path.read_text() if path.exists() else ""
    if BEGIN in text and END in text:
        text = text[:text.index(BEGIN)] + block + text[text.index(END) + len(END):]
    else:
        head, _, rest = text.partition("\n")
        text = head + "\n\n" + block + "\n" + rest
    path.write_text(text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", default=",".join(SETS), help=f"comma-separated, of {SETS} (or validation)")
    ap.add_argument("--configs", default="default,default-no-resume,default-no-monitor,oracle-check,oracle-check-no-monitor,"
                                         "default-transformer,static-before,library-before",
                    help=f"comma-separated, of {sorted(CONFIGS)}")
    ap.add_argument("--n", type=int, default=None, help="first n episodes of every set (default all)")
    ap.add_argument("--before-sets", default="test", help="sets the comparison configurations (*-before, "
                                                          "default-transformer) run on")
    ap.add_argument("--out", default="runs/closed_loop", help="run files go to OUT/<set>/")
    ap.add_argument("--json", default=str(RESULTS / "closed_loop.json"))
    ap.add_argument("--markdown", default=None, help="rewrite this page's generated section")
    ap.add_argument("--no-resume", action="store_true")
    ap.add_argument("--from-json", action="store_true", help="run nothing: rewrite --markdown from the rows in --json")
    args = ap.parse_args(argv)
    if args.from_json:
        if not args.markdown:
            ap.error("--from-json rewrites the page given by --markdown")
        write_markdown(Path(args.markdown), markdown(json.loads(Path(args.json).read_text())["rows"]))
        print(f"updated {args.markdown} from {args.json}")
        return 0
    sets = [s for s in args.sets.split(",") if s]
    configs = [c for c in args.configs.split(",") if c]
    bad = [c for c in configs if c not in CONFIGS]
    if bad:
        ap.error(f"unknown configs {bad}; choose from {sorted(CONFIGS)}")
    before_sets = set(args.before_sets.split(","))
    rows = []
    t0 = time.perf_counter()
    for c in configs:
        for s in sets:
            if (c.endswith("-before") or c == "default-transformer") and s not in before_sets:
                continue
            print(f"== {c} on {s}", file=sys.stderr, flush=True)
            rows.append(evaluate(c, s, args.n, Path(args.out), not args.no_resume))
            r = rows[-1]
            print(f"   collision-free substeps spheres {pct(r['collision_free']['substep']['spheres'])}, meshes "
                  f"{pct(r['collision_free']['substep']['meshes'])}; final error (free) "
                  f"{r['final_error_mm']['mean_free_targets']:.1f} mm; plan ms median "
                  f"{r['latency_ms']['all']['median']:.0f} p99 {r['latency_ms']['all']['p99']:.0f} "
                  f"max {r['latency_ms']['all']['max']:.0f}", file=sys.stderr, flush=True)
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps({"rows": rows, "load_average": os.getloadavg()}, indent=1, default=str))
    print(f"wrote {args.json} ({time.perf_counter() - t0:.0f} s)")
    if args.markdown:
        write_markdown(Path(args.markdown), markdown(rows))
        print(f"updated {args.markdown}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

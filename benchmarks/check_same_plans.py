"""Check that a change to the refinement changes no plan: the same problems through two copies of the code.

Issue 16, item 1 restructured ``hybrid_planner/refinement/scp.py`` into a pipeline (``pipeline.py``,
``scp_run.py``, ``strategies.py``, ...); "done when" the restructured code plans exactly what the old
code planned. This script runs both — the old code from a reference worktree, the new from this
checkout — in separate processes (``PYTHONPATH`` points each at its copy) and compares, per problem:

* **refine, no deadline** — ``refine(...)`` on a fixed, seeded set: the sources
  ``benchmarks/bench_refine.py`` uses (the ghost-unaware expert plans of the eval phases that collide
  with the moving ghost, refined against its true motion; the crafted problems; optionally raw
  diffusion proposals) plus problems built to force every path of the refinement (a blocked end, an
  occupied target, an unreachable target, a colliding straight path, joint goals, conflicting goals, a
  tight trust region, a replan mid-phase with a collision horizon, an infeasible executed prefix, ...).
  Compared: the plan bit for bit (``np.array_equal``), status, certified, the QP-solve count,
  iterations, the message, every other scalar result field, the QP statuses, the certificate's reasons
  and the iteration log (all but its wall-clock ``solve_time_s``). On the new code each strategy
  (``strategies.START_REPAIR`` and every ``strategies.FALLBACKS`` entry) is counted as it runs, and
  every one must have run on some problem.
* **refine under a frozen clock** — the same forced and crafted problems with deadlines, while
  ``time.perf_counter`` is frozen: every deadline decision then depends only on the running cost
  estimates, so both copies must take the same decisions; compared as above plus the estimates'
  state after every problem (which steps were measured how often, the stale-read counters).
  Scenarios: a roomy budget, a spent one, no time for IK, none for a new QP structure, none for a
  path evaluation.
* **closed loop** — ``--closed-loop`` episodes of the test split through
  ``hybrid_planner.evaluation.run.run_config`` with the default planner but ``deadline_s=None``
  (timing-independent); compared: every array of the run files (executed joints, commands, plans,
  statuses, certified flags, metrics) except the plan times.

Usage (make the reference worktree of the commit before the change first)::

    git worktree add -f /tmp/wt_before HEAD            # the old code (before the change is committed)
    python benchmarks/check_same_plans.py --reference /tmp/wt_before
    python benchmarks/check_same_plans.py --reference /tmp/wt_before --episodes 20 --closed-loop 5   # quicker
    python benchmarks/check_same_plans.py --reference /tmp/wt_before --candidate /tmp/wt_after
        # the new code from another checkout, e.g. the old commit plus only the changed files, so that other
        # edits in progress in this working tree (the planner's) stay out of the closed-loop comparison
    git worktree remove --force /tmp/wt_before

Prints "N of N problems identical" per part and exits 1 on any difference (listed). The problems are
built once (expert plans cached like bench_refine's) into ``--work`` (default ``/tmp/check_same_plans``).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import math
import pickle
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
BUDGET_SCENARIOS = ("roomy", "spent", "no_ik_time", "no_structure_time", "no_eval_time")
#: the frozen clock's reading (s) during the budget scenarios
FROZEN_NOW = 1000.0


# ---------------------------------------------------------------------------- the problems
def _problem(ident: str, proposal, obstacles, *, target_pose=None, goal_q=None, q_executed=None,
             collision_horizon=None, config=None, purpose: str = "") -> dict:
    """One refinement problem as plain data (arrays (T, 7) rad, (T, N, 4) m; ``config``: RefineConfig kwargs)."""
    return {"id": ident, "proposal": np.asarray(proposal, dtype=float), "obstacles": np.asarray(obstacles, dtype=float),
            "target_pose": None if target_pose is None else np.asarray(target_pose, dtype=float),
            "goal_q": None if goal_q is None else np.asarray(goal_q, dtype=float),
            "q_executed": None if q_executed is None else np.asarray(q_executed, dtype=float),
            "collision_horizon": collision_horizon, "config": dict(config or {}), "purpose": purpose}


def bench_refine_problems(episodes: int, crafted: int, diffusion_episodes: int, cache_dir: Path) -> list[dict]:
    """The problem sources of ``benchmarks/bench_refine.py`` (expert-eval, crafted, optionally diffusion)."""
    sys.path.insert(0, str(HERE))
    import bench_refine as br

    out = []
    sources = [br.expert_eval_source(None, episodes, cache_dir)[0] if episodes else [],
               br.crafted_source(crafted)[0] if crafted else []]
    if diffusion_episodes:
        try:
            sources.append(br.diffusion_source(None, diffusion_episodes, "joint-transformer")[0])
        except Exception as exc:  # torch or the checkpoint missing: reported, not fatal
            print(f"  diffusion proposals skipped: {exc!r}", flush=True)
    for kind, probs in zip(("expert", "crafted", "diffusion"), sources):
        out += [_problem(f"{kind}:{p.ident}", p.proposal, p.obstacles, target_pose=p.target, purpose=kind)
                for p in probs]
    return out


def _short(prob) -> np.ndarray:
    """A crafted proposal stopped halfway (its end 18-22 cm from the target)."""
    from hybrid_planner.refinement.crafted import min_jerk

    return min_jerk(prob.proposal[0], 0.5 * (prob.proposal[0] + prob.goal_q), prob.proposal.shape[0])


def _blocked_end_problems(p0, robot, spheres) -> list[dict]:
    """An obstacle on the elbow of the proposal's final configuration (terminal-IK bend), with and
    without the repairs; a ball on the grasp point (occupied target)."""
    from hybrid_planner.robot.sphere_kinematics import sphere_positions

    P = sphere_positions(robot, spheres, p0.proposal[-1])
    elbow = np.broadcast_to(np.r_[P[spheres.indices_of("panda_link4"), :3].mean(axis=0), 0.03], (34, 1, 4))
    ball = np.broadcast_to(np.r_[p0.target_pose[:3], 0.05], (34, 1, 4))
    both = np.concatenate([p0.obstacles, elbow], axis=1)
    return [
        _problem("forced:blocked-end", p0.proposal, elbow, target_pose=p0.target_pose, purpose="terminal-IK bend"),
        _problem("forced:blocked-end+ghost", p0.proposal, both, target_pose=p0.target_pose, purpose="bend, ghost too"),
        _problem("forced:blocked-end-local", p0.proposal, elbow, target_pose=p0.target_pose,
                 config={"terminal_ik": False}, purpose="cold start after a failed local run"),
        _problem("forced:blocked-end-no-fallbacks", p0.proposal, elbow, target_pose=p0.target_pose,
                 config={"terminal_ik": False, "fallback_cold_start": False}, purpose="no repair at all"),
        _problem("forced:occupied-target", p0.proposal, ball, target_pose=p0.target_pose,
                 purpose="target provably occupied: no push, no IK re-plan"),
    ]


def _target_problems(probs, robot) -> list[dict]:
    """Short proposals (target push, IK-goal re-plan), an unreachable target, no target."""
    p0, p1 = probs[0], probs[1]
    far = np.r_[1.6, 0.0, 0.5, p0.target_pose[3:]]
    out = [
        _problem("forced:short-push", _short(p0), p0.obstacles, target_pose=p0.target_pose,
                 config={"w_target_slack": 1.0, "terminal_ik": False}, purpose="target push"),
        _problem("forced:short-ik-goal", _short(p0), p0.obstacles, target_pose=p0.target_pose,
                 config={"w_target_slack": 1e-3, "target_push": 1.0}, purpose="IK-goal re-plan"),
        _problem("forced:short-all", _short(p0), p0.obstacles, target_pose=p0.target_pose,
                 config={"w_target_slack": 1e-3}, purpose="push, then IK goal"),
        _problem("forced:short-ik-goal-2-iters", _short(p1), p1.obstacles, target_pose=p1.target_pose,
                 config={"w_target_slack": 1e-3, "target_push": 1.0, "max_iterations": 2},
                 purpose="IK-goal re-plan, both starts"),
        _problem("forced:unreachable-target", p0.proposal, p0.obstacles, target_pose=far,
                 purpose="unreachable target: every fallback, IK says no"),
        _problem("forced:no-target", p1.proposal, p1.obstacles, purpose="free end"),
    ]
    for s, p in enumerate(probs[:4]):
        out.append(_problem(f"forced:short-{s}", _short(p), p.obstacles, target_pose=p.target_pose,
                            purpose="short proposal, defaults"))
    return out


def _goal_problems(probs, robot) -> list[dict]:
    """Joint goals: alone, with the matching pose, with a disagreeing pose."""
    p1, p2 = probs[1], probs[2]
    return [
        _problem("forced:goal-q", p1.proposal, p1.obstacles, goal_q=p1.goal_q, purpose="joint goal"),
        _problem("forced:goal-q+pose", p1.proposal, p1.obstacles, goal_q=p1.goal_q, target_pose=p1.target_pose,
                 purpose="both goals"),
        _problem("forced:goal-conflict", p1.proposal, p1.obstacles, goal_q=p1.goal_q, target_pose=p2.target_pose,
                 purpose="goals disagree"),
        _problem("forced:goal-q-short", _short(p1), p1.obstacles, goal_q=p1.goal_q, purpose="restoration QP"),
    ]


def _path_problems(probs, robot, spheres) -> list[dict]:
    """A straight path through a static obstacle, a tight trust region, a mid-phase replan with a
    collision horizon, an infeasible executed prefix, settings, an already certified proposal."""
    from hybrid_planner.refinement.crafted import min_jerk
    from hybrid_planner.robot import HOME_Q
    from hybrid_planner.robot.sphere_kinematics import sphere_positions

    p0, p1 = probs[0], probs[1]
    straight = min_jerk(HOME_Q, p0.goal_q, 34)
    mid = sphere_positions(robot, spheres, straight[17])[spheres.indices_of("panda_hand")[0], :3]
    rock = np.broadcast_to(np.r_[mid, 0.05], (34, 1, 4))
    fast = np.vstack([p1.proposal[:1], p1.proposal[:1] + np.r_[0.3, 0, 0, 0, 0, 0, 0]])
    return [
        _problem("forced:colliding-straight-path", straight, rock, target_pose=p0.target_pose, purpose="static rock"),
        _problem("forced:tight-trust", p0.proposal, p0.obstacles, target_pose=p0.target_pose,
                 config={"trust_region_rad": 0.02, "trust_region_max_rad": 0.02}, purpose="tight trust region"),
        _problem("forced:tight-trust-rock", straight, rock, target_pose=p0.target_pose,
                 config={"trust_region_rad": 0.005, "trust_region_max_rad": 0.01, "trust_region_min_rad": 0.004},
                 purpose="trust region below its minimum"),
        _problem("forced:replan-mid-phase", p1.proposal, p1.obstacles, target_pose=p1.target_pose,
                 q_executed=p1.proposal[:10], collision_horizon=18, purpose="executed prefix, horizon"),
        _problem("forced:infeasible-prefix", p1.proposal, p1.obstacles, target_pose=p1.target_pose,
                 q_executed=fast, purpose="restoration QP infeasible"),
        _problem("forced:keep-optimising", p1.proposal, p1.obstacles, target_pose=p1.target_pose,
                 config={"stop_when_certified": False}, purpose="stop_when_certified=False"),
        _problem("forced:certified-as-is", p1.proposal, np.zeros((34, 0, 4)), target_pose=p1.target_pose,
                 purpose="nothing to do"),
        _problem("forced:piqp", p0.proposal, p0.obstacles, target_pose=p0.target_pose, config={"solver": "piqp"},
                 purpose="another backend"),
    ]


def forced_problems() -> list[dict]:
    """Problems built to run every strategy and every exit of the refinement (deterministic)."""
    from hybrid_planner.refinement.crafted import crafted_problem
    from hybrid_planner.robot import load_panda
    from hybrid_planner.robot.spheres import load_sphere_model

    robot, spheres = load_panda(), load_sphere_model("panda")
    probs = [crafted_problem(s) for s in range(4)]
    return (_blocked_end_problems(probs[0], robot, spheres) + _target_problems(probs, robot)
            + _goal_problems(probs, robot) + _path_problems(probs, robot, spheres))


def build_problems(args) -> dict:
    """``{"refine": [...], "budget": [...]}``, built once and cached in ``--work``."""
    path = Path(args.work) / (f"problems_e{args.episodes}_c{args.crafted}_d{args.diffusion_episodes}.pkl")
    if path.is_file():
        return pickle.loads(path.read_bytes())
    forced = forced_problems()
    refine_set = forced + bench_refine_problems(args.episodes, args.crafted, args.diffusion_episodes,
                                                Path(args.cache_dir))
    crafted = [p for p in refine_set if p["id"].startswith("crafted:")][:args.budget_crafted]
    out = {"refine": refine_set, "budget": forced + crafted}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(out))
    return out


# ---------------------------------------------------------------------------- the worker (one copy of the code)
def _plain(v):
    """A result field as comparable plain data (floats exact, NaN equal to NaN via a marker)."""
    if isinstance(v, float) and math.isnan(v):
        return "nan"
    if isinstance(v, np.ndarray):
        return ("array", v.dtype.str, v.shape, v.tobytes())
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return _plain(v.item())
    return v


def fingerprint(res) -> dict:
    """Everything of a ``RefineResult`` that does not depend on the machine's speed."""
    s = res.summary()
    for k in ("time_s", "solve_times_s"):
        s.pop(k)
    cert = res.certificate
    return {"q": res.q, "n_solves": len(res.solve_times_s), **{k: _plain(v) for k, v in s.items()},
            "qp_statuses": list(res.qp_statuses), "reasons": list(cert.reasons), "violation": _plain(cert.violation),
            "limit_report": _plain(vars(res.limit_report)), "outer_limit_report": _plain(vars(res.outer_limit_report)),
            "min_clearance_time": _plain(res.min_clearance_time), "n_samples": cert.n_samples,
            "log": [_plain({k: v for k, v in e.items() if k != "solve_time_s"}) for e in res.log]}


def install_counters() -> dict | None:
    """Count the runs of every strategy (new code only: None when there is no ``strategies`` module)."""
    try:
        from hybrid_planner.refinement import strategies
    except ImportError:
        return None
    counts: dict = {}

    def wrap(cls, method: str, name: str):
        inner = getattr(cls, method)

        def counted(self, *a, **kw):
            out = inner(self, *a, **kw)
            key = name if method == "__call__" else f"{name}:{len(out)}"
            counts[key] = counts.get(key, 0) + 1
            return out

        setattr(cls, method, counted)

    wrap(type(strategies.START_REPAIR), "__call__", strategies.START_REPAIR.name)
    for fb in strategies.FALLBACKS:
        wrap(type(fb), "attempt", fb.name)
    return counts


def _run_one(refine_fn, p: dict):
    from hybrid_planner.refine import RefineConfig

    return refine_fn(p["proposal"], p["obstacles"], q_executed=p["q_executed"], target_pose=p["target_pose"],
                     goal_q=p["goal_q"], config=RefineConfig(**p["config"]), collision_horizon=p["collision_horizon"])


def worker_refine(problems: list[dict]) -> dict:
    """``refine`` on every problem, no deadline: fingerprints and (new code) strategy counts per problem."""
    from hybrid_planner.refine import refine

    counts = install_counters()
    rows = []
    for p in problems:
        before = dict(counts or {})
        res = _run_one(refine, p)
        ran = None if counts is None else {k: v - before.get(k, 0) for k, v in counts.items() if v != before.get(k, 0)}
        rows.append({"id": p["id"], "fp": fingerprint(res), "ran": ran})
    return {"rows": rows}


def _costs_state(costs) -> dict:
    """The running estimates' state that decides what runs under a budget (the rates are all 0 under a frozen clock)."""
    return {"measured": {str(k): len(v) for k, v in costs.samples.items()},
            "rate": {str(k): v for k, v in costs.rate.items()},
            "unmeasured_reads": {str(k): v for k, v in costs.unmeasured_reads.items()}}


def _scenario_refiner(scenario: str, cfg_kwargs: dict, cache: dict):
    """One refiner per (scenario, config), its estimates preset for the scenario."""
    from hybrid_planner.refine import RefineConfig, Refiner

    key = (scenario, json.dumps(cfg_kwargs, sort_keys=True))
    if key not in cache:
        r = Refiner(RefineConfig(**cfg_kwargs))
        preset = {"no_ik_time": {"ik": 3600.0}, "no_structure_time": {"structure": 3600.0},
                  "no_eval_time": {"eval": 3600.0}}.get(scenario, {})
        r.costs.rate.update(preset)
        cache[key] = r
    return cache[key]


def worker_budget(problems: list[dict]) -> dict:
    """Every budget scenario on every problem under a frozen ``time.perf_counter``."""
    real = time.perf_counter
    time.perf_counter = lambda: FROZEN_NOW
    rows, cache = [], {}
    try:
        for scenario in BUDGET_SCENARIOS:
            deadline = FROZEN_NOW - 1.0 if scenario == "spent" else FROZEN_NOW + 10.0
            for p in problems:
                r = _scenario_refiner(scenario, p["config"], cache)
                res = r.refine(p["proposal"], p["obstacles"], q_executed=p["q_executed"], target_pose=p["target_pose"],
                               goal_q=p["goal_q"], deadline=deadline, collision_horizon=p["collision_horizon"])
                rows.append({"id": f"{scenario}:{p['id']}", "fp": {**fingerprint(res), "costs": _costs_state(r.costs)},
                             "ran": None})
    finally:
        time.perf_counter = real
    return {"rows": rows}


def _array_items(arrays) -> dict:
    return {k: np.asarray(arrays[k]) for k in arrays.files} if hasattr(arrays, "files") else dict(arrays)


def worker_closed_loop(n: int, out_dir: Path) -> dict:
    """``n`` test episodes through ``run_config`` with the default planner, ``deadline_s=None``; the run
    file's arrays (all but the plan times)."""
    from hybrid_planner.evaluation.config import EvalConfig
    from hybrid_planner.evaluation.episodes import load_episode_set
    from hybrid_planner.evaluation.planners import make_planner, set_torch_threads
    from hybrid_planner.evaluation.run import load_run, run_config

    set_torch_threads(1)
    cfg = EvalConfig()
    eps, desc = load_episode_set("test", n, cfg)
    planner = make_planner("linear", refine=True, forecast="auto", planner_kwargs={"deadline_s": None},
                           sphere_model=eps[0].sphere_model)
    run = run_config("same-plans", planner, eps, cfg, out_dir=out_dir, resume=False, progress=False, source=desc)
    files = sorted(out_dir.glob("*.json"))
    loaded = load_run(files[0]) if files else run
    arrays = _array_items(loaded.arrays)
    return {"rows": [{"id": f"array:{k}", "fp": {"value": v}, "ran": None}
                     for k, v in sorted(arrays.items()) if k != "plan_ms"]}


def worker_main(args) -> None:
    """Run one part in this process (its code is whatever ``PYTHONPATH`` points at) and pickle the rows."""
    import hybrid_planner

    where = str(Path(hybrid_planner.__file__).resolve().parent.parent)
    if args.part == "closed_loop":
        out = worker_closed_loop(args.closed_loop, Path(args.out).parent / f"run_{Path(args.out).stem}")
    else:
        problems = pickle.loads(Path(args.problems).read_bytes())[args.part]
        out = worker_refine(problems) if args.part == "refine" else worker_budget(problems)
    out["code"] = where
    Path(args.out).write_bytes(pickle.dumps(out))


# ---------------------------------------------------------------------------- comparison
def _equal(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.dtype.kind in "fc" and b.dtype.kind in "fc":
            return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)
        return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b)
    return a == b


def differences(old: dict, new: dict) -> list[str]:
    """The fields of two fingerprints that differ (the plan ``q`` bit for bit)."""
    return [k for k in sorted(set(old) | set(new)) if k not in old or k not in new or not _equal(old[k], new[k])]


def run_side(code: Path, part: str, args, tag: str) -> dict:
    """One part in a subprocess on the code at ``code``."""
    work = Path(args.work)
    out = work / f"{part}_{tag}.pkl"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--part", part, "--out", str(out),
           "--problems", str(work / "current_problems.pkl"), "--closed-loop", str(args.closed_loop)]
    env = {**os.environ, "PYTHONPATH": str(code)}
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, cwd=str(code), check=True)
    res = pickle.loads(out.read_bytes())
    print(f"  {part} on {res['code']}: {len(res['rows'])} rows, {time.perf_counter() - t0:.0f} s", flush=True)
    if Path(res["code"]).resolve() != code.resolve():
        raise SystemExit(f"the worker imported hybrid_planner from {res['code']}, not {code}")
    return res


def compare(part: str, old: dict, new: dict) -> tuple[int, int, list[str]]:
    """(identical, total, report lines) of one part."""
    lines, same = [], 0
    by_id = {r["id"]: r for r in old["rows"]}
    for r in new["rows"]:
        o = by_id.get(r["id"])
        diff = ["missing in the reference"] if o is None else differences(o["fp"], r["fp"])
        same += not diff
        if diff:
            lines.append(f"    {r['id']}: differs in {', '.join(diff)}")
    if len(old["rows"]) != len(new["rows"]):
        lines.append(f"    row counts differ: {len(old['rows'])} reference, {len(new['rows'])} candidate")
    return same, len(new["rows"]), lines


def coverage(new: dict) -> tuple[dict, list[str]]:
    """Strategy runs over all problems (new code) and the strategies that never ran."""
    from hybrid_planner.refinement import strategies

    total: dict = {}
    for r in new["rows"]:
        for k, v in (r["ran"] or {}).items():
            total[k] = total.get(k, 0) + v
    names = [strategies.START_REPAIR.name] + [fb.name for fb in strategies.FALLBACKS]
    missing = [n for n in names if not any(k == n or k.startswith(n + ":") for k in total)]
    if not any(k.startswith("ik_goal:2") for k in total):
        missing.append("ik_goal:2 (the IK-goal re-plan's second start)")
    return total, missing


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reference", help="checkout of the old code (e.g. a worktree of the commit before)")
    ap.add_argument("--candidate", default=str(REPO), help="checkout of the new code (default: this one)")
    ap.add_argument("--work", default="/tmp/check_same_plans", help="problems, worker outputs, run files")
    ap.add_argument("--episodes", type=int, default=101, help="eval episodes for the expert-eval problems")
    ap.add_argument("--crafted", type=int, default=40, help="crafted problems (bench_refine's seeds 1000...)")
    ap.add_argument("--diffusion-episodes", type=int, default=10, help="eval episodes of raw joint-transformer "
                    "proposals (0: none; needs torch)")
    ap.add_argument("--budget-crafted", type=int, default=10, help="crafted problems in the frozen-clock part")
    ap.add_argument("--closed-loop", type=int, default=20, help="test-split episodes in closed loop (0: skip)")
    ap.add_argument("--parts", default="refine,budget,closed_loop")
    ap.add_argument("--cache-dir", default=str(Path.home() / ".cache" / "hybrid_planner" / "bench_refine"))
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--part", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--problems", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        worker_main(args)
        return 0
    if not args.reference:
        ap.error("--reference is required (a checkout of the old code)")
    return orchestrate(args)


def orchestrate(args) -> int:
    """Build the problems, run every part on both copies, compare, report."""
    ref, cand = Path(args.reference), Path(args.candidate)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    parts = [p for p in args.parts.split(",") if p and not (p == "closed_loop" and args.closed_loop == 0)]
    if {"refine", "budget"} & set(parts):
        (work / "current_problems.pkl").write_bytes(pickle.dumps(build_problems(args)))
    failed = False
    for part in parts:
        print(f"{part}:", flush=True)
        old, new = run_side(ref, part, args, "reference"), run_side(cand, part, args, "candidate")
        same, total, lines = compare(part, old, new)
        what = "arrays" if part == "closed_loop" else "problems"
        print(f"  {part}: {same} of {total} {what} identical", flush=True)
        print("\n".join(lines)) if lines else None
        failed |= same != total or bool(lines)
        if part == "refine" and new["rows"] and new["rows"][0]["ran"] is not None:
            total_runs, missing = coverage(new)
            print(f"  strategy runs (new code; name:candidates returned): {json.dumps(total_runs, sort_keys=True)}")
            if missing:
                print(f"  never ran: {', '.join(missing)}")
                failed = True
    print("FAILED: differences above" if failed else "OK: no plan changed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

"""Adversarial soundness: does a certified plan stay clear of a *real* other arm? (issue 15)

Seeded problems, both placements, four kinds of ghost motion:

* ``recorded`` — a shipped ghost recording from a random moment;
* ``fast`` — a recording replayed faster, so that its fastest joint runs at ``u`` times the
  datasheet velocity, ``u`` uniform in [0.5, 2];
* ``sweep`` — a joint-linear sweep from a recorded configuration to one whose hand is near the
  arm's target, at ``u`` in [0.3, 2] times the datasheet velocity, then a hold;
* ``parked`` — the ghost stands still at the recorded configuration whose hand is nearest the
  arm's target.

The arm starts from a training episode's phase start and is sent to that phase's target. Each
problem is planned by the default planner (``Planner()``: linear proposal, refinement, 80 ms
deadline, 8-step horizon) with the ghost's true future as its forecast (``oracle``), so the claim
tested is the certificate's own: *safe if the other arm moves as the forecast says* — here it
does, and it moves as a real arm does, joint-linearly between steps, its links on arcs.

Every certified plan is then checked independently of the refinement's code: exact link meshes of
both Pandas (coal, convex hulls; :class:`~hybrid_planner.robot.mesh_distance.MeshDistanceChecker`) at
every step and ``--samples`` points between the steps its certificate covers, along both arms'
joint-linear motion; the sphere model on the same arcs; the limits by finite differences of the
plan; the target by forward kinematics. ``--chords`` also runs the same problems with the oracle's
arc growth switched off (``OracleForecast(arcs=False)``: the sphere centres taken to move on
straight lines between steps, as before), to show what the growth buys.

    python benchmarks/bench_soundness.py                  # 10,000 problems (about 40 min on 2 cores)
    python benchmarks/bench_soundness.py --n 200 --chords # quick look, both variants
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
KINDS = ("recorded", "fast", "sweep", "parked")
PLACEMENTS = ("mirror_x", "rotate_180")
ROWS = 35  # the phase's 34 steps and one after (the terminal hold)


class Problems:
    """The seeded problem generator (same seed, same problems)."""

    def __init__(self, seed: int):
        from hybrid_planner.datasets.storage import load_dataset
        from hybrid_planner.evaluation.episodes import episodes_from_dataset
        from hybrid_planner.robot import load_panda

        self.seed = int(seed)
        self.robot = load_panda()
        ca = load_dataset("collision_avoidance")
        ghost = ca.ghost_source
        self.rec = ghost.arrays["q"].reshape(ghost.episodes, -1, 7).astype(np.float64)
        self.train = episodes_from_dataset(ca, split="train")
        # recorded configurations and their hand positions (recordings' frame), to park the ghost
        rows = self.rec[:, ::5].reshape(-1, 7)
        self.park_q = rows[np.random.default_rng(self.seed).choice(rows.shape[0], 2000, replace=False)]
        self.park_hand = self.robot.ee_pose(self.park_q, check_limits=False)[:, :3]

    def _near_target(self, target, placement, rng) -> np.ndarray:
        """One of the 20 recorded configurations whose hand is nearest the arm's target."""
        from hybrid_planner.robot.mesh_distance import placement_matrix

        M = placement_matrix(placement)
        local = (target[:3] - M[:3, 3]) @ M[:3, :3]  # the target in the recordings' frame
        near = np.argsort(np.linalg.norm(self.park_hand - local, axis=1))[:20]
        return self.park_q[near[int(rng.integers(20))]]

    def __call__(self, i: int) -> dict:
        from hybrid_planner.arcs import implied_speed_ratio
        from hybrid_planner.robot.limits import DATASHEET_LIMITS, DT

        rng = np.random.default_rng([self.seed, i])
        placement = PLACEMENTS[i % 2]
        kind = KINDS[(i // 2) % len(KINDS)]
        ep = self.train[int(rng.integers(len(self.train)))]
        ph = int(rng.integers(3))
        q_start = np.asarray(ep.reference_q[ph][0], dtype=np.float64)
        target = np.asarray(ep.targets[ph], dtype=np.float64)
        E, R = self.rec.shape[:2]
        speed = None
        if kind in ("recorded", "fast"):
            rec = self.rec[int(rng.integers(E))]
            t0 = int(rng.integers(0, R - ROWS))
            if kind == "recorded":
                g = rec[t0:t0 + ROWS]
            else:
                u = float(rng.uniform(0.5, 2.0))
                base = max(implied_speed_ratio(rec[t0:]), 1e-3)
                f = u / base  # recording rows per step
                tt = np.minimum(t0 + f * np.arange(ROWS), R - 1)
                a = np.floor(tt).astype(int)
                b = np.minimum(a + 1, R - 1)
                w = (tt - a)[:, None]
                g = (1 - w) * rec[a] + w * rec[b]
                speed = u
        elif kind == "sweep":  # from anywhere to a configuration whose hand is near the arm's target
            qa = self.rec[int(rng.integers(E)), int(rng.integers(R))]
            qb = self._near_target(target, placement, rng)
            u = float(rng.uniform(0.3, 2.0))
            n = max(1, int(np.ceil(np.max(np.abs(qb - qa) / (u * DATASHEET_LIMITS.v_max * DT)))))
            start = int(rng.integers(0, 12))
            s = np.clip((np.arange(ROWS) - start) / n, 0.0, 1.0)[:, None]
            g = (1 - s) * qa + s * qb
            speed = u
        else:  # parked near the target
            g = np.repeat(self._near_target(target, placement, rng)[None], ROWS, axis=0)
        return {"i": i, "kind": kind, "placement": placement, "q_start": q_start, "target": target,
                "ghost_q": g, "speed_ratio": speed if speed is not None else implied_speed_ratio(g)}


class Checker:
    """The independent check of one certified plan."""

    def __init__(self, samples: int):
        from hybrid_planner.robot.mesh_distance import MeshDistanceChecker
        from hybrid_planner.robot import load_panda
        from hybrid_planner.robot.spheres import load_sphere_model

        self.robot = load_panda()
        self.sm = load_sphere_model("panda")
        self.samples = int(samples)
        self.mesh = {p: MeshDistanceChecker(self.robot, placement=p, check_limits=False) for p in PLACEMENTS}

    def __call__(self, prob: dict, q: np.ndarray, first: int, last: int, hold: int, cfg) -> dict:
        from hybrid_planner.robot.mesh_distance import placement_matrix
        from hybrid_planner.robot.sphere_kinematics import sphere_positions

        g = prob["ghost_q"]
        K = self.samples + 1
        a = np.repeat(np.arange(first, last), K)
        w = np.tile(np.arange(K) / K, last - first)[:, None]
        qa = np.vstack([(1 - w) * q[a] + w * q[a + 1], q[last:last + 1]])
        qb = np.vstack([(1 - w) * g[a] + w * g[a + 1], g[last:last + 1]])
        if hold:  # the last configuration waits while the ghost moves on
            hb = np.arange(last * K, (last + hold) * K + 1) / K
            lo = np.minimum(np.floor(hb).astype(int), ROWS - 1)
            hi = np.minimum(lo + 1, ROWS - 1)
            ww = (hb - np.floor(hb))[:, None]
            qb = np.vstack([qb, (1 - ww) * g[lo] + ww * g[hi]])
            qa = np.vstack([qa, np.repeat(q[last:last + 1], hb.size, axis=0)])
        mesh = self.mesh[prob["placement"]].phase_min_distances(qa, qb)
        M = placement_matrix(prob["placement"])
        own = sphere_positions(self.robot, self.sm, qa, check_limits=False)
        oth = sphere_positions(self.robot, self.sm, qb, check_limits=False)
        oth[..., :3] = oth[..., :3] @ M[:3, :3].T + M[:3, 3]
        sph = (np.linalg.norm(own[:, :, None, :3] - oth[:, None, :, :3], axis=-1) - own[:, :, None, 3]
               - oth[:, None, :, 3]).min(axis=(1, 2))
        # limits by finite differences (with the arm at rest before the phase), target by FK
        lim, dt = cfg.limits, cfg.dt
        x = np.vstack([q[:1], q[:1], q[:1], q])
        v = np.diff(x, axis=0) / dt
        acc = np.diff(v, axis=0) / dt
        jerk = np.diff(acc, axis=0) / dt
        tol = 1e-6
        limits_ok = bool(np.all(np.abs(v) <= lim.v_max * (1 + tol) + tol) and np.all(np.abs(acc) <= lim.a_max * (1 + tol) + tol)
                         and np.all(np.abs(jerk) <= lim.j_max * (1 + tol) + tol)
                         and np.all(q >= lim.q_min - tol) and np.all(q <= lim.q_max + tol))
        ee = self.robot.ee_pose(q[-1], check_limits=False)
        pos_err = float(np.linalg.norm(ee[:3] - prob["target"][:3]))
        return {"mesh_min_m": float(mesh.min()), "sphere_min_m": float(sph.min()), "limits_ok": limits_ok,
                "target_pos_err_m": pos_err, "samples": int(qa.shape[0])}


def plan_problem(planner_cls, prob: dict, arcs: bool):
    from hybrid_planner.forecast import OracleForecast
    from hybrid_planner.robot.mesh_distance import placement_matrix
    from hybrid_planner.planner import Observation
    from hybrid_planner.robot import load_panda
    from hybrid_planner.robot.spheres import load_sphere_model
    from hybrid_planner.robot.sphere_kinematics import sphere_positions

    M = placement_matrix(prob["placement"])
    spheres = sphere_positions(load_panda(), load_sphere_model("panda"), prob["ghost_q"], check_limits=False)
    spheres[..., :3] = spheres[..., :3] @ M[:3, :3].T + M[:3, 3]
    obs = Observation.from_parts(prob["q_start"], prob["target"], spheres[0])
    planner = planner_cls(OracleForecast(spheres, arcs=arcs))
    t0 = time.perf_counter()
    res = planner.plan(obs)
    return res, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=10_000, help="problems (default 10,000)")
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--samples", type=int, default=8, help="check points between two steps (default 8)")
    ap.add_argument("--chords", action="store_true", help="also run every problem with the arc growth off")
    ap.add_argument("--json", default=str(RESULTS / "soundness.json"))
    args = ap.parse_args(argv)
    if args.n < 1 or args.samples < 1:
        ap.error("--n and --samples must be >= 1")
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not os.access(out.parent, os.W_OK):
        ap.error(f"--json: cannot write into {out.parent}")

    from hybrid_planner.planner import Planner
    from hybrid_planner.refine import RefineConfig

    cfg = RefineConfig()

    def planner_cls(forecast):
        # one Planner per forecast object is what a user would build; the refiner is shared (cached)
        return Planner(policy="linear", forecast=forecast, reachable_steps=0)

    gen, check = Problems(args.seed), Checker(args.samples)
    variants = ("arcs", "chords") if args.chords else ("arcs",)
    stats = {v: {"problems": 0, "certified": 0, "mesh_collisions": 0, "sphere_below_path_margin": 0,
                 "limit_violations": 0, "target_violations": 0, "mesh_min_m": np.inf, "sphere_min_m": np.inf,
                 "by_kind": {k: {"problems": 0, "certified": 0, "mesh_collisions": 0, "sphere_below_path_margin": 0}
                             for k in KINDS}, "plan_ms": [], "violations": []} for v in variants}
    cal0 = calibration_ms()
    t_start = time.perf_counter()
    for i in range(args.n):
        prob = gen(i)
        for v in variants:
            res, wall = plan_problem(planner_cls, prob, arcs=(v == "arcs"))
            st = stats[v]
            st["problems"] += 1
            st["by_kind"][prob["kind"]]["problems"] += 1
            st["plan_ms"].append(1e3 * wall)
            if not res.certified:
                continue
            st["certified"] += 1
            st["by_kind"][prob["kind"]]["certified"] += 1
            a = res.certificate.assumption
            c = check(prob, np.asarray(res.q, dtype=np.float64), a.first_step, a.last_step, a.hold_steps, cfg)
            st["mesh_min_m"] = min(st["mesh_min_m"], c["mesh_min_m"])
            st["sphere_min_m"] = min(st["sphere_min_m"], c["sphere_min_m"])
            bad = []
            if c["mesh_min_m"] <= 0.0:
                st["mesh_collisions"] += 1
                st["by_kind"][prob["kind"]]["mesh_collisions"] += 1
                bad.append("mesh")
            if c["sphere_min_m"] < a.path_margin_m - 1e-6:
                st["sphere_below_path_margin"] += 1
                st["by_kind"][prob["kind"]]["sphere_below_path_margin"] += 1
                bad.append("spheres")
            if not c["limits_ok"]:
                st["limit_violations"] += 1
                bad.append("limits")
            if c["target_pos_err_m"] > cfg.target_tol_pos_m + 1e-9:
                st["target_violations"] += 1
                bad.append("target")
            if bad:
                st["violations"].append({"i": i, "kind": prob["kind"], "placement": prob["placement"],
                                         "speed_ratio": prob["speed_ratio"], "what": bad,
                                         "mesh_min_m": c["mesh_min_m"], "sphere_min_m": c["sphere_min_m"]})
        if (i + 1) % 100 == 0 or i + 1 == args.n:
            el = time.perf_counter() - t_start
            line = "  ".join(f"{v}: {s['certified']}/{s['problems']} certified, {s['mesh_collisions']} mesh, "
                             f"{s['sphere_below_path_margin']} spheres" for v, s in stats.items())
            print(f"\r{i + 1}/{args.n} ({el:.0f} s, ~{el / (i + 1) * (args.n - i - 1):.0f} s left)  {line}",
                  end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    for st in stats.values():
        ms = np.asarray(st.pop("plan_ms"))
        st["plan_ms"] = {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99)), "max": float(ms.max())}
    doc = {"n": args.n, "seed": args.seed, "samples_between_steps": args.samples, "variants": stats,
           "calibration_ms": [cal0, calibration_ms()], "wall_s": time.perf_counter() - t_start,
           "command": "python benchmarks/bench_soundness.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    out.write_text(json.dumps(doc, indent=1) + "\n")
    for v, st in stats.items():
        print(f"{v}: {st['certified']} of {st['problems']} certified; mesh collisions {st['mesh_collisions']}, "
              f"sphere clearance below the path margin {st['sphere_below_path_margin']}, limits "
              f"{st['limit_violations']}, target {st['target_violations']}; least mesh distance "
              f"{st['mesh_min_m'] * 1e3:.1f} mm, least sphere clearance {st['sphere_min_m'] * 1e3:.2f} mm")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

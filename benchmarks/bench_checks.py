"""Benchmark: configuration checks against one 61-sphere ghost, compiled vs today's numpy path,
and the refinement's narrowphase with a 366-sphere forecast.

A *check* asks whether one 7-joint configuration of the arm (its 61 spheres) keeps a margin (1 cm)
from the 61 ghost spheres. Workloads (single thread: ``NUMBA_NUM_THREADS=1``, one BLAS thread, no
``parallel=True``):

* ``dataset_one_ghost`` — per batch, one ghost (a recorded step of an evaluation episode of the
  shipped collision-avoidance dataset) against ``--batch`` arm configurations drawn from the
  dataset's recorded arm trajectories (all episodes and steps);
* ``dataset_same_step`` — every recorded arm configuration of the evaluation episodes against the
  ghost at the same step (one obstacle set per configuration: the bounds are rebuilt per check);
* ``uniform_one_ghost`` — uniform random configurations within the position limits, one ghost per batch.

Methods, configurations per second (at the median and the p99 time per repeat, and the best repeat:
a shared machine's speed drifts, see ``calibration_ms``):

* (a) ``numpy`` — today's path: ``spheres.sphere_positions`` and the numpy least pairwise clearance
  (batched, 1024 configurations per call — the refinement's per-sample form, vectorised);
* (b) ``clear`` — :meth:`ConfigurationChecker.clear` (margin 1 cm; stops at the first pair below it),
  the blocked kernel (the default), beside ``clear_scalar`` — the scalar kernel, one configuration
  at a time, with its 4 cm grid cells (the checker before the blocked kernel);
* (c) ``min_clearance`` — :meth:`ConfigurationChecker.min_clearance` (exact least clearance), beside
  ``min_clearance_scalar``;
* (d) ``fk_compiled`` — :func:`compiled_sphere_positions` alone (blocked), beside ``fk_compiled_scalar``
  and (e) ``fk_numpy`` — ``sphere_positions``.

The compiled methods are timed interleaved (one repeat of each in turn), the numpy ones after them.
Ratios are against (a) in the same process (``ratio_vs_numpy``) and blocked against scalar
(``ratio_blocked_vs_scalar``). Every absolute figure has beside it the time of a fixed calibration
workload (``calibration_ms``: twenty 256 x 256 float64 matrix products, one thread, median of 5)
measured right before it, so runs on other machines or loads can be compared.

Then ``narrowphase_366``: the refinement's path evaluation (``SphereGeometry.evaluate`` with the
``RefineConfig`` defaults) of the expert plans of ``--phases`` evaluation phases against the
``library`` forecast with the terminal hold (3 x 61 spheres, x 2 for the hold = 366), numpy against
numba narrowphase, alternating, in one process — and, as the alternative considered, the compiled
scan form for every N (``SCAN_ALL_MAX`` lifted; its tighter bounds change the samples).

Usage: ``python benchmarks/bench_checks.py [--repeats 15] [--batch 4096] [--phases 30] [--json benchmarks/results/checks.json]``
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from hybrid_planner.config_check import ConfigurationChecker  # noqa: E402
from hybrid_planner.datasets import load_dataset  # noqa: E402
from hybrid_planner.robot.fast_kinematics import SphereKinematics, compiled_sphere_positions  # noqa: E402
from hybrid_planner.refinement import _kernels  # noqa: E402
from hybrid_planner.robot import load_panda  # noqa: E402
from hybrid_planner.robot.spheres import load_sphere_model  # noqa: E402
from hybrid_planner.robot.sphere_kinematics import sphere_positions  # noqa: E402

from calibration import calibration_ms  # noqa: E402  (the shared workload)
from results_file import write_results  # noqa: E402

MARGIN_M = 0.01


def numpy_min_clearance(robot, spheres, q, obstacles, chunk: int = 1024) -> np.ndarray:
    """Today's path: sphere FK (numpy), then every robot/obstacle pair (numpy), least clearance (M,) m."""
    out = np.empty(q.shape[0])
    for a in range(0, q.shape[0], chunk):
        rob = sphere_positions(robot, spheres, q[a:a + chunk], check_limits=False)
        o = obstacles if obstacles.ndim == 2 else obstacles[a:a + chunk]
        o = np.broadcast_to(o, (rob.shape[0],) + o.shape[-2:])
        d2 = None
        for k in range(3):
            d = rob[:, :, None, k] - o[:, None, :, k]
            d2 = d * d if d2 is None else d2 + d * d
        out[a:a + chunk] = (np.sqrt(d2) - rob[:, :, None, 3] - o[:, None, :, 3]).min(axis=(1, 2))
    return out


def timed(fn, batches, repeats: int) -> dict:
    """Run ``fn(q, obstacles)`` over all ``batches`` per repeat: configurations/s at the median and p99 time."""
    return timed_interleaved({"fn": fn}, batches, repeats)["fn"]


def timed_interleaved(fns: dict, batches, repeats: int) -> dict:
    """:func:`timed` of several methods, alternating (A, B, ..., A, B, ...) so that drifts of a shared
    machine's speed reach them alike; one ``calibration_ms`` before, shared by all."""
    n = sum(q.shape[0] for q, _ in batches)
    for fn in fns.values():
        fn(*batches[0])  # warm-up (compilation)
    cal = calibration_ms()
    times = {m: [] for m in fns}
    for _ in range(repeats):
        for m, fn in fns.items():
            t0 = time.perf_counter()
            for q, o in batches:
                fn(q, o)
            times[m].append(time.perf_counter() - t0)
    out = {}
    for m, t in times.items():
        t = np.array(t)
        out[m] = {"calibration_ms": cal, "configs": int(n), "repeats": repeats, "median_s": float(np.median(t)),
                  "p99_s": float(np.percentile(t, 99)),
                  "configs_per_s_median": float(n / np.median(t)), "configs_per_s_p99": float(n / np.percentile(t, 99)),
                  "configs_per_s_best": float(n / t.min())}
    return out


def workloads(robot, ds, batch: int, n_batches: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    ev = [int(e) for e in ds.split("eval")]
    all_q = np.concatenate([ds.phase(e, k).q for e in range(ds.episodes) for k in range(3)]).astype(float)
    ghosts = {e: ds.ghost_spheres_episode(e) for e in ev}
    picks = [(ev[rng.integers(len(ev))], int(rng.integers(102))) for _ in range(n_batches)]
    one = [(all_q[rng.integers(0, all_q.shape[0], batch)], ghosts[e][t]) for e, t in picks]
    lo, hi = robot.limits.q_min, robot.limits.q_max
    uni = [(rng.uniform(lo, hi, (batch, 7)), ghosts[e][t]) for e, t in picks]
    same_q = np.concatenate([np.concatenate([ds.phase(e, k).q for k in range(3)]) for e in ev]).astype(float)
    same_g = np.concatenate([ghosts[e] for e in ev])
    step = -(-same_q.shape[0] // n_batches)
    same = [(same_q[a:a + step], same_g[a:a + step]) for a in range(0, same_q.shape[0], step)]
    return {"dataset_one_ghost": one, "dataset_same_step": same, "uniform_one_ghost": uni}


def bench_checks(args, robot, spheres, ds) -> dict:
    chk = ConfigurationChecker(robot, spheres)  # the blocked kernel
    old = ConfigurationChecker(robot, spheres, kernel="scalar")  # the checker before it: scalar kernel, 4 cm cells
    old.grid_cell_m = 0.04
    fk_old = SphereKinematics(robot, spheres, kernel="scalar")
    out = {}
    for name, batches in workloads(robot, ds, args.batch, args.batches, args.seed).items():
        # sanity (not validation: tests/test_fast_geometry.py is): the methods agree on this workload
        q, o = batches[0]
        ref = numpy_min_clearance(robot, spheres, q, o)
        for c in (chk, old):
            assert np.allclose(c.min_clearance(q, o, check_limits=False), ref, atol=1e-9)
            assert np.array_equal(c.clear(q, o, MARGIN_M, check_limits=False), ref >= MARGIN_M)
        allq = np.concatenate([b[0] for b in batches])
        allo = np.concatenate([np.broadcast_to(b[1], (b[0].shape[0],) + b[1].shape[-2:]) for b in batches])
        d = numpy_min_clearance(robot, spheres, allq, allo)
        compiled = {
            "clear": lambda q, o: chk.clear(q, o, MARGIN_M, check_limits=False),
            "clear_scalar": lambda q, o: old.clear(q, o, MARGIN_M, check_limits=False),
            "min_clearance": lambda q, o: chk.min_clearance(q, o, check_limits=False),
            "min_clearance_scalar": lambda q, o: old.min_clearance(q, o, check_limits=False),
            "fk_compiled": lambda q, o: compiled_sphere_positions(robot, spheres, q),
            "fk_compiled_scalar": lambda q, o: fk_old.positions(q),
        }
        slow = {
            "numpy": lambda q, o: numpy_min_clearance(robot, spheres, q, o),
            "fk_numpy": lambda q, o: sphere_positions(robot, spheres, q, check_limits=False),
        }
        methods = {"numpy": slow["numpy"], **compiled, "fk_numpy": slow["fk_numpy"]}  # the printed order
        res = {"batches": len(batches), "configs": int(allq.shape[0]),
               "fraction_below_margin": float(np.mean(d < MARGIN_M)), "median_min_clearance_m": float(np.median(d)),
               "one_obstacle_set_per_batch": batches[0][1].ndim == 2}
        res.update(timed_interleaved(compiled, batches, args.repeats))
        res.update(timed_interleaved(slow, batches, max(3, args.repeats // 3)))
        base = res["numpy"]["configs_per_s_median"]
        res["ratio_vs_numpy"] = {m: res[m]["configs_per_s_median"] / base for m in methods if m != "numpy"}
        res["ratio_blocked_vs_scalar"] = {m: res[m]["configs_per_s_median"] / res[m + "_scalar"]["configs_per_s_median"]
                                          for m in ("clear", "min_clearance", "fk_compiled")}
        res["ratio_fk_compiled_vs_fk_numpy"] = (res["fk_compiled"]["configs_per_s_median"]
                                                / res["fk_numpy"]["configs_per_s_median"])
        out[name] = res
        print(f"{name}: {res['configs']} configurations, {100 * res['fraction_below_margin']:.1f} % below {MARGIN_M} m; "
              f"configurations/s (median | p99, best):", flush=True)
        for m in methods:
            r = res[m]
            ratio = "" if m == "numpy" else f"  x{res['ratio_vs_numpy'][m]:.1f} vs numpy"
            if m in res["ratio_blocked_vs_scalar"]:
                ratio += f", x{res['ratio_blocked_vs_scalar'][m]:.2f} vs {m}_scalar"
            print(f"  {m:20s} {r['configs_per_s_median'] / 1e3:9.1f} k | {r['configs_per_s_p99'] / 1e3:9.1f} k"
                  f" (best {r['configs_per_s_best'] / 1e3:7.1f} k)"
                  f"  (calibration {r['calibration_ms']:.1f} ms){ratio}", flush=True)
    return out


def bench_narrowphase(args, robot, spheres, ds) -> dict:
    """Path evaluations of expert plans against the library forecast (366 spheres), numpy vs numba."""
    from hybrid_planner.forecast import with_terminal_hold
    from hybrid_planner.robot.limits import STEPS_PER_PHASE as T
    from hybrid_planner.motion_library import MotionLibraryForecast
    from hybrid_planner.refinement.config import RefineConfig
    from hybrid_planner.refinement.geometry import SphereGeometry

    t0 = time.perf_counter()
    fc = MotionLibraryForecast.default()
    build_s = time.perf_counter() - t0
    cfg = RefineConfig()
    kw = dict(threshold=cfg.activation_distance_m, resolve_lb=cfg.path_margin_m, spacing=cfg.spacing_m,
              min_substeps=cfg.min_substeps, max_bisections=cfg.max_bisections, stop_below=cfg.margin_m)
    probs = []
    for e in [int(e) for e in ds.split("eval")]:
        g = ds.ghost_spheres_episode(e)
        for k in range(3):
            if len(probs) >= args.phases:
                break
            s0 = k * T
            before = g[max(0, s0 - 8):s0]
            seen = np.concatenate([before, g[s0:s0 + 1]])
            obst = with_terminal_hold(fc(seen, T + 1 + before.shape[0])[before.shape[0]:], T)
            probs.append((ds.phase(e, k).q.astype(float), obst))
    geoms = {b: SphereGeometry(robot, spheres, b) for b in ("numpy", "numba")}
    # the alternative considered: the compiled scan form (exact nearest sphere per close robot group
    # over all obstacles, obstacle groups culled inside the scan) for every N; its lower bounds are
    # tighter, so its samples and pairs may differ from the numpy backend's
    geoms["numba_scan_all"] = SphereGeometry(robot, spheres, "numba")
    geoms["numba_scan_all"].SCAN_ALL_MAX = 1 << 30
    for g in geoms.values():
        g.evaluate(*probs[0], 1, **kw)  # warm-up
    times = {b: [] for b in geoms}
    samples = {b: [] for b in geoms}
    same_pairs = []
    for p_i, (q, obst) in enumerate(probs):
        evs = {}
        for _ in range(args.narrow_repeats):
            for b, g in geoms.items():  # alternating
                t1 = time.perf_counter()
                evs[b] = g.evaluate(q, obst, 1, **kw)
                times[b].append((time.perf_counter() - t1, p_i))
        for b in geoms:
            samples[b].append(evs[b].n_samples)
        same_pairs.append(bool(np.array_equal(evs["numpy"].pair_obstacle, evs["numba"].pair_obstacle)
                               and np.array_equal(evs["numpy"].time, evs["numba"].time)))
    per = {b: np.array([min(t for t, i in times[b] if i == p) for p in range(len(probs))]) for b in geoms}
    res = {"phases": len(probs), "obstacle_spheres": int(probs[0][1].shape[1]), "library_build_s": build_s,
           "calibration_ms": calibration_ms(), "numba_equals_numpy_samples_and_pairs": all(same_pairs),
           "note": "per phase the fastest of narrow_repeats evaluations; the backends alternate"}
    for b in geoms:
        res[f"{b}_median_ms"] = 1e3 * float(np.median(per[b]))
        res[f"{b}_p99_ms"] = 1e3 * float(np.percentile(per[b], 99))
        res[f"{b}_median_samples"] = float(np.median(samples[b]))
        res[f"{b}_total_samples"] = int(np.sum(samples[b]))
        if b != "numpy":
            res[f"ratio_{b}_vs_numpy_median"] = float(np.median(per[b] / per["numpy"]))
    print(f"narrowphase ({res['obstacle_spheres']} obstacle spheres, {len(probs)} phases, median "
          f"{res['numpy_median_samples']:.0f} samples): path evaluation numpy {res['numpy_median_ms']:.2f} ms, "
          f"numba {res['numba_median_ms']:.2f} ms (per-phase ratio {res['ratio_numba_vs_numpy_median']:.2f}), "
          f"numba scan form for all N {res['numba_scan_all_median_ms']:.2f} ms "
          f"({res['numba_scan_all_total_samples']} vs {res['numba_total_samples']} samples in all); "
          f"same samples and pairs: {res['numba_equals_numpy_samples_and_pairs']}; "
          f"calibration {res['calibration_ms']:.1f} ms", flush=True)
    return res


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--batch", type=int, default=4096, help="configurations per ghost (one-ghost workloads)")
    ap.add_argument("--batches", type=int, default=8, help="ghosts (batches) per workload")
    ap.add_argument("--phases", type=int, default=30, help="phases of the narrowphase benchmark (0: skip it)")
    ap.add_argument("--narrow-repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=os.path.join(os.path.dirname(__file__), "results", "checks.json"))
    args = ap.parse_args(argv)
    _kernels.require_numba()
    robot, spheres = load_panda(), load_sphere_model()
    ds = load_dataset("collision_avoidance")
    res = {"margin_m": MARGIN_M, "threads": 1, "numba_num_threads": os.environ.get("NUMBA_NUM_THREADS"),
           "calibration_ms": calibration_ms(),
           "command": "python benchmarks/bench_checks.py " + " ".join(argv if argv is not None else __import__("sys").argv[1:]),
           "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine(),
                       "cpus": os.cpu_count(), "load_average": list(os.getloadavg())}}
    res["checks"] = bench_checks(args, robot, spheres, ds)
    if args.phases:
        res["narrowphase_366"] = bench_narrowphase(args, robot, spheres, ds)
    res["machine"]["load_average_end"] = list(os.getloadavg())
    write_results(res, args.json)
    return res


if __name__ == "__main__":
    main()

"""Inference speed of the diffusion policies: DDIM sampling at batch 1 and best-of-16 in one call.

For each model, each batch size ``n`` (proposals from one history in ONE call; default 1 and 16),
each number of DDIM steps (default 10) and each sampler (``fast/torch``: the default exact sampler of
``hybrid_planner.policies.sampling``; ``fast/onnx``: the same sampler exported as one graph and run by
ONNX Runtime, ``DiffusionPolicy(runtime="onnx")``; ``reference/torch``: the loop of network calls and
diffusers' ``DDIMScheduler.step``, ``--reference``), the median and p99 wall time of
``policy.sample_actions(history, n, generator)`` — history validation, float64 normalisation,
the observation encoding, the denoising steps, denormalisation (and quaternion canonicalisation for
Cartesian models); no IK. Shipped checkpoints are used when present, else freshly initialised
models of the ``cpu-small`` preset (same architecture, same cost). Targets (issue 14): one sample
<= 8 ms, best-of-16 <= 15 ms, 1 thread.

Beside every absolute time: ``benchmarks/calibration.py``'s fixed workload (twenty 256 x 256 float64
matrix products; 16-21 ms on a quiet machine of this kind), measured before and after the run,
the 1-minute load average and the process CPU time per call. On a shared machine the wall time is
inflated by waiting for a core; rerun quiet for the numbers to report.

    python benchmarks/bench_policy.py --threads 1                                  # the issue-14 table
    python benchmarks/bench_policy.py --threads 1 --models joint-transformer --steps 10 5 3 --reference
    python benchmarks/bench_policy.py --threads 1 --runtime torch onnx --models joint-transformer joint-unet
    python benchmarks/bench_policy.py --threads 1 --repeats 200 --json benchmarks/results/policy_speed.json
    python benchmarks/bench_policy.py --write-golden       # golden outputs of the shipped default (tests/data)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np


def _baseline(torch, repeats: int = 30) -> float:
    a = torch.randn(256, 256)
    b = torch.randn(256, 256)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(64):
            a @ b
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _policy(name, torch):
    from hybrid_planner.policies import load_policy, preset, shipped_models
    from hybrid_planner.policies.data import synthetic_phases
    from hybrid_planner.policies.diffusion import DiffusionModel
    from hybrid_planner.policies.policy import DiffusionPolicy
    from hybrid_planner.policies.train import fit_normalizers

    if name in shipped_models():
        return load_policy(name), "shipped"
    cfg = preset(name, "cpu-small")
    torch.manual_seed(0)
    return DiffusionPolicy(DiffusionModel(cfg, *fit_normalizers(synthetic_phases(4, seed=0), cfg.space, cfg.rotation))), "untrained cpu-small"


def _times(fn, repeats: int):
    wall, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return np.asarray(wall), np.asarray(cpu)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="*", default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=100)
    ap.add_argument("--n", type=int, nargs="*", default=[1, 16], help="proposals per call (one history)")
    ap.add_argument("--steps", type=int, nargs="*", default=[10], help="DDIM steps (10: the shipped default)")
    ap.add_argument("--reference", action="store_true", help="also time the reference loop (fast=False)")
    ap.add_argument("--runtime", nargs="*", default=["torch", "onnx"], choices=["torch", "onnx"],
                    help="what runs the fast sampler (onnx: DiffusionPolicy(runtime='onnx'), the same samples)")
    ap.add_argument("--json", default="benchmarks/results/policy_speed.json")
    ap.add_argument("--write-golden", action="store_true")
    args = ap.parse_args(argv)

    import torch

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from calibration import calibration_ms

    from hybrid_planner.policies import MODEL_NAMES
    from hybrid_planner.policies.data import synthetic_phases

    torch.set_num_threads(args.threads)
    if args.write_golden:
        return _write_golden(torch)
    hist = synthetic_phases(1, seed=3).history(0, 8)
    cal0 = calibration_ms()
    base = _baseline(torch)
    rows = []
    print(f"torch {torch.__version__}, {args.threads} threads, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}; "
          f"calibration {cal0:.1f} ms (quiet: 16-21); torch matmul baseline {1e3 * base:.2f} ms")
    print(f"{'model':<22}{'sampler':<15}{'steps':>6}{'n':>4}{'median ms':>11}{'p99 ms':>9}{'cpu ms':>8}"
          f"{'ms/sample':>10}{'calib ms':>9}{'load':>6}")
    samplers = [("fast", r) for r in args.runtime] + ([("reference", "torch")] if args.reference else [])
    for name in args.models or MODEL_NAMES:
        pol, source = _policy(name, torch)
        policies = {"torch": pol}
        if "onnx" in args.runtime:
            from hybrid_planner.policies.policy import DiffusionPolicy

            policies["onnx"] = DiffusionPolicy(pol.model, pol.meta, runtime="onnx")
        for steps in args.steps:
            for n in args.n:
                for sampler, runtime in samplers:
                    gen = torch.Generator().manual_seed(0)
                    fast = sampler == "fast"
                    p_run = policies[runtime]

                    def call():
                        if fast:
                            p_run.sample_actions(hist, n=n, generator=gen, num_inference_steps=steps)
                        else:  # the reference loop, with the same validation and normalisation
                            with torch.inference_mode():
                                h = torch.from_numpy(hist[None])
                                pol.model.sample(h, n=n, generator=gen, num_inference_steps=steps, fast=False).numpy()

                    t_warm = time.perf_counter()
                    for _ in range(5):  # (the onnx runtime exports the graph of a new shape here, or reads it)
                        call()
                    t_warm = time.perf_counter() - t_warm
                    wall, cpu = _times(call, args.repeats)
                    cal = calibration_ms()
                    row = {"model": name, "source": source, "n_parameters": pol.n_parameters, "n": n,
                           "inference_steps": steps, "sampler": sampler, "runtime": runtime, "warmup_s": t_warm,
                           "median_ms": 1e3 * float(np.median(wall)), "p99_ms": 1e3 * float(np.percentile(wall, 99)),
                           "p10_ms": 1e3 * float(np.percentile(wall, 10)), "cpu_ms_median": 1e3 * float(np.median(cpu)),
                           "ratio_to_baseline": float(np.median(wall)) / base, "calibration_ms_after": cal,
                           "load_average_1min": os.getloadavg()[0], "repeats": args.repeats}
                    rows.append(row)
                    print(f"{name:<22}{sampler + '/' + runtime:<15}{steps:>6}{n:>4}{row['median_ms']:>11.2f}{row['p99_ms']:>9.2f}"
                          f"{row['cpu_ms_median']:>8.2f}{row['median_ms'] / n:>10.2f}{cal:>9.1f}{row['load_average_1min']:>6.2f}")
    out = {"benchmark": "policy DDIM sampling, one history, n proposals in one call, normalisation included",
           "threads": args.threads, "cpus": os.cpu_count(), "load_average_1min": os.getloadavg()[0],
           "torch": torch.__version__, "machine": platform.processor() or platform.machine(),
           "calibration_ms_before": cal0, "calibration_ms_quiet_reference": "16-21 (README)",
           "baseline_ms": 1e3 * base, "results": rows,
           "targets_ms": {"n=1": 8, "n=16": 15}, "thesis_ms_rtx_a4000": {"transformer": 70, "unet": 99}}
    if args.json:
        p = Path(args.json)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(out, indent=1) + "\n")
        print(f"wrote {p}")
    return 0


def _write_golden(torch) -> int:
    from hybrid_planner.policies import load_policy
    from hybrid_planner.policies.data import synthetic_phases

    pol = load_policy("joint-transformer")
    hist = synthetic_phases(1, seed=3).history(0, 8)
    out = pol.sample_actions(hist, n=2, generator=torch.Generator().manual_seed(0))
    p = Path(__file__).resolve().parent.parent / "tests" / "data" / "golden_joint_transformer.json"
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps({"seed": 0, "history": hist.tolist(), "actions": out.tolist(),
                             "weights_sha256": pol.meta.get("weights_sha256")}) + "\n")
    print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

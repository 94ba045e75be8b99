"""Inference speed of the diffusion policies: one 10-step DDIM sample at batch 1, normalisation included.

For each model: the median (and 10th percentile) wall time of ``policy.sample_actions(history, n=1,
generator)`` — history validation, normalisation, the observation encoding, 10 denoising steps
with diffusers' DDIMScheduler, denormalisation (and quaternion canonicalisation for Cartesian
models); no IK. Shipped checkpoints are used when present, else freshly initialised models of the
``cpu-small`` preset (same architecture, same cost). The thesis measured 70 ms (transformer) and
99 ms (U-Net) on an RTX A4000; the goal here is <= 25 ms for the transformer on 2 CPU cores.

Baseline in the same process: a fixed float32 matmul workload (64 products of 256 x 256 matrices);
``ratio`` = sample time / baseline time, comparable across machines and background load. The
process CPU time per sample is printed too (with other jobs on the machine the wall time is
inflated by waiting for a core; the CPU time much less so).

    python benchmarks/bench_policy.py                      # 2 threads, all four models
    python benchmarks/bench_policy.py --threads 1 --repeats 200 --json benchmarks/results/policy_speed.json
    python benchmarks/bench_policy.py --n 16               # 16 proposals per call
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="*", default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=100)
    ap.add_argument("--n", type=int, default=1, help="proposals per call")
    ap.add_argument("--json", default="benchmarks/results/policy_speed.json")
    ap.add_argument("--write-golden", action="store_true")
    args = ap.parse_args(argv)

    import torch

    from hybrid_planner.policies import MODEL_NAMES
    from hybrid_planner.policies.data import synthetic_phases

    torch.set_num_threads(args.threads)
    if args.write_golden:
        return _write_golden(torch)
    hist = synthetic_phases(1, seed=3).history(0, 8)
    base = _baseline(torch)
    rows = []
    print(f"torch {torch.__version__}, {args.threads} threads, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}; "
          f"baseline (64 x 256^3 matmul) {1e3 * base:.2f} ms")
    print(f"{'model':<24}{'source':<22}{'params':>10}{'median ms':>11}{'p10 ms':>9}{'cpu ms':>9}{'ratio':>8}")
    for name in args.models or MODEL_NAMES:
        pol, source = _policy(name, torch)
        gen = torch.Generator().manual_seed(0)
        for _ in range(5):
            pol.sample_actions(hist, n=args.n, generator=gen)
        wall, cpu = [], []
        for _ in range(args.repeats):
            c0, t0 = time.process_time(), time.perf_counter()
            pol.sample_actions(hist, n=args.n, generator=gen)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        med = float(np.median(wall))
        row = {"model": name, "source": source, "n_parameters": pol.n_parameters, "n": args.n,
               "median_ms": 1e3 * med, "p10_ms": 1e3 * float(np.percentile(wall, 10)),
               "cpu_ms_median": 1e3 * float(np.median(cpu)), "ratio_to_baseline": med / base,
               "inference_steps": pol.config.diffusion.num_inference_steps}
        rows.append(row)
        print(f"{name:<24}{source:<22}{pol.n_parameters:>10,}{row['median_ms']:>11.2f}{row['p10_ms']:>9.2f}"
              f"{row['cpu_ms_median']:>9.2f}{row['ratio_to_baseline']:>8.2f}")
    out = {"benchmark": "policy 10-step DDIM sample, batch 1, normalisation included", "threads": args.threads,
           "cpus": os.cpu_count(), "load_average_1min": os.getloadavg()[0], "torch": torch.__version__,
           "machine": platform.processor() or platform.machine(), "baseline_ms": 1e3 * base, "results": rows,
           "thesis_ms_rtx_a4000": {"transformer": 70, "unet": 99}, "goal_ms_transformer_2_cores": 25}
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

"""Benchmark: the policies' EMA (diffusers' ``EMAModel`` behind :class:`hybrid_planner.policies.ema.EMA`)
against the hand-written rule it replaced (one ``torch._foreach_lerp_`` per update, kept below as
:class:`LerpEMA`), on tiny synthetic-data models. Three checks, one thread:

* ``schedule`` — the decay of every update 0..2e5 for power 2/3, 0.75, 1 and inv_gamma 1, 2.5
  (number of steps where they differ; want 0);
* ``weights`` — after ``--steps`` AdamW steps on random gradients of a tiny joint transformer: the
  largest absolute difference and the number of elements not bitwise equal;
* ``time`` — microseconds per update (best and median of 15 interleaved repeats of 100, and the
  median ratio of the repeats) on the tiny model
  and on the ``cpu-small`` transformer, with ``EMAModel(foreach=False)`` beside them.

Run: ``.venv/bin/python benchmarks/bench_ema.py`` (about 30 s). The figures quoted in
``hybrid_planner/policies/ema.py`` and docs/policies.md came from it (torch 2.13 CPU, diffusers 0.43).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import torch

from hybrid_planner.policies import preset
from hybrid_planner.policies.config import EncoderConfig, TransformerConfig
from hybrid_planner.policies.data import synthetic_phases
from hybrid_planner.policies.diffusion import DiffusionModel
from hybrid_planner.policies.ema import EMA
from hybrid_planner.policies.train import fit_normalizers


class LerpEMA:
    """The hand-written EMA this package used before (the reference): the same decay formula,
    ``ema.lerp_(w, 1 - d)``, and an exact copy when ``d == 0``."""

    def __init__(self, model: torch.nn.Module, max_decay: float, power: float, inv_gamma: float):
        self.model = copy.deepcopy(model).requires_grad_(False)
        self.max_decay, self.power, self.inv_gamma, self.step = max_decay, power, inv_gamma, 0

    def decay(self, step: int) -> float:
        return 0.0 if step <= 0 else min(self.max_decay, max(0.0, 1.0 - (1.0 + step / self.inv_gamma) ** -self.power))

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        d = self.decay(self.step)
        ema_p, new_p = list(self.model.parameters()), [p.detach() for p in model.parameters()]
        torch._foreach_copy_(ema_p, new_p) if d == 0.0 else torch._foreach_lerp_(ema_p, new_p, 1.0 - d)
        for b_ema, b in zip(self.model.buffers(), model.buffers()):
            b_ema.copy_(b)
        self.step += 1


def make_model(size: str | None) -> DiffusionModel:
    """A joint transformer on synthetic phases: ``size`` None is the tests' tiny one (45,855 parameters)."""
    cfg = preset("joint-transformer", size or "cpu-small")
    if size is None:
        cfg = cfg.replace(encoder=EncoderConfig(row_hidden=32, row_dim=8, cond_dim=32, step_embed_dim=8),
                          transformer=TransformerConfig(n_layer=1, n_head=2, n_emb=32), size="custom")
    torch.manual_seed(0)
    return DiffusionModel(cfg, *fit_normalizers(synthetic_phases(6, seed=0), cfg.space, cfg.rotation))


def check_schedule() -> None:
    lin = torch.nn.Linear(2, 2)
    for inv_gamma in (1.0, 2.5):
        for power in (2 / 3, 0.75, 1.0):
            ours, ref = EMA(lin, 0.999, power, inv_gamma), LerpEMA(lin, 0.999, power, inv_gamma)
            bad = sum(ours.decay(k) != ref.decay(k) for k in range(200_001))
            print(f"schedule  inv_gamma {inv_gamma}  power {power:.3f}: {bad} of 200001 steps differ")


def check_weights(steps: int) -> None:
    out = {}
    for name, cls in (("EMA", EMA), ("lerp", LerpEMA)):
        model = make_model(None)
        opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
        ema = cls(model, 0.999, 0.75, 1.0)
        g = torch.Generator().manual_seed(0)
        for _ in range(steps):
            loss = sum((p * torch.randn(p.shape, generator=g)).sum() for p in model.parameters())
            opt.zero_grad()
            loss.backward()
            opt.step()
            ema.update(model)
        out[name] = [p.detach().clone() for p in ema.model.parameters()]
    diff = max(float((a - b).abs().max()) for a, b in zip(out["EMA"], out["lerp"]))
    neq = sum(int((a != b).sum()) for a, b in zip(out["EMA"], out["lerp"]))
    total = sum(a.numel() for a in out["EMA"])
    print(f"weights   {steps} AdamW steps: max |diff| {diff:.3g}, {neq} of {total} elements not bitwise equal")


def check_time(size: str | None, n: int = 100, repeats: int = 15) -> None:
    from diffusers.training_utils import EMAModel

    model = make_model(size)
    ours, ref = EMA(model, 0.999), LerpEMA(model, 0.999, 0.75, 1.0)
    loop = EMAModel(copy.deepcopy(model).parameters(), decay=0.999, use_ema_warmup=True, power=0.75, foreach=False)
    fns = {"EMA (EMAModel foreach)": lambda: ours.update(model), "hand-written lerp": lambda: ref.update(model),
           "EMAModel foreach=False": lambda: loop.step(model.parameters())}
    times: dict[str, list[float]] = {k: [] for k in fns}
    for f in fns.values():
        for _ in range(20):
            f()
    for _ in range(repeats):
        for k, f in fns.items():
            t0 = time.perf_counter()
            for _ in range(n):
                f()
            times[k].append((time.perf_counter() - t0) / n * 1e6)
    n_par = sum(p.numel() for p in model.parameters())
    cols = ", ".join(f"{k} {min(v):.0f} us (median {statistics.median(v):.0f})" for k, v in times.items())
    ratio = statistics.median(a / b for a, b in zip(times["EMA (EMAModel foreach)"], times["hand-written lerp"]))
    print(f"time      {size or 'tiny'} ({n_par} parameters): {cols}; EMA / lerp {ratio:.2f} (median of the "
          f"{repeats} interleaved repeats)")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=300, help="AdamW steps of the weights check")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    check_schedule()
    check_weights(args.steps)
    check_time(None)
    check_time("cpu-small")


if __name__ == "__main__":
    main()

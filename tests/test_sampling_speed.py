"""The fast DDIM sampler (hybrid_planner.policies.sampling) against the reference loop and diffusers:
the step itself, whole samples of tiny and shipped models, the caches, and the work it saves."""

import numpy as np
import pytest
import torch

from hybrid_planner.policies import load_policy, preset
from hybrid_planner.policies.config import DiffusionConfig, EncoderConfig, TransformerConfig, UNetConfig

torch.set_num_threads(1)


def _tiny(name, **diffusion):
    cfg = preset(name, "cpu-small")
    return cfg.replace(encoder=EncoderConfig(row_hidden=32, row_dim=8, cond_dim=32, step_embed_dim=8, activation="silu"),
                       unet=UNetConfig(down_dims=(16, 32, 128), n_groups=4, step_embed_dim=16, activation="mish"),
                       transformer=TransformerConfig(n_layer=2, n_head=2, n_emb=32, activation="gelu", p_drop_attn=0.0),
                       diffusion=DiffusionConfig(**diffusion), size="custom")


@pytest.fixture(scope="module")
def phases():
    from hybrid_planner.policies.data import synthetic_phases

    return synthetic_phases(4, seed=0), synthetic_phases(2, seed=1)


def _model(name, phases, **diffusion):
    from hybrid_planner.policies.diffusion import DiffusionModel
    from hybrid_planner.policies.train import fit_normalizers

    torch.manual_seed(0)
    cfg = _tiny(name, **diffusion)
    m = DiffusionModel(cfg, *fit_normalizers(phases[0], cfg.space, cfg.rotation)).eval()
    with torch.no_grad():  # non-trivial weights everywhere (the init zeroes biases and positions)
        for p in m.net.parameters():
            p.add_(0.05 * torch.randn(p.shape))
    return m


@pytest.mark.parametrize("steps", [10, 5, 3, 1])
def test_ddim_step_matches_diffusers_on_the_same_noise(steps):
    from hybrid_planner.policies.diffusion import make_schedulers
    from hybrid_planner.policies.sampling import ddim_coefficients, ddim_step

    _, sched = make_schedulers(DiffusionConfig(num_inference_steps=steps))
    coeffs = ddim_coefficients(sched)
    assert [c.timestep for c in coeffs] == sched.timesteps.tolist()
    g = torch.Generator().manual_seed(steps)
    x = 1.5 * torch.randn(4, 34, 7, generator=g)
    ref = x.clone()
    for c, k in zip(coeffs, sched.timesteps):
        eps = torch.randn(4, 34, 7, generator=g)
        ref = sched.step(eps, k, ref, eta=0.0).prev_sample
        x = ddim_step(x, eps, c, 1.0)
        np.testing.assert_allclose(x.numpy(), ref.numpy(), rtol=0, atol=1e-6)
    assert float(x.abs().max()) <= 1.0 + 1e-6  # the last step returns the clipped clean sample
    # the last step lands on the clean sample: alpha_prev = 1 (set_alpha_to_one), no noise direction left
    assert coeffs[-1].sqrt_alpha_prev == 1.0 and coeffs[-1].direction == 0.0


@pytest.mark.parametrize("name", ["joint-transformer", "joint-unet", "cartesian-transformer"])
@pytest.mark.parametrize("steps", [None, 3])
def test_fast_sampler_equals_the_reference_loop(name, steps, phases):
    m = _model(name, phases)
    hist = torch.from_numpy(np.stack([phases[1].history(0, 0), phases[1].history(1, 21)]))
    with torch.inference_mode():
        for n in (1, 3):
            fast = m.sample(hist, n=n, generator=torch.Generator().manual_seed(5), num_inference_steps=steps)
            ref = m.sample(hist, n=n, generator=torch.Generator().manual_seed(5), num_inference_steps=steps, fast=False)
            assert fast.shape == ref.shape == (2, n, 34, 7)
            np.testing.assert_allclose(fast.numpy(), ref.numpy(), rtol=0, atol=2e-5)
            assert float((ref[0] - ref[1]).abs().max()) > 1e-2  # the two histories give different samples


def test_fast_sampler_follows_weight_changes(phases):
    """The per-schedule cache is rebuilt when the weights change in place (EMA, load_state_dict)."""
    m = _model("joint-transformer", phases)
    hist = torch.from_numpy(phases[1].history(0, 4)[None])
    g = lambda: torch.Generator().manual_seed(1)
    with torch.inference_mode():
        before = m.sample(hist, generator=g())
    with torch.no_grad():
        m.net.time_emb.freqs  # a buffer: not a weight
        for p in m.net.memory_encoder.parameters():
            p.mul_(1.5)
    with torch.inference_mode():
        after = m.sample(hist, generator=g())
        ref = m.sample(hist, generator=g(), fast=False)
    assert float((after - before).abs().max()) > 1e-4
    np.testing.assert_allclose(after.numpy(), ref.numpy(), rtol=0, atol=2e-5)


def test_stochastic_ddim_and_ddpm_keep_the_reference_loop(phases):
    from hybrid_planner.policies.sampling import supports_fast

    m = _model("joint-unet", phases, eta=0.5)
    assert not supports_fast(m, "ddim")
    m0 = _model("joint-unet", phases)
    assert supports_fast(m0, "ddim") and not supports_fast(m0, "ddpm")
    m0.net.train()
    assert not supports_fast(m0, "ddim")


def test_shipped_default_fast_equals_reference_and_golden():
    """The shipped joint-transformer: fast and reference samples agree on the golden history, batch 1 and 16."""
    import json
    from pathlib import Path

    g = json.loads((Path(__file__).parent / "data" / "golden_joint_transformer.json").read_text())
    pol = load_policy("joint-transformer")
    hist = torch.from_numpy(np.asarray(g["history"])[None])
    out = {}
    with torch.inference_mode():
        for n in (2, 16):
            fast = pol.model.sample(hist, n=n, generator=torch.Generator().manual_seed(g["seed"]))
            ref = pol.model.sample(hist, n=n, generator=torch.Generator().manual_seed(g["seed"]), fast=False)
            np.testing.assert_allclose(fast.numpy(), ref.numpy(), rtol=0, atol=1e-5)
            out[n] = fast
    np.testing.assert_allclose(out[2][0].double().numpy(), np.asarray(g["actions"]), atol=1e-5)
    # and through the public call (validation, float64 normalisation, denormalisation)
    np.testing.assert_allclose(pol.sample_actions(np.asarray(g["history"]), n=2, generator=pol.make_generator(g["seed"])),
                               np.asarray(g["actions"]), atol=1e-5)


class _CountOps(torch.utils._python_dispatch.TorchDispatchMode):
    def __init__(self):
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.count += 1
        return func(*args, **(kwargs or {}))


@pytest.mark.parametrize("name", ["joint-transformer", "joint-unet"])
def test_fast_sampler_does_less_work(name):
    """What the speed comes from, counted instead of timed (timings depend on the machine's load):
    the shipped models' 10-step sample at batch 1 and best-of-16 in one call. The transformer
    dispatches far fewer torch operations; both do no more floating-point work than the
    reference (nothing is repeated per sample), and 16 samples take the same operations as 1."""
    from torch.utils.flop_counter import FlopCounterMode

    from hybrid_planner.policies.data import synthetic_phases

    pol = load_policy(name)
    hist = torch.from_numpy(synthetic_phases(1, seed=3).history(0, 8)[None])
    counts, flops = {}, {}
    with torch.inference_mode():
        for n in (1, 16):
            for fast in (True, False):
                pol.model.sample(hist, n=n, generator=torch.Generator().manual_seed(0), fast=fast)  # warm caches
                with _CountOps() as c:
                    pol.model.sample(hist, n=n, generator=torch.Generator().manual_seed(0), fast=fast)
                with FlopCounterMode(display=False) as fc:
                    pol.model.sample(hist, n=n, generator=torch.Generator().manual_seed(0), fast=fast)
                counts[n, fast], flops[n, fast] = c.count, fc.get_total_flops()
    for n in (1, 16):
        assert flops[n, True] <= flops[n, False], flops
        if name == "joint-transformer":
            assert counts[n, True] < 0.75 * counts[n, False], counts
    assert counts[1, True] == counts[16, True]  # one batched call: the same operations for 16 samples
    assert 15 * flops[1, True] < flops[16, True] < 16 * flops[1, True]  # the shared encoder runs once

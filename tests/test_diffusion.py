"""Diffusion maths of the policies against independent references: schedule, noising, DDIM step,
EMA, normaliser, the lean decoder block, and the on-the-fly history masking."""

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("diffusers")

from hybrid_planner.observation import OBS_DIM, OBS_LAYOUT
from hybrid_planner.policies.config import DiffusionConfig, EncoderConfig, PolicyConfig, TransformerConfig
from hybrid_planner.policies.normalizer import MinMaxNormalizer

torch.set_num_threads(1)


def cosine_alphas_bar(T, s=0.008):
    """Nichol & Dhariwal's squared-cosine schedule, written independently of diffusers."""
    f = lambda t: math.cos((t / T + s) / (1 + s) * math.pi / 2) ** 2
    betas = np.array([min(1 - f(i + 1) / f(i), 0.999) for i in range(T)])
    return np.cumprod(1 - betas)


def test_schedulers_are_the_thesis_setup():
    from hybrid_planner.policies.diffusion import make_schedulers

    ddpm, ddim = make_schedulers(DiffusionConfig())
    assert ddpm.config.num_train_timesteps == 100 and ddpm.config.prediction_type == "epsilon"
    assert ddpm.config.clip_sample and ddim.config.clip_sample
    np.testing.assert_allclose(ddpm.alphas_cumprod.numpy(), cosine_alphas_bar(100), rtol=1e-5, atol=1e-7)
    assert ddim.timesteps.tolist() == [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]


def test_add_noise_is_closed_form():
    from hybrid_planner.policies.diffusion import make_schedulers

    ddpm, _ = make_schedulers(DiffusionConfig())
    x0, eps = torch.randn(5, 34, 7, dtype=torch.float64), torch.randn(5, 34, 7, dtype=torch.float64)
    k = torch.tensor([0, 10, 50, 90, 99])
    ab = torch.tensor(cosine_alphas_bar(100))[k][:, None, None]
    np.testing.assert_allclose(ddpm.add_noise(x0, eps, k).numpy(), (ab.sqrt() * x0 + (1 - ab).sqrt() * eps).numpy(),
                               rtol=1e-5, atol=2e-6)  # diffusers keeps alphas_cumprod in float32


def test_ddim_step_matches_hand_formula_with_clipping():
    from hybrid_planner.policies.diffusion import make_schedulers

    _, ddim = make_schedulers(DiffusionConfig())
    ab = cosine_alphas_bar(100)
    g = torch.Generator().manual_seed(0)
    x = 2.0 * torch.randn(2, 34, 7, generator=g, dtype=torch.float64)
    eps = torch.randn(2, 34, 7, generator=g, dtype=torch.float64)
    for i, k in enumerate(ddim.timesteps.tolist()):
        prev = ddim.timesteps[i + 1].item() if i + 1 < len(ddim.timesteps) else None
        a_t, a_p = ab[k], (ab[prev] if prev is not None else 1.0)
        x0 = np.clip((x.numpy() - math.sqrt(1 - a_t) * eps.numpy()) / math.sqrt(a_t), -1, 1)
        want = math.sqrt(a_p) * x0 + math.sqrt(1 - a_p) * eps.numpy()  # eta = 0, unclipped eps (Chi et al.)
        got = ddim.step(eps, k, x, eta=0.0).prev_sample
        np.testing.assert_allclose(got.numpy(), want, rtol=1e-5, atol=1e-6)
        x = got
    assert float(x.abs().max()) <= 1.0 + 1e-9  # the last step returns the clipped clean sample


def test_ema_follows_power_law_warmup():
    from hybrid_planner.policies.ema import EMA

    lin = torch.nn.Linear(3, 2)
    ema = EMA(lin, max_decay=0.999, power=0.75, inv_gamma=1.0)
    assert ema.decay(0) == 0.0
    assert ema.decay(10) == pytest.approx(1 - 11 ** -0.75)
    assert ema.decay(10**9) == 0.999
    ref = [p.detach().clone() for p in lin.parameters()]
    for step in range(5):
        with torch.no_grad():
            for p in lin.parameters():
                p.add_(1.0)
        d = ema.decay()
        ref = [p.detach().clone() if d == 0 else d * r + (1 - d) * p.detach() for r, p in zip(ref, lin.parameters())]
        ema.update(lin)
    for r, p in zip(ref, ema.model.parameters()):
        torch.testing.assert_close(p, r)


def test_normalizer_maps_training_range_to_unit_interval():
    rng = np.random.default_rng(0)
    data = rng.normal(size=(50, 34, 5)) * [1, 2, 3, 4, 0]  # last dimension constant (0)
    n = MinMaxNormalizer.fit(data)
    y = n.normalize(data)
    np.testing.assert_allclose(y[..., :4].reshape(-1, 4).min(0), -1, atol=1e-12)
    np.testing.assert_allclose(y[..., :4].reshape(-1, 4).max(0), 1, atol=1e-12)
    np.testing.assert_allclose(y[..., 4], 0.0)
    np.testing.assert_allclose(n.unnormalize(y), data, atol=1e-12)
    back = MinMaxNormalizer.from_dict(n.to_dict())
    np.testing.assert_array_equal(back.min, n.min), np.testing.assert_array_equal(back.max, n.max)


def test_decoder_block_equals_torch_transformer_decoder_layer():
    from hybrid_planner.policies.networks.transformer import DecoderBlock

    d, h = 32, 4
    torch.manual_seed(0)
    ref = torch.nn.TransformerDecoderLayer(d, h, 4 * d, 0.0, activation="gelu", batch_first=True, norm_first=True).eval()
    blk = DecoderBlock(d, h, 4 * d, 0.0).eval()
    with torch.no_grad():
        blk.norm1.load_state_dict(ref.norm1.state_dict()), blk.norm2.load_state_dict(ref.norm2.state_dict())
        blk.norm3.load_state_dict(ref.norm3.state_dict())
        blk.qkv.weight.copy_(ref.self_attn.in_proj_weight), blk.qkv.bias.copy_(ref.self_attn.in_proj_bias)
        blk.self_out.load_state_dict(ref.self_attn.out_proj.state_dict())
        W, b = ref.multihead_attn.in_proj_weight, ref.multihead_attn.in_proj_bias
        blk.q_cross.weight.copy_(W[:d]), blk.q_cross.bias.copy_(b[:d])
        blk.kv_cross.weight.copy_(W[d:]), blk.kv_cross.bias.copy_(b[d:])
        blk.cross_out.load_state_dict(ref.multihead_attn.out_proj.state_dict())
        blk.ff[0].load_state_dict(ref.linear1.state_dict()), blk.ff[3].load_state_dict(ref.linear2.state_dict())
        x, mem = torch.randn(3, 34, d), torch.randn(3, 36, d)
        torch.testing.assert_close(blk(x, blk.memory_kv(mem)), ref(x, mem), rtol=1e-5, atol=1e-5)


def test_batch_masking_equals_make_history_then_normalize():
    from hybrid_planner.policies.data import PhaseBatcher, synthetic_phases
    from hybrid_planner.policies.diffusion import DiffusionModel, infer_step
    from hybrid_planner.policies.train import _tensors, fit_normalizers

    ps = synthetic_phases(3, seed=0)
    cfg = PolicyConfig(transformer=TransformerConfig(n_layer=1, n_head=2, n_emb=16),
                       encoder=EncoderConfig(row_hidden=16, row_dim=8))
    model = DiffusionModel(cfg, *fit_normalizers(ps, "joint"))
    rows_n, act_n = _tensors(ps, model, "cpu")
    b = PhaseBatcher(rows_n, act_n, 4)
    p, t = torch.tensor([0, 1, 2, 2]), torch.tensor([0, 5, 33, 17])
    obs, _, act = b.batch(p, t)
    hist = torch.tensor(np.stack([ps.history(int(i), int(s)) for i, s in zip(p, t)]), dtype=torch.float64)
    assert infer_step(hist).tolist() == t.tolist()
    torch.testing.assert_close(obs, model.normalize_history(hist, t), rtol=1e-5, atol=1e-5)
    # unseen rows are zero except the target columns, which are identical in every row
    tgt = OBS_LAYOUT["target"]
    assert float(obs[0, 1:, :tgt.start].abs().max()) == 0.0 and float(obs[0, 1:, tgt.stop:].abs().max()) == 0.0
    torch.testing.assert_close(obs[0, 5, tgt], obs[0, 0, tgt])
    torch.testing.assert_close(act, model.normalize_action(torch.tensor(ps.q[p.numpy()], dtype=torch.float32)))


def test_epoch_visits_every_phase_step_pair_once():
    from hybrid_planner.policies.data import PhaseBatcher

    rows = torch.zeros(5, 34, OBS_DIM)
    act = torch.arange(5, dtype=torch.float32)[:, None, None].expand(5, 34, 7).contiguous()
    b = PhaseBatcher(rows, act, 16)
    seen = []
    for _, t, a in b.epoch(torch.Generator().manual_seed(0)):
        seen += list(zip(a[:, 0, 0].long().tolist(), t.tolist()))
    assert len(seen) == 170 and len(set(seen)) == 170 and len(b) == 11

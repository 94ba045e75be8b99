"""The policies' EMA (diffusers' EMAModel behind hybrid_planner.policies.ema.EMA) against independent
closed forms, and its JSON state round trip (what resume relies on)."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("diffusers")

from hybrid_planner.policies.ema import EMA, STATE_KEYS


def reference_decay(k: int, max_decay: float, power: float, inv_gamma: float) -> float:
    """Chi et al.'s warm-up for the k-th update (k = 0 first): 0, then 1 - (1 + k / inv_gamma) ** -power, capped."""
    return 0.0 if k == 0 else min(max_decay, 1.0 - (1.0 + k / inv_gamma) ** -power)


def weight_sequence(n: int, shape=(3, 4), seed: int = 0) -> np.ndarray:
    """(n, *shape) float32 weights a 'training run' visits, one per update."""
    return np.random.default_rng(seed).normal(size=(n, *shape)).astype(np.float32)


def run_ema(ws: np.ndarray, **kw) -> tuple[EMA, torch.nn.Module]:
    """Feed ``ws`` (n, 3, 4) to an EMA of a bias-free 4 -> 3 Linear, one update per row."""
    lin = torch.nn.Linear(4, 3, bias=False)
    ema = EMA(lin, **kw)
    for w in ws:
        with torch.no_grad():
            lin.weight.copy_(torch.from_numpy(w))
        ema.update(lin)
    return ema, lin


def test_power_one_without_cap_is_the_running_mean():
    # power 1, inv_gamma 1: d_k = k / (k + 1), so the EMA is the plain mean of every weight seen
    ws = weight_sequence(50)
    ema, _ = run_ema(ws, max_decay=1.0, power=1.0, inv_gamma=1.0)
    np.testing.assert_allclose(ema.model.weight.numpy(), ws.astype(np.float64).mean(0), rtol=0, atol=2e-6)


@pytest.mark.parametrize("max_decay, power, inv_gamma", [(0.999, 0.75, 1.0), (0.9, 2 / 3, 2.5), (0.5, 0.75, 1.0)])
def test_matches_closed_form_recursion(max_decay, power, inv_gamma):
    ws = weight_sequence(200, seed=1)
    ema, _ = run_ema(ws, max_decay=max_decay, power=power, inv_gamma=inv_gamma)
    ref = ws[0].astype(np.float64)
    for k in range(1, len(ws)):
        d = reference_decay(k, max_decay, power, inv_gamma)
        ref = d * ref + (1.0 - d) * ws[k]
    assert ema.step == len(ws)
    np.testing.assert_allclose(ema.model.weight.numpy(), ref, rtol=0, atol=1e-5)
    # the cap is reached within the run for max_decay 0.5 and 0.9, so a wrong cap would show above
    assert ema.decay() == pytest.approx(reference_decay(len(ws), max_decay, power, inv_gamma), abs=0, rel=1e-15)


def test_decay_schedule_is_the_reference_one():
    ema = EMA(torch.nn.Linear(2, 2), max_decay=0.999, power=0.75, inv_gamma=1.0)
    for k in [0, 1, 2, 10, 1000, 10_000, 10**9]:
        assert ema.decay(k) == pytest.approx(reference_decay(k, 0.999, 0.75, 1.0), abs=0, rel=1e-15), k
    assert ema.decay() == 0.0 and ema.decay(10**9) == 0.999


def test_first_update_copies_and_the_copy_is_frozen():
    lin = torch.nn.Linear(4, 3)
    ema = EMA(lin)
    assert not ema.model.training and not any(p.requires_grad for p in ema.model.parameters())
    with torch.no_grad():
        lin.weight.add_(1.0)
    ema.update(lin)
    torch.testing.assert_close(ema.model.weight, lin.weight, rtol=0, atol=0)
    assert ema.model.weight.data_ptr() != lin.weight.data_ptr()


def test_buffers_are_copied():
    net = torch.nn.BatchNorm1d(3)
    ema = EMA(net)
    net.running_mean.fill_(2.5)
    ema.update(net)
    torch.testing.assert_close(ema.model.running_mean, torch.full((3,), 2.5))


def test_state_round_trips_through_json_and_resumes_bitwise():
    ws = weight_sequence(40, seed=2)
    full, _ = run_ema(ws, max_decay=0.99, power=0.75, inv_gamma=1.0)
    part, lin = run_ema(ws[:17], max_decay=0.99, power=0.75, inv_gamma=1.0)
    state = json.loads(json.dumps(part.state_dict()))  # what last.safetensors' metadata holds
    assert set(state) == set(STATE_KEYS) and state["optimization_step"] == 17
    resumed = EMA(lin, max_decay=0.99, power=0.75, inv_gamma=1.0)
    resumed.model.load_state_dict(part.model.state_dict())  # the ema.* tensors
    resumed.load_state_dict(state)
    assert resumed.step == 17
    for w in ws[17:]:
        with torch.no_grad():
            lin.weight.copy_(torch.from_numpy(w))
        resumed.update(lin)
    torch.testing.assert_close(resumed.model.weight, full.model.weight, rtol=0, atol=0)


def test_reads_the_state_of_resume_files_written_before_emamodel():
    ema = EMA(torch.nn.Linear(2, 2), max_decay=0.999, power=0.75, inv_gamma=1.0)
    ema.load_state_dict({"step": 7, "max_decay": 0.999, "power": 0.75, "inv_gamma": 1.0})
    assert ema.step == 7 and ema.max_decay == 0.999 and ema.decay() == reference_decay(7, 0.999, 0.75, 1.0)


@pytest.mark.parametrize("bad", [{"nonsense": 1}, {"shadow_params": []}, {"optimization_step": 1.5}, [1, 2]])
def test_bad_state_is_refused(bad):
    ema = EMA(torch.nn.Linear(2, 2))
    with pytest.raises(ValueError):
        ema.load_state_dict(bad)

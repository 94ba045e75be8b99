"""``DiffusionPolicy(runtime="onnx")`` (hybrid_planner.policies.onnx_runtime): the exported graph gives the
fast torch sampler's samples on tiny and shipped models, is cached by weights and shape, follows weight
changes, and its options are checked."""

import numpy as np
import pytest
import torch
from test_sampling_speed import _model, phases  # noqa: F401  (the fixture)

from hybrid_planner.errors import InputError, UnknownNameError
from hybrid_planner.policies import load_policy
from hybrid_planner.policies.onnx_runtime import OnnxSampler

torch.set_num_threads(1)


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HYBRID_PLANNER_CACHE", str(tmp_path))
    return tmp_path / "onnx"


@pytest.mark.parametrize("name", ["joint-transformer", "joint-unet", "cartesian-transformer"])
def test_the_exported_graph_gives_the_torch_samples(name, phases, cache):  # noqa: F811
    m = _model(name, phases)
    runner = OnnxSampler(m)
    hist = torch.from_numpy(np.stack([phases[1].history(0, 0), phases[1].history(1, 21)]))
    with torch.inference_mode():
        for n, steps in ((1, None), (3, 3)):
            g = (torch.Generator().manual_seed(5), torch.Generator().manual_seed(5))
            ref = m.sample(hist, n=n, generator=g[0], num_inference_steps=steps)
            out = m.sample(hist, n=n, generator=g[1], num_inference_steps=steps, runner=runner)
            assert out.shape == ref.shape == (2, n, 34, 7)
            np.testing.assert_allclose(out.numpy(), ref.numpy(), rtol=0, atol=2e-5)
            assert float((out[0] - out[1]).abs().max()) > 1e-2  # the histories matter in the graph too
    assert len(list(cache.glob("*.onnx"))) == 2  # one graph per (histories, samples, steps)


def test_graphs_are_cached_on_disk_and_follow_weight_changes(phases, cache):  # noqa: F811
    m = _model("joint-transformer", phases)
    hist = torch.from_numpy(phases[1].history(0, 4)[None])

    def draw(runner):
        with torch.inference_mode():
            return m.sample(hist, generator=torch.Generator().manual_seed(1), runner=runner)

    first = OnnxSampler(m)
    a = draw(first)
    assert first.export_s > 0
    again = OnnxSampler(m)  # a new sampler of the same weights reads the file
    np.testing.assert_array_equal(draw(again).numpy(), a.numpy())
    assert again.export_s == 0
    with torch.no_grad():
        next(m.net.parameters()).mul_(1.5)  # in place, as EMA and load_state_dict do
    b = draw(first)
    with torch.inference_mode():
        ref = m.sample(hist, generator=torch.Generator().manual_seed(1))
    assert float((b - a).abs().max()) > 1e-3
    np.testing.assert_allclose(b.numpy(), ref.numpy(), rtol=0, atol=2e-5)
    assert len(list(cache.glob("*.onnx"))) == 2


def test_the_shipped_default_samples_the_same_proposals_in_both_runtimes(cache):
    from hybrid_planner.datasets import load_dataset

    ds = load_dataset("collision_avoidance")
    ep = int(ds.split("eval")[0])
    hist = ds.history(ep, 1, t=8)
    torch_pol = load_policy("joint-transformer")
    onnx_pol = load_policy("joint-transformer", runtime="onnx")
    assert "runtime='onnx'" in repr(onnx_pol)
    for n in (1, 4):
        a = torch_pol.sample(hist, n, torch_pol.make_generator(3)).joints
        b = onnx_pol.sample(hist, n, onnx_pol.make_generator(3)).joints
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-5)


def test_inpainting_samples_with_torch_under_the_onnx_runtime(cache):
    from hybrid_planner.datasets import load_dataset

    ds = load_dataset("collision_avoidance")
    hist = ds.history(int(ds.split("eval")[0]), 0, t=8)
    a = load_policy("joint-unet", inpaint=True)
    b = load_policy("joint-unet", inpaint=True, runtime="onnx")
    np.testing.assert_allclose(b.sample(hist, 2, b.make_generator(0)).joints,
                               a.sample(hist, 2, a.make_generator(0)).joints, rtol=0, atol=1e-6)
    assert not list(cache.glob("*.onnx"))  # nothing exported: the known rows need the torch loop


def test_the_runtime_options_are_checked():
    with pytest.raises(UnknownNameError, match="runtime.*'torch', 'onnx'"):
        load_policy("joint-unet", runtime="tensorrt")
    with pytest.raises(InputError, match="onnx_threads"):
        load_policy("joint-unet", runtime="onnx", onnx_threads=0)


def test_a_policy_default_number_of_ddim_steps_is_used_when_the_call_gives_none():
    from hybrid_planner.errors import OutOfRangeError
    from hybrid_planner.policies.data import synthetic_phases

    hist = synthetic_phases(1, seed=3).history(0, 8)
    pol = load_policy("joint-transformer")
    five = load_policy("joint-transformer", num_inference_steps=5)
    np.testing.assert_array_equal(five.sample_actions(hist, 2, five.make_generator(0)),
                                  pol.sample_actions(hist, 2, pol.make_generator(0), num_inference_steps=5))
    assert float(np.abs(five.sample_actions(hist, 2, five.make_generator(0))
                        - pol.sample_actions(hist, 2, pol.make_generator(0))).max()) > 1e-3  # 5 steps are not 10
    np.testing.assert_array_equal(five.sample_actions(hist, 1, five.make_generator(0), num_inference_steps=10),
                                  pol.sample_actions(hist, 1, pol.make_generator(0)))  # the call's own wins
    with pytest.raises(OutOfRangeError, match="num_inference_steps"):
        load_policy("joint-transformer", num_inference_steps=1000)

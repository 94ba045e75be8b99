"""Inpainting the executed steps (``DiffusionPolicy(inpaint=True)``, ``policies.sampling.Known``): the
fast sampler and the reference loop agree, the known rows come back as executed, the other rows
still depend on the noise, and the option is validated."""

import numpy as np
import pytest
import torch

from hybrid_planner.errors import OutOfRangeError, ShapeError
from hybrid_planner.policies import load_policy
from hybrid_planner.policies.actions import encode_actions
from hybrid_planner.policies.policy import _EE_POSE, _JOINTS, canonical_poses

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def phases():
    from hybrid_planner.policies.data import synthetic_phases

    return synthetic_phases(2, seed=3)


def _known(pol, hist):
    past = hist[:, :, _JOINTS] if pol.space == "joint" else canonical_poses(hist[:, :, _EE_POSE])
    return torch.from_numpy(encode_actions(past, pol.space, pol.config.rotation))


@pytest.mark.parametrize("name", ["joint-unet", "joint-transformer", "cartesian-unet"])
def test_inpainted_fast_sampler_equals_the_reference_loop_and_keeps_the_known_rows(name, phases):
    pol = load_policy(name)
    t = (0, 13)
    hist = np.stack([phases.history(0, t[0]), phases.history(1, t[1])])
    h = torch.from_numpy(hist)
    known = _known(pol, hist)
    with torch.inference_mode():
        fast = pol.model.sample(h, n=3, generator=torch.Generator().manual_seed(1), known=known)
        ref = pol.model.sample(h, n=3, generator=torch.Generator().manual_seed(1), known=known, fast=False)
        free = pol.model.sample(h, n=3, generator=torch.Generator().manual_seed(1))
    np.testing.assert_allclose(fast.numpy(), ref.numpy(), rtol=0, atol=2e-5)
    for b in range(2):  # rows 0..t are what was executed (network coordinates), for every sample
        np.testing.assert_allclose(fast[b, :, : t[b] + 1].numpy(),
                                   np.broadcast_to(known[b, : t[b] + 1].float().numpy(), (3, t[b] + 1, 7)),
                                   rtol=0, atol=1e-5)
    assert float((fast[1, 0, 20:] - fast[1, 1, 20:]).abs().max()) > 1e-3  # the future still depends on the noise
    assert float((fast - free).abs().max()) > 1e-3  # and inpainting changed the samples


def test_inpaint_policy_starts_at_the_arm_and_defaults_off(phases):
    t = 9
    hist = phases.history(0, t)
    q_t = hist[t, _JOINTS]
    on = load_policy("joint-unet", inpaint=True)
    off = load_policy("joint-unet")
    assert off.inpaint is False
    a_on = on.sample_actions(hist, n=2, generator=torch.Generator().manual_seed(0))
    a_off = off.sample_actions(hist, n=2, generator=torch.Generator().manual_seed(0))
    np.testing.assert_allclose(a_on[:, t], np.broadcast_to(q_t, (2, 7)), atol=1e-5)
    assert np.abs(a_off[:, t] - q_t).max() > 1e-4  # without it, the model's own row t is off the arm


def test_inpaint_errors(phases):
    with pytest.raises(OutOfRangeError, match="inpaint"):
        load_policy("joint-unet", inpaint="yes")
    pol = load_policy("joint-unet")
    h = torch.from_numpy(phases.history(0, 4)[None])
    with pytest.raises(ShapeError, match="known_n"):
        pol.model.sample(h, known=torch.zeros(1, 33, 7))
    t_idx = torch.tensor([4])
    obs_n = pol.model.normalize_history(h, t_idx)
    with pytest.raises(OutOfRangeError, match="DDIM"):
        pol.model.sample_normalized(obs_n, t_idx, scheduler="ddpm", known_n=torch.zeros(1, 34, 7))

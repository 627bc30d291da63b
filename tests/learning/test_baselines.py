"""CFM and DDPM/DDIM samplers driven by the exact field of a Gaussian target reproduce its mean and variance."""

from __future__ import annotations

import math

import pytest
import torch

from tp_policy_node.generative import make_method
from tp_policy_node.generative.ddpm import inference_timesteps, squared_cosine_betas

MU, SIGMA, N = 1.2, 0.4, 20_000


def gaussian_stats(x):
    return float(x.mean()), float(x.var())


def test_squared_cosine_schedule():
    betas = squared_cosine_betas(100)
    t = torch.arange(101, dtype=torch.float64) / 100
    abar = torch.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
    expected = torch.clamp(1 - abar[1:] / abar[:-1], max=0.999)
    torch.testing.assert_close(betas, expected)
    assert inference_timesteps(100, 10) == [99, 89, 79, 69, 59, 49, 39, 29, 19, 9]
    assert inference_timesteps(100, 100) == list(range(99, -1, -1))
    steps16 = inference_timesteps(100, 16)
    assert len(steps16) == 16 and steps16[0] == 99 and steps16 == sorted(set(steps16), reverse=True)
    with pytest.raises(ValueError, match="inference steps"):
        inference_timesteps(100, 101)


def exact_eps(method):
    abar = method.alphas_cumprod

    def field(x, time):
        a = float(abar[round(time * 100)])
        return math.sqrt(1 - a) / (a * SIGMA**2 + 1 - a) * (x - math.sqrt(a) * MU)

    return field


@pytest.mark.parametrize("sampler,tol", [("ddpm", 0.08), ("ddim", 0.03)])
def test_ddpm_and_ddim_with_the_exact_noise_predictor(sampler, tol):
    method = make_method("ddpm", num_train_steps=100)
    x0 = torch.zeros(N, 1, 1, dtype=torch.float64)
    out = method.sample(exact_eps(method), x0, nfe=100, sampler=sampler, generator=torch.Generator().manual_seed(0))
    mean, var = gaussian_stats(out.sample)
    assert out.nfe == 100
    assert abs(mean - MU) < 0.02
    assert abs(var - SIGMA**2) < tol * SIGMA**2, var


def test_ddim_with_fewer_steps_converges_to_the_target():
    method = make_method("ddpm", num_train_steps=100)
    x0 = torch.zeros(N, 1, 1, dtype=torch.float64)
    errors = []
    for nfe in (10, 16, 50, 100):
        out = method.sample(exact_eps(method), x0, nfe=nfe, sampler="ddim", generator=torch.Generator().manual_seed(0))
        mean, var = gaussian_stats(out.sample)
        assert abs(mean - MU) < 0.02, (nfe, mean)  # trailing spacing: no start-point bias
        errors.append(abs(var - SIGMA**2))
    assert errors == sorted(errors, reverse=True), errors


def test_ddpm_training_example_is_the_forward_process():
    method = make_method("ddpm", num_train_steps=100)
    x1 = torch.randn(4, 3, 2)
    noise = method.draw_training_noise(4, (3, 2), torch.Generator().manual_seed(1))
    ex = method.training_example(torch.zeros_like(x1), x1, noise)
    a = method.alphas_cumprod[noise["t"]].float().reshape(4, 1, 1)
    torch.testing.assert_close(ex.sample, a.sqrt() * x1 + (1 - a).sqrt() * noise["eps"])
    torch.testing.assert_close(ex.target, noise["eps"])
    torch.testing.assert_close(ex.time, noise["t"].float() / 100)


@pytest.mark.parametrize("sampler,nfe,tol", [("ode", 1000, 0.01), ("heun", 10, 0.05), ("heun", 20, 0.02)])
def test_cfm_with_the_exact_velocity(sampler, nfe, tol):
    """The flow is linear, so the output variance must be sigma^2 times the drawn source's variance."""
    method = make_method("cfm")

    def field(x, t):
        var = (1 - t) ** 2 + t**2 * SIGMA**2
        return MU + (t * SIGMA**2 - (1 - t)) / var * (x - t * MU)

    x0 = torch.zeros(N, 1, 1, dtype=torch.float64)
    out = method.sample(field, x0, nfe=nfe, sampler=sampler, generator=torch.Generator().manual_seed(2),
                        return_trajectory=True)
    mean, var = gaussian_stats(out.sample)
    target_var = SIGMA**2 * float(out.trajectory[0].var())
    assert len(out.trajectory) == (nfe if sampler == "ode" else nfe // 2) + 1
    assert abs(mean - MU) < 0.02
    assert abs(var - target_var) < tol * target_var, (var, target_var)


def test_baselines_ignore_the_history_as_source():
    """CFM/DDPM start from fresh Gaussian noise, whatever the history is."""
    for name in ("cfm", "ddpm"):
        method = make_method(name)
        starts = []

        def field(x, t, starts=starts):
            if not starts:
                starts.append(x.clone())
            return torch.zeros_like(x)

        method.sample(field, torch.full((2000, 1, 1), 50.0), nfe=2, generator=torch.Generator().manual_seed(3))
        assert abs(float(starts[0].mean())) < 0.1 and abs(float(starts[0].std()) - 1) < 0.1


def test_ddpm_clips_the_predicted_sample_so_an_imperfect_predictor_cannot_explode():
    """With the cosine schedule sqrt(abar) at the first step is ~1e-3: a noise predictor off by 0.2 would make
    x1 ~ 200 there. Clipping x1 (Diffusion Policy's clip_sample) keeps every step bounded."""
    x0 = torch.zeros(4, 16, 9)

    def off_by_a_little(x, t):  # an imperfect noise predictor: the true noise estimate is 0, this says 0.2
        return torch.full_like(x, 0.2)

    g = torch.Generator().manual_seed(0)
    for sampler, nfe in (("ddpm", 100), ("ddim", 10)):
        wild = make_method("ddpm", num_train_steps=100, clip_sample=None).sample(off_by_a_little, x0, nfe, sampler,
                                                                                 generator=g).sample
        clipped = make_method("ddpm", num_train_steps=100, clip_sample=5.0).sample(off_by_a_little, x0, nfe,
                                                                                   sampler, generator=g).sample
        assert float(wild.abs().max()) > 50.0, sampler
        assert float(clipped.abs().max()) <= 5.0 + 1e-6, sampler


def test_policy_config_clips_ddpm_by_default():
    from tp_policy_node.policy.config import PolicyConfig

    assert PolicyConfig().method.ddpm_clip_sample == 5.0

"""Temporal Policy's formulas against an analytic Gaussian case, and the samplers driven by exact drifts.

x0 is a fixed point and x1 ~ N(mu, sigma^2 I) independent of it. Then x_lam is Gaussian with mean
m = (1 - lam) x0 + lam mu and variance v = lam^2 sigma^2 + eps^2 (1 - lam)^2 lam, and the exact drift is
E[u | x_lam = x] = (mu - x0) + (lam sigma^2 - eps^2 lam (1 - lam)) / v (x - m); the exact score is -(x - m) / v.
"""

from __future__ import annotations

import math

import pytest
import torch

from tp_policy_node.generative.base import lambda_grid
from tp_policy_node.generative.temporal import (
    TemporalInterpolant,
    drift_target,
    interpolant,
    modified_drift,
    modified_drift_scaled,
    score_from_drift,
)
from tp_policy_node.policy.config import MethodConfig
from tp_wam_bridge.config_io import ConfigError

EPS = 0.8
SIGMA = 0.5
MU = torch.tensor([[1.5, -0.7, 0.3]], dtype=torch.float64)
X0 = torch.tensor([[0.2, 0.4, -1.0]], dtype=torch.float64)


def moments(lam: float) -> tuple[torch.Tensor, float]:
    mean = (1 - lam) * X0 + lam * MU
    var = lam**2 * SIGMA**2 + EPS**2 * (1 - lam) ** 2 * lam
    return mean, var


def exact_drift(x: torch.Tensor, lam: float) -> torch.Tensor:
    if lam == 0.0:
        return (MU - X0).expand_as(x)
    mean, var = moments(lam)
    return (MU - X0) + (lam * SIGMA**2 - EPS**2 * lam * (1 - lam)) / var * (x - mean)


def exact_score(x: torch.Tensor, lam: float) -> torch.Tensor:
    mean, var = moments(lam)
    return -(x - mean) / var


def test_training_pair_matches_the_interpolant_moments():
    g = torch.Generator().manual_seed(0)
    n, lam = 200_000, 0.3
    x1 = MU + SIGMA * torch.randn(n, 3, generator=g, dtype=torch.float64)
    z = torch.randn(n, 3, generator=g, dtype=torch.float64)
    x = interpolant(X0.expand(n, 3), x1, torch.full((n,), lam, dtype=torch.float64), z, EPS)
    mean, var = moments(lam)
    torch.testing.assert_close(x.mean(0, keepdim=True), mean, atol=0.01, rtol=0)
    assert abs(float(x.var(0).mean()) - var) < 0.01 * var
    # The regression target's conditional mean is the exact drift: regress u on x (linear-Gaussian case).
    u = drift_target(X0.expand(n, 3), x1, torch.full((n,), lam, dtype=torch.float64), z, EPS)
    slope = ((u - u.mean(0)) * (x - x.mean(0))).mean(0) / x.var(0)
    expected = (lam * SIGMA**2 - EPS**2 * lam * (1 - lam)) / var
    torch.testing.assert_close(slope, torch.full((3,), expected, dtype=torch.float64), atol=0.01, rtol=0)


@pytest.mark.parametrize("lam", [0.05, 0.3, 0.5, 0.9, 0.99])
def test_score_from_drift_is_the_exact_score(lam):
    x = X0 + torch.randn(64, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    score = score_from_drift(exact_drift(x, lam), x, X0, lam, EPS)
    torch.testing.assert_close(score, exact_score(x, lam), atol=1e-10, rtol=1e-10)


@pytest.mark.parametrize("lam", [0.1, 0.5, 0.95])
@pytest.mark.parametrize("s", [0.0, 0.5, 1.0, 2.0])
def test_modified_drift_closed_form_equals_eq6(lam, s):
    x = X0 + torch.randn(16, 3, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    b = exact_drift(x, lam)
    general = modified_drift(b, x, X0, lam, EPS, g=s * EPS * (1 - lam))
    # Eq. 6 with the exact score, written independently of the library's score function:
    expected = b + ((s * EPS * (1 - lam)) ** 2 - (EPS * (1 - lam)) ** 2) / 2 * exact_score(x, lam)
    torch.testing.assert_close(general, expected, atol=1e-10, rtol=1e-10)
    torch.testing.assert_close(modified_drift_scaled(b, x, X0, lam, s), expected, atol=1e-10, rtol=1e-10)


def test_modified_drift_limits_at_the_ends():
    b = torch.tensor([[1.0, -2.0, 0.5]], dtype=torch.float64)
    # lam = 0: the path leaves x0 with velocity b (NOT b / 2).
    torch.testing.assert_close(modified_drift_scaled(b, X0, X0, 0.0, 0.0), b)
    # lam = 1: finite and equal to b for any s (no division by 1 - lam).
    x = X0 + 3.0
    for s in (0.0, 0.5, 2.0):
        out = modified_drift_scaled(b, x, X0, 1.0, s)
        assert torch.isfinite(out).all()
        torch.testing.assert_close(out, b)


def test_lambda_grid_has_n_plus_one_points_ending_at_one():
    for n in (1, 2, 4, 10):
        grid = lambda_grid(n)
        assert len(grid) == n + 1 and grid[0] == 0.0 and grid[-1] == 1.0
        assert all(abs(b - a - 1 / n) < 1e-15 for a, b in zip(grid, grid[1:]))


@pytest.mark.parametrize("nfe", [1, 2, 4, 10])
@pytest.mark.parametrize("sampler", ["ode", "heun", "sde"])
def test_constant_drift_lands_exactly_on_the_target(nfe, sampler):
    """With a constant exact drift b = x1 - x0 the solve must end at x1 for every N. The b / 2 'limit' at
    lam = 0 (a bug) leaves Euler short by 50 %, 31 %, 20 %, 12 % of the way at N = 1, 2, 4, 10."""
    x0 = torch.tensor([[[0.1, -0.3], [0.0, 0.2]]], dtype=torch.float64)
    x1 = torch.tensor([[[1.1, 0.7], [-2.0, 0.5]]], dtype=torch.float64)
    method = TemporalInterpolant(eps=1.0)
    calls = []

    def field(x, lam):
        calls.append(lam)
        return x1 - x0

    gen = torch.Generator().manual_seed(0)
    out = method.sample(field, x0, nfe=nfe, sampler=sampler, noise_scale=0.0 if sampler != "sde" else 0.0,
                        generator=gen, return_trajectory=True)
    torch.testing.assert_close(out.sample, x1, atol=1e-12, rtol=0)
    assert len(calls) == nfe and out.nfe == nfe
    assert max(calls) <= 1.0 and calls[0] == 0.0


def test_the_b_over_2_bug_would_be_caught():
    """Pin the test above: the wrong limit (b / 2 at lam = 0) misses the target by the documented fractions."""
    x0, x1 = torch.zeros(1, 1, 1, dtype=torch.float64), torch.ones(1, 1, 1, dtype=torch.float64)
    shortfall = {}
    for n in (1, 2, 4, 10):
        x = x0.clone()
        for k in range(n):
            lam = k / n
            b = x1 - x0
            drift = b / 2 if lam == 0 else modified_drift_scaled(b, x, x0, lam, 0.0)
            x = x + drift / n
        shortfall[n] = 1 - float(x)
    assert [round(shortfall[n], 2) for n in (1, 2, 4, 10)] == [0.5, 0.31, 0.2, 0.12]


@pytest.mark.parametrize("noise_scale", [1.0, 2.0])
def test_sde_with_the_exact_drift_reproduces_the_target_distribution(noise_scale):
    """g = gamma (the trained schedule) and g = 2 gamma. (For 0 < s < 1 Euler-Maruyama from the point mass
    converges only like N^(-s^2): the correction's 1 / (2 lam) singularity at lam = 0 starves the variance.)"""
    n = 20_000
    x0 = X0.expand(n, 3).reshape(n, 1, 3)
    method = TemporalInterpolant(eps=EPS)

    def field(x, lam):
        return exact_drift(x.reshape(n, 3), lam).reshape(n, 1, 3)

    gen = torch.Generator().manual_seed(3)
    out = method.sample(field, x0, nfe=200, sampler="sde", noise_scale=noise_scale, generator=gen).sample.reshape(n, 3)
    torch.testing.assert_close(out.mean(0, keepdim=True), MU, atol=0.02, rtol=0)
    var = out.var(0)
    assert torch.all((var - SIGMA**2).abs() < 0.1 * SIGMA**2), var


@pytest.mark.parametrize("sampler", ["ode", "heun"])
def test_ode_with_the_exact_drift_transports_the_marginal(sampler):
    """From the exact marginal at lam_s > 0 the probability-flow ODE (g = 0) must reach N(mu, sigma^2);
    from the point mass itself it follows the mean path to mu."""
    n, lam_s, steps = 20_000, 0.25, 400
    gen = torch.Generator().manual_seed(4)
    mean, var = moments(lam_s)
    x = mean + math.sqrt(var) * torch.randn(n, 3, generator=gen, dtype=torch.float64)
    grid = [lam_s + (1 - lam_s) * k / steps for k in range(steps + 1)]
    for lam, lam_next in zip(grid, grid[1:]):
        d = modified_drift_scaled(exact_drift(x, lam), x, X0, lam, 0.0)
        x_next = x + d * (lam_next - lam)
        if sampler == "heun":
            d2 = modified_drift_scaled(exact_drift(x_next, lam_next), x_next, X0, lam_next, 0.0)
            x_next = x + 0.5 * (d + d2) * (lam_next - lam)
        x = x_next
    torch.testing.assert_close(x.mean(0, keepdim=True), MU, atol=0.02, rtol=0)
    assert torch.all((x.var(0) - SIGMA**2).abs() < 0.05 * SIGMA**2), x.var(0)

    method = TemporalInterpolant(eps=EPS)
    point = method.sample(lambda y, lam: exact_drift(y.reshape(1, 3), lam).reshape(1, 1, 3),
                          X0.reshape(1, 1, 3), nfe=10, sampler=sampler).sample
    torch.testing.assert_close(point.reshape(1, 3), MU, atol=1e-9, rtol=0)


def test_bad_sampler_arguments_are_refused():
    m = TemporalInterpolant(eps=1.0)
    x0 = torch.zeros(1, 2, 2)
    with pytest.raises(ValueError, match="unknown sampler 'rk4'"):
        m.sample(lambda x, lam: x, x0, sampler="rk4")
    with pytest.raises(ValueError, match="nfe must be a positive integer"):
        m.sample(lambda x, lam: x, x0, nfe=0)
    with pytest.raises(ValueError, match="Heun sampler integrates the ODE only"):
        m.sample(lambda x, lam: x, x0, sampler="heun", noise_scale=1.0)
    with pytest.raises(ValueError, match="noise_scale must be a finite number"):
        m.sample(lambda x, lam: x, x0, sampler="sde", noise_scale=float("nan"))


def test_velocity_projected_source_starts_on_the_target_for_constant_velocity():
    """Beyond the paper: shifting the history forward by d steps at its last velocity lands exactly on x1 when
    the motion is uniform, so the flow has nothing left to transport; the plain history is d * v away."""
    from tp_policy_node.data.windows import source_indices, target_indices
    from tp_policy_node.generative.temporal import velocity_projected_source
    from tp_wam_bridge.cell_spec import WindowSpec

    w = WindowSpec()
    velocity = torch.tensor([0.03, -0.01, 0.002], dtype=torch.float64)
    s = torch.arange(100, dtype=torch.float64)[:, None] * velocity + torch.tensor([0.5, 1.0, -2.0])
    t = 50
    x0 = s[source_indices(t, 100, w)][None]
    x1 = s[target_indices(t, 100, w)][None]
    projected = velocity_projected_source(x0, w.shift)
    torch.testing.assert_close(projected, x1)
    method = TemporalInterpolant(eps=1.0, source="velocity_projected", shift_steps=w.shift)
    torch.testing.assert_close(method.source(x0), x1)
    assert float((x1 - x0).abs().max()) > 0.4


def test_time_aligned_source_puts_each_row_at_its_target_time():
    """Beyond the paper: the rows of x1 that are already known (the overlap) come out exactly, the future rows
    start from the newest state held; for an arm at rest the source is x1 itself."""
    from tp_policy_node.data.windows import source_indices, target_indices
    from tp_policy_node.generative.temporal import time_aligned_source
    from tp_wam_bridge.cell_spec import WindowSpec

    w = WindowSpec()
    s = torch.randn(100, 3, dtype=torch.float64).cumsum(0)
    t = 50
    x0 = s[source_indices(t, 100, w)][None]
    x1 = s[target_indices(t, 100, w)][None]
    aligned = time_aligned_source(x0, w.shift)
    assert aligned.shape == x0.shape
    torch.testing.assert_close(aligned[0, : w.overlap], x1[0, : w.overlap])  # s[t-1], s[t]
    torch.testing.assert_close(aligned[0, w.overlap:], s[t].expand(w.horizon - w.overlap, 3))
    method = TemporalInterpolant(eps=0.1, source="aligned", shift_steps=w.shift)
    torch.testing.assert_close(method.source(x0), aligned)
    rest = s[t].expand(1, w.horizon, 3)
    torch.testing.assert_close(time_aligned_source(rest, w.shift), rest)
    with pytest.raises(ValueError, match="unknown source"):
        TemporalInterpolant(source="shifted")


def test_lambda_zero_fraction_trains_that_share_of_rows_on_the_source():
    shape = (16, 3)
    plain = TemporalInterpolant(eps=EPS)
    at_source = TemporalInterpolant(eps=EPS, lambda_zero_fraction=0.25)
    a = plain.draw_training_noise(4000, shape, torch.Generator().manual_seed(3))
    b = at_source.draw_training_noise(4000, shape, torch.Generator().manual_seed(3))
    zero = b["lam"] == 0
    assert 0.2 < float(zero.float().mean()) < 0.3  # ~25 % at lam = 0 (U(0, 1) alone: none)
    assert not bool((a["lam"] == 0).any())
    # Switched on, the other draws of the step are the same; the rows not moved keep their lam.
    assert torch.equal(a["z"], b["z"]) and torch.equal(a["lam"][~zero], b["lam"][~zero])
    # A row at lam = 0 is the source itself, regressed onto x1 - x0 (the one-step chunk's target).
    x0, x1 = torch.randn(4000, *shape, dtype=torch.float64), torch.randn(4000, *shape, dtype=torch.float64)
    ex = at_source.training_example(x0, x1, b)
    torch.testing.assert_close(ex.sample[zero], x0[zero])
    torch.testing.assert_close(ex.target[zero], (x1 - x0)[zero])
    assert at_source.to_dict()["lambda_zero_fraction"] == 0.25 and "lambda_zero_fraction" not in plain.to_dict()
    for bad in (-0.1, 1.0):
        with pytest.raises(ValueError, match="lambda_zero_fraction"):
            TemporalInterpolant(lambda_zero_fraction=bad)
        with pytest.raises(ConfigError, match="lambda_zero_fraction"):
            MethodConfig(lambda_zero_fraction=bad).validate()

"""Temporal Policy's warm start (generative/temporal.py, policy/processing.py previous_chunk_guess, Policy.act):
the start point and grid, the guess lined up from the previous chunk, and on the two-mode toy that one step from
a guess of one mode keeps that mode where one step from the source returns the conditional mean between them."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tp_policy_node.generative import make_method
from tp_policy_node.generative.temporal import warm_start_grid, warm_start_point
from tp_policy_node.models.film_mlp import FiLMMLP
from tp_policy_node.policy.processing import previous_chunk_guess
from tp_wam_bridge.config_io import ConfigError


def test_the_grid_runs_from_lam0_to_one_and_is_alg2s_grid_at_zero():
    assert warm_start_grid(0.0, 4) == [0.0, 0.25, 0.5, 0.75, 1.0]
    grid = warm_start_grid(0.6, 2)
    assert grid[0] == 0.6 and grid[-1] == 1.0 and grid[1] == pytest.approx(0.8)
    x0, guess = torch.zeros(1, 3, 2), torch.ones(1, 3, 2)
    assert torch.allclose(warm_start_point(x0, guess, 0.25), torch.full((1, 3, 2), 0.25))


def test_the_sampler_starts_on_the_interpolant_and_spends_the_same_nfe():
    method = make_method("temporal", eps=0.1)
    gen = torch.Generator().manual_seed(0)
    x0, x1 = torch.randn(2, 4, 3, generator=gen), torch.randn(2, 4, 3, generator=gen)
    seen = []

    def exact(x, lam):  # the drift of a single future x1: constant, so the ODE's path is the straight line
        seen.append((float(lam), x.clone()))
        return x1 - x0

    out = method.sample(exact, x0, nfe=1, start=(0.5, x1))
    assert out.nfe == 1 and [lam for lam, _ in seen] == [0.5]
    torch.testing.assert_close(seen[0][1], 0.5 * x0 + 0.5 * x1)
    torch.testing.assert_close(out.sample, x1)
    seen.clear()
    method.sample(exact, x0, nfe=4, start=(0.2, x1), sampler="sde", generator=torch.Generator().manual_seed(1))
    assert [lam for lam, _ in seen] == pytest.approx([0.2, 0.4, 0.6, 0.8])
    cold = method.sample(exact, x0, nfe=3).sample
    torch.testing.assert_close(method.sample(exact, x0, nfe=3, start=(0.0, torch.zeros_like(x0))).sample, cold)
    with pytest.raises(ValueError, match="lam0"):
        method.sample(exact, x0, nfe=1, start=(1.0, x1))
    with pytest.raises(ValueError, match="shape"):
        method.sample(exact, x0, nfe=1, start=(0.5, x1[:, :2]))


def test_the_guess_takes_the_known_states_then_the_previous_rows_for_the_same_times():
    horizon, overlap, period_s = 6, 2, 0.1
    previous = torch.arange(horizon, dtype=torch.float32)[:, None].repeat(1, 2)  # row i holds i
    history = -torch.arange(1, horizon + 1, dtype=torch.float32)[:, None].repeat(1, 2)
    guess = previous_chunk_guess(previous, 1.0, history, 1.3, period_s, overlap)
    # Three ticks later: the past rows are the newest two states, future row j is previous row j + 3, then held.
    assert guess[:, 0].tolist() == [-5.0, -6.0, 5.0, 5.0, 5.0, 5.0]
    guess = previous_chunk_guess(previous, 1.0, history, 1.1, period_s, overlap)
    assert guess[:, 0].tolist() == [-5.0, -6.0, 3.0, 4.0, 5.0, 5.0]
    assert previous_chunk_guess(previous, 1.0, history, 1.0 + 4 * period_s, period_s, overlap) is None  # too old
    assert previous_chunk_guess(previous, 1.0, history, 1.15, period_s, overlap) is None  # off the grid
    assert previous_chunk_guess(previous, 1.0, history, 0.9, period_s, overlap) is None  # from the future


def train_plain_toy(toy_pairs, steps: int = 1200):
    torch.manual_seed(0)
    method = make_method("temporal", eps=0.1)
    net = FiLMMLP(1, 2, source_dim=2, width=128, blocks=2)
    opt = torch.optim.AdamW(net.parameters(), lr=2e-3)
    gen = torch.Generator().manual_seed(1)
    for step in range(steps):
        for group in opt.param_groups:
            group["lr"] = 2e-3 * 0.5 * (1 + math.cos(math.pi * step / steps))
        x0, x1 = toy_pairs(256, gen)
        ex = method.training_example(x0, x1, method.draw_training_noise(256, (1, 2), gen))
        loss = (net(ex.sample, ex.time, x0) - ex.target).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return net.eval(), method


def test_one_step_from_a_guessed_mode_keeps_that_mode(learn):
    mode = learn.toy_mode
    net, method = train_plain_toy(learn.toy_two_modes)
    x0 = torch.randn(256, 1, 2, generator=torch.Generator().manual_seed(5))

    def field(x, lam):
        return net(x, torch.full((x.shape[0],), float(lam)), x0)

    axis = torch.tensor([1.0, 0.0])
    with torch.no_grad():
        cold = (method.sample(field, x0, nfe=1).sample - x0)[..., 0]
        # The previous chunk chose a mode, a little off it (a chunk is never exact): one step from lam0 = 0.5.
        up = (method.sample(field, x0, nfe=1, start=(0.5, x0 + 0.8 * mode * axis)).sample - x0)[..., 0]
        down = (method.sample(field, x0, nfe=1, start=(0.5, x0 - 0.8 * mode * axis)).sample - x0)[..., 0]
    assert (cold - 0.3 * mode).abs().median() < 0.1 * mode  # the conditional mean, between the modes
    assert (up - mode).abs().median() < 0.15 * mode  # the chosen mode, pulled onto it (0.8 -> ~1)
    assert (down + mode).abs().median() < 0.15 * mode  # also the less likely one


def test_the_policy_warm_starts_from_its_previous_chunk_until_reset(tmp_path, learn, sim_spec_dict):
    from tp_policy_node.data.dataset_file import DatasetFile
    from tp_policy_node.data.windows import observation_at
    from tp_policy_node.policy.policy import Policy
    from tp_policy_node.train.trainer import Trainer

    spec = learn.tiny_spec(sim_spec_dict, cameras=())
    path = learn.write_dataset(tmp_path / "d.hdf5", spec, demos=3, length=30)
    policy_cfg = {"method": {"name": "temporal", "eps": 0.1, "source": "aligned"},
                  "network": "film_mlp", "film_mlp": {"width": 32, "blocks": 2, "time_embed_dim": 16}}
    trainer = Trainer(learn.tiny_config(path, steps=20, policy=policy_cfg), tmp_path / "run")
    trainer.run()
    policy = Policy.from_checkpoint(tmp_path / "run")
    with DatasetFile(path) as ds:
        demo = ds.load_demo("demo_0")
        first, later, far = (observation_at(demo, t, spec) for t in (12, 16, 29))
    cold_later = policy.act(later, nfe=1).positions
    policy.reset()
    policy.act(first, nfe=1, warm_start=0.5)
    warm_later = policy.act(later, nfe=1, warm_start=0.5)
    assert warm_later.nfe == 1
    assert not np.allclose(warm_later.positions, cold_later, atol=1e-6)
    policy.act(first, nfe=1, warm_start=0.5)
    assert np.array_equal(policy.act(far, nfe=1, warm_start=0.5).positions, policy.act(far, nfe=1).positions)  # too old
    policy.act(first, nfe=1, warm_start=0.5)
    policy.reset()
    np.testing.assert_array_equal(policy.act(later, nfe=1, warm_start=0.5).positions, cold_later)
    with pytest.raises(ConfigError, match="warm_start"):
        learn.tiny_config(path, policy={**policy_cfg, "inference": {"warm_start": 1.0}})

"""Shortcut training of Temporal Policy (generative/temporal.py): the self-consistency target, the training rows it
asks for, and on a two-mode toy that one jump lands where the many-step ODE does, not on the conditional mean that
one Euler step of the plain drift returns."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tp_policy_node.generative import make_method
from tp_policy_node.generative.temporal import modified_drift_scaled, ode_velocity, shortcut_target
from tp_policy_node.models.film_mlp import FiLMMLP
from tp_wam_bridge.config_io import ConfigError


def test_ode_velocity_is_eq6_without_noise_per_row():
    gen = torch.Generator().manual_seed(0)
    b, x, x0 = (torch.randn(3, 4, 2, generator=gen) for _ in range(3))
    lam = torch.tensor([0.0, 0.25, 0.9])
    got = ode_velocity(b, x, x0, lam)
    for i, value in enumerate(lam.tolist()):
        want = modified_drift_scaled(b[i : i + 1], x[i : i + 1], x0[i : i + 1], value, 0.0)
        assert torch.allclose(got[i : i + 1], want, atol=1e-6)
    assert torch.equal(got[0], b[0])  # lam = 0: the drift itself


def test_shortcut_target_is_the_mean_of_two_half_jumps():
    gen = torch.Generator().manual_seed(1)
    x, x0 = torch.randn(2, 4, 3, generator=gen), torch.randn(2, 4, 3, generator=gen)
    lam, step = torch.tensor([0.0, 0.5]), torch.tensor([1.0, 0.25])
    finest = torch.tensor([False, True])
    calls = []

    def field(xx, ll, ss):  # any smooth field of (x, lam, step)
        calls.append(ss.clone())
        return torch.sin(xx) * (1 + ll[:, None, None]) + ss[:, None, None]

    got = shortcut_target(field, x, x0, lam, step, finest)
    assert torch.equal(calls[0], torch.tensor([0.5, 0.0]))  # coarse row asks for d/2, finest for the drift
    for i in range(2):
        def velocity(xx, ll, i=i):
            out = field(xx, torch.tensor([ll]), calls[0][i : i + 1])
            return ode_velocity(out, xx, x0[i : i + 1], torch.tensor([ll])) if finest[i] else out
        h = float(step[i]) / 2
        v1 = velocity(x[i : i + 1], float(lam[i]))
        v2 = velocity(x[i : i + 1] + h * v1, float(lam[i]) + h)
        assert torch.allclose(got[i : i + 1], 0.5 * (v1 + v2), atol=1e-6)


def test_training_rows_sit_on_their_jump_grid():
    method = make_method("temporal", eps=0.1, shortcut_levels=3, shortcut_fraction=0.5)
    gen = torch.Generator().manual_seed(2)
    noise = method.draw_training_noise(512, (4, 2), gen)
    x0, x1 = torch.randn(512, 4, 2, generator=gen), torch.randn(512, 4, 2, generator=gen)
    ex = method.training_example(x0, x1, noise)
    boot = ex.bootstrap
    assert 0.4 < boot.float().mean() < 0.6
    d = ex.step[boot]
    assert set(d.unique().tolist()) == {1.0, 0.5, 0.25}
    assert torch.all(torch.remainder(ex.time[boot], d) == 0) and torch.all(ex.time[boot] + d <= 1.0)
    assert torch.equal(ex.sample[boot][d == 1.0], x0[boot][d == 1.0])  # the full jump starts at the source
    assert torch.all(ex.step[~boot] == 0)
    # The finest rows (d = 1/4) bootstrap from the drift, the coarser ones from half jumps.
    seen = []
    method.bootstrap_target(lambda x, lam, s: seen.append(s.clone()) or torch.zeros_like(x), ex, x0)
    torch.testing.assert_close(seen[0], torch.where(d == 0.25, torch.zeros_like(d), d / 2))
    assert method.jump_size(1) == 1.0 and method.jump_size(4) == 0.25 and method.jump_size(8) is None
    assert make_method("temporal").jump_size(1) is None
    with pytest.raises(ValueError, match="shortcut_levels"):
        make_method("temporal", shortcut_levels=-1)


STEPS = 1500


def train_toy(toy_pairs, shortcut_levels: int) -> tuple[FiLMMLP, object]:
    torch.manual_seed(0)
    method = make_method("temporal", eps=0.1, shortcut_levels=shortcut_levels)
    net = FiLMMLP(1, 2, source_dim=2, width=128, blocks=2, step_embedding=method.jumps)
    opt = torch.optim.AdamW(net.parameters(), lr=2e-3)
    gen = torch.Generator().manual_seed(1)
    for step in range(STEPS):
        for group in opt.param_groups:
            group["lr"] = 2e-3 * 0.5 * (1 + math.cos(math.pi * step / STEPS))
        x0, x1 = toy_pairs(256, gen)
        ex = method.training_example(x0, x1, method.draw_training_noise(256, (1, 2), gen))
        target = ex.target
        if ex.bootstrap is not None:
            source = x0[ex.bootstrap]
            with torch.no_grad():
                boot = method.bootstrap_target(lambda x, lam, s, src=source: net(x, lam, src, step=s), ex, x0)
            target = target.clone()
            target[ex.bootstrap] = boot
        loss = (net(ex.sample, ex.time, x0, step=ex.step) - target).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return net.eval(), method


def one_and_many_steps(toy_pairs, levels: int) -> tuple[torch.Tensor, torch.Tensor]:
    """x1 - x0 of 1-NFE and 32-NFE ODE samples from 256 fixed sources, for a toy network trained with `levels`."""
    net, method = train_toy(toy_pairs, shortcut_levels=levels)
    x0 = torch.randn(256, 1, 2, generator=torch.Generator().manual_seed(5))

    def field(x, lam, step=0.0):
        n = x.shape[0]
        return net(x, torch.full((n,), float(lam)), x0, step=torch.full((n,), float(step)))

    with torch.no_grad():
        return method.sample(field, x0, nfe=1).sample - x0, method.sample(field, x0, nfe=32).sample - x0


def test_one_jump_follows_the_ode_not_the_conditional_mean(learn):
    # The plain drift: the ODE from a point ends on one of the modes (+-MODE), one Euler step returns the
    # conditional mean 0.65 MODE - 0.35 MODE = 0.3 MODE, between the modes, where no demo ever went.
    MODE = learn.toy_mode
    plain_one, plain_ode = one_and_many_steps(learn.toy_two_modes, levels=0)
    assert plain_ode[..., 0].abs().median() > 0.8 * MODE
    assert (plain_one[..., 0] - 0.3 * MODE).abs().median() < 0.1
    # Shortcut-trained: one jump lands where the 32-step ODE does.
    one, ode = one_and_many_steps(learn.toy_two_modes, levels=3)
    assert ode[..., 0].abs().median() > 0.8 * MODE
    assert (one - ode).norm(dim=-1).median() < 0.25 * (plain_one - plain_ode).norm(dim=-1).median()


def test_shortcut_policy_trains_saves_and_jumps_at_few_nfe(tmp_path, learn, sim_spec_dict):
    """Through the library: config -> Trainer -> checkpoint -> Policy; 1, 2, 4 NFE jump, 3 and 10 integrate."""
    from tp_policy_node.data.dataset_file import DatasetFile
    from tp_policy_node.data.windows import observation_at
    from tp_policy_node.policy.policy import Policy
    from tp_policy_node.train.trainer import Trainer

    spec = learn.tiny_spec(sim_spec_dict, cameras=())
    path = learn.write_dataset(tmp_path / "d.hdf5", spec, demos=3, length=30)
    policy_cfg = {"method": {"name": "temporal", "eps": 0.1, "source": "aligned", "shortcut_levels": 3},
                  "network": "film_mlp", "film_mlp": {"width": 32, "blocks": 2, "time_embed_dim": 16}}
    trainer = Trainer(learn.tiny_config(path, steps=4, policy=policy_cfg), tmp_path / "run")
    assert trainer.model.net.step_encoder is not None
    losses = [trainer.train_step(s)["loss"] for s in range(3)]
    assert all(math.isfinite(v) for v in losses)
    trainer.run()
    policy = Policy.from_checkpoint(tmp_path / "run")
    assert policy.model.method.to_dict()["shortcut_levels"] == 3
    ema, loaded = trainer.ema.model.state_dict(), policy.model.state_dict()
    assert any(k.startswith("net.step_encoder") for k in loaded) and ema.keys() == loaded.keys()
    with DatasetFile(path) as ds:
        obs = observation_at(ds.load_demo("demo_0"), 12, spec)
    calls = []
    real = policy.model.net.time_film

    def spy(lam, step=None):
        calls.append((round(float(lam[0]), 4), None if step is None else round(float(step[0]), 4)))
        return real(lam, step)

    policy.model.net.time_film = spy
    expected = {1: [(0.0, 1.0)], 2: [(0.0, 0.5), (0.5, 0.5)], 3: [(0.0, 0.0), (0.3333, 0.0), (0.6667, 0.0)]}
    for nfe, want in expected.items():
        calls.clear()
        policy._time_cache.clear()
        out = policy.act(obs, nfe=nfe)
        assert calls == want and out.nfe == nfe and np.all(np.isfinite(out.positions))
    with pytest.raises(ConfigError, match="shortcut_levels"):
        learn.tiny_config(path, policy={**policy_cfg, "method": {"name": "temporal", "shortcut_levels": 9}})

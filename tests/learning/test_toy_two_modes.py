"""A 2-D toy with two modes: x1 = x0 + (+-m, 0) + small noise, with the + mode taken 60 % of the time.

Trained Temporal Policy with SDE sampling must produce both modes from the same histories (each >= 30 %); its
deterministic ODE must move along straight lines (straightness <= 1.05); its transport cost must be at most
0.3 x that of CFM (Gaussian source) trained on the same data with the same network.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tp_policy_node.generative import make_method
from tp_policy_node.metrics.transport import joint_transport_cost
from tp_policy_node.models.mlp import MLPField

MODE_OFFSET = 0.5
P_PLUS = 0.6
HISTORY_SPREAD = 1.3
STEPS = 2000
BATCH = 256


def toy_pairs(n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    x0 = HISTORY_SPREAD * torch.randn(n, 1, 2, generator=gen)
    sign = (torch.rand(n, 1, 1, generator=gen) < P_PLUS).float() * 2 - 1
    x1 = x0 + MODE_OFFSET * sign * torch.tensor([1.0, 0.0]) + 0.05 * torch.randn(n, 1, 2, generator=gen)
    return x0, x1


def train(method) -> MLPField:
    torch.manual_seed(0)
    uses_source = method.uses_history_source
    net = MLPField(1, 2, source=uses_source, obs_dim=0 if uses_source else 2, hidden=128)
    opt = torch.optim.AdamW(net.parameters(), lr=2e-3)
    gen = torch.Generator().manual_seed(1)
    for step in range(STEPS):
        for group in opt.param_groups:
            group["lr"] = 2e-3 * 0.5 * (1 + math.cos(math.pi * step / STEPS))
        x0, x1 = toy_pairs(BATCH, gen)
        ex = method.training_example(x0, x1, method.draw_training_noise(BATCH, (1, 2), gen))
        cond = None if uses_source else x0.reshape(BATCH, 2)
        pred = net(ex.sample, ex.time, x0 if uses_source else None, cond)
        loss = (pred - ex.target).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return net.eval()


def field_of(net, x0):
    if net.use_source:
        return lambda x, lam: net(x, torch.full((x.shape[0],), lam), x0, None)
    return lambda x, lam: net(x, torch.full((x.shape[0],), lam), None, x0.reshape(-1, 2))


def transport(trajectory: list[torch.Tensor]) -> tuple[np.ndarray, np.ndarray]:
    traj = torch.stack(trajectory).numpy()  # (N + 1, B, 1, 2)
    pairs = [joint_transport_cost(traj[:, i]) for i in range(traj.shape[1])]
    return np.array([c for c, _ in pairs]), np.array([s for _, s in pairs])


@pytest.fixture(scope="module")
def trained():
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # a tiny MLP: one thread is faster (module fixtures run before the autouse one)
    try:
        return train(make_method("temporal", eps=1.0)), train(make_method("cfm"))
    finally:
        torch.set_num_threads(before)


def test_sde_sampling_yields_both_modes(trained):
    tp_net, _ = trained
    method = make_method("temporal", eps=1.0)
    gen = torch.Generator().manual_seed(5)
    x0, _ = toy_pairs(1000, gen)
    with torch.no_grad():
        out = method.sample(field_of(tp_net, x0), x0, nfe=20, sampler="sde", noise_scale=1.0, generator=gen).sample
    dx = (out - x0)[:, 0, 0]
    plus = float((dx > MODE_OFFSET / 2).float().mean())
    minus = float((dx < -MODE_OFFSET / 2).float().mean())
    assert plus >= 0.3 and minus >= 0.3, (plus, minus)
    assert plus + minus >= 0.9  # little mass between the modes
    # ...and within each mode the sample sits on it
    on_mode = (dx.abs() - MODE_OFFSET).abs() < 0.1
    assert float(on_mode.float().mean()) > 0.85


def test_ode_is_straight_and_transports_far_less_than_cfm(trained):
    tp_net, cfm_net = trained
    tp, cfm = make_method("temporal", eps=1.0), make_method("cfm")
    gen = torch.Generator().manual_seed(6)
    x0, _ = toy_pairs(300, gen)
    with torch.no_grad():
        tp_out = tp.sample(field_of(tp_net, x0), x0, nfe=10, sampler="ode", return_trajectory=True)
        cfm_out = cfm.sample(field_of(cfm_net, x0), x0, nfe=10, generator=gen, return_trajectory=True)
    tp_cost, tp_straight = transport(tp_out.trajectory)
    cfm_cost, _ = transport(cfm_out.trajectory)
    # The deterministic ODE from a point mass follows one path: here to the majority mode.
    dx = (tp_out.sample - x0)[:, 0, 0]
    assert float(((dx - MODE_OFFSET).abs() < 0.1).float().mean()) > 0.9
    assert float(np.mean(tp_straight)) <= 1.05, np.mean(tp_straight)
    assert tp_cost.mean() <= 0.3 * cfm_cost.mean(), (tp_cost.mean(), cfm_cost.mean())

"""Conditional flow matching baseline (Lipman et al.): Gaussian source, linear path, velocity target.

x0 ~ N(0, I) (independent of the history), x_t = (1 - t) x0 + t x1, target x1 - x0; sampling integrates the
learned velocity from a fresh Gaussian on the grid t_k = k / N (Euler, 10 steps by default; Heun optional).
The history reaches the network only as conditioning (method.md: baselines).
"""

from __future__ import annotations

import torch

from tp_policy_node.generative.base import Field, GenerativeMethod, SampleResult, TrainingExample, lambda_grid, randn


def linear_path(x0: torch.Tensor, x1: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """x_t = (1 - t) x0 + t x1 (CFM's optimal-transport conditional path with sigma_min = 0)."""
    t = t.reshape(-1, *([1] * (x0.ndim - 1))).to(x0)
    return (1 - t) * x0 + t * x1


class ConditionalFlowMatching(GenerativeMethod):
    name = "cfm"
    uses_history_source = False
    samplers = ("ode", "heun")
    default_sampler = "ode"
    default_nfe = 10

    def draw_training_noise(self, batch: int, shape: tuple[int, int], generator: torch.Generator) -> dict:
        return {"t": torch.rand(batch, generator=generator), "x0": torch.randn((batch, *shape), generator=generator)}

    def training_example(self, x0: torch.Tensor, x1: torch.Tensor, noise: dict) -> TrainingExample:
        source = noise["x0"].to(x1)
        t = noise["t"].to(x1)
        return TrainingExample(sample=linear_path(source, x1, t), time=t, target=x1 - source)

    def sample(
        self,
        field: Field,
        x0: torch.Tensor,
        nfe: int | None = None,
        sampler: str | None = None,
        noise_scale: float | None = None,
        generator: torch.Generator | None = None,
        return_trajectory: bool = False,
    ) -> SampleResult:
        sampler = self.check_sampler(sampler)
        nfe = self.check_nfe(self.default_nfe if nfe is None else nfe)
        if noise_scale not in (None, 0, 0.0):
            raise ValueError("cfm: deterministic sampler, noise_scale must be unset or 0")
        x = randn(x0.shape, generator, x0)
        traj = [x] if return_trajectory else None
        heun_steps, tail = divmod(nfe, 2) if sampler == "heun" else (0, nfe)
        steps = heun_steps + tail if sampler == "heun" else nfe
        grid = lambda_grid(steps)
        for k in range(steps):
            t, t_next = grid[k], grid[k + 1]
            v = field(x, t)
            x_next = x + v * (t_next - t)
            if k < heun_steps:
                x_next = x + 0.5 * (v + field(x_next, t_next)) * (t_next - t)
            x = x_next
            if traj is not None:
                traj.append(x)
        return SampleResult(sample=x, trajectory=traj, nfe=nfe, sampler=sampler)

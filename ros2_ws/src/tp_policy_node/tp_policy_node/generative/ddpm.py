"""Diffusion Policy baseline: DDPM with the squared-cosine schedule and epsilon prediction; DDIM for fewer steps.

The scheduler arithmetic follows diffusers' DDPMScheduler / DDIMScheduler as Diffusion Policy configures them
(beta_schedule "squaredcos_cap_v2", variance "fixed_small", DDIM with eta = 0 and set_alpha_to_one), with
"trailing" timestep spacing for fewer steps (see inference_timesteps). Written out here so the formulas are
visible and no extra dependency is needed. The network receives the integer step k as time k / num_train_steps.
Sampling starts from a fresh Gaussian; the history reaches the network only as conditioning.
"""

from __future__ import annotations

import math

import torch

from tp_policy_node.generative.base import Field, GenerativeMethod, SampleResult, TrainingExample, randn


def squared_cosine_betas(num_steps: int, max_beta: float = 0.999) -> torch.Tensor:
    """Nichol & Dhariwal's cosine schedule: beta_i = min(1 - abar((i+1)/T) / abar(i/T), max_beta),
    abar(t) = cos((t + 0.008) / 1.008 * pi / 2)^2 (diffusers' betas_for_alpha_bar, 'squaredcos_cap_v2')."""

    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [min(1 - alpha_bar((i + 1) / num_steps) / alpha_bar(i / num_steps), max_beta) for i in range(num_steps)]
    return torch.tensor(betas, dtype=torch.float64)


def inference_timesteps(num_train_steps: int, num_inference_steps: int) -> list[int]:
    """'trailing' spacing: round(T - k T / N) - 1 for k = 0..N-1, so sampling starts at t = T - 1.

    diffusers' older 'leading' default starts DDIM-10 at t = 90, where the cosine schedule still keeps
    sqrt(abar) = 0.14 of the signal, yet the sampler starts from pure noise: a bias measured at 5 % of the
    target mean on a Gaussian (Lin et al. 2024 discuss the flaw). With N = T both spacings are t = T-1 .. 0.
    """
    if not 1 <= num_inference_steps <= num_train_steps:
        raise ValueError(f"ddpm: {num_inference_steps} inference steps must be in 1..{num_train_steps}")
    ratio = num_train_steps / num_inference_steps
    return [int(round(num_train_steps - k * ratio)) - 1 for k in range(num_inference_steps)]


class DDPM(GenerativeMethod):
    name = "ddpm"
    uses_history_source = False
    samplers = ("ddpm", "ddim")
    default_sampler = "ddpm"
    default_nfe = 100

    def __init__(self, num_train_steps: int = 100, clip_sample: float | None = None):
        if num_train_steps < 1:
            raise ValueError(f"ddpm: num_train_steps must be >= 1, got {num_train_steps}")
        if clip_sample is not None and not clip_sample > 0:
            raise ValueError(f"ddpm: clip_sample must be > 0 or None, got {clip_sample}")
        self.num_train_steps = int(num_train_steps)
        self.clip_sample = clip_sample
        self.betas = squared_cosine_betas(self.num_train_steps)
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, dim=0)
        self.default_nfe = self.num_train_steps

    def to_dict(self) -> dict:
        return {"name": self.name, "num_train_steps": self.num_train_steps, "clip_sample": self.clip_sample}

    def _abar(self, t: int) -> float:
        return float(self.alphas_cumprod[t]) if t >= 0 else 1.0

    # ------------------------------------------------------------------ training
    def draw_training_noise(self, batch: int, shape: tuple[int, int], generator: torch.Generator) -> dict:
        return {
            "t": torch.randint(0, self.num_train_steps, (batch,), generator=generator),
            "eps": torch.randn((batch, *shape), generator=generator),
        }

    def add_noise(self, x1: torch.Tensor, eps: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Forward process q(x_t | x_1): sqrt(abar_t) x1 + sqrt(1 - abar_t) eps."""
        abar = self.alphas_cumprod.to(x1.device)[t].to(x1.dtype).reshape(-1, *([1] * (x1.ndim - 1)))
        return abar.sqrt() * x1 + (1 - abar).sqrt() * eps

    def training_example(self, x0: torch.Tensor, x1: torch.Tensor, noise: dict) -> TrainingExample:
        t = noise["t"].to(x1.device)
        eps = noise["eps"].to(x1)
        return TrainingExample(
            sample=self.add_noise(x1, eps, t), time=t.to(x1.dtype) / self.num_train_steps, target=eps
        )

    # ------------------------------------------------------------------ inference
    def _predict_x1(self, x: torch.Tensor, eps: torch.Tensor, abar_t: float) -> torch.Tensor:
        x1 = (x - math.sqrt(1 - abar_t) * eps) / math.sqrt(abar_t)
        if self.clip_sample is not None:
            x1 = x1.clamp(-self.clip_sample, self.clip_sample)
        return x1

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
        if noise_scale not in (None, 0, 0.0, 1, 1.0):
            raise ValueError("ddpm: noise_scale is not adjustable (DDPM is stochastic, DDIM here uses eta = 0)")
        steps = inference_timesteps(self.num_train_steps, nfe)
        x = randn(x0.shape, generator, x0)
        traj = [x] if return_trajectory else None
        for i, t in enumerate(steps):
            prev = steps[i + 1] if i + 1 < len(steps) else -1
            abar_t, abar_prev = self._abar(t), self._abar(prev)
            eps = field(x, t / self.num_train_steps)
            x1 = self._predict_x1(x, eps, abar_t)
            if sampler == "ddim":
                if self.clip_sample is not None:
                    eps = (x - math.sqrt(abar_t) * x1) / math.sqrt(1 - abar_t)
                x = math.sqrt(abar_prev) * x1 + math.sqrt(1 - abar_prev) * eps
            else:
                alpha_t = abar_t / abar_prev
                beta_t = 1 - alpha_t
                coef_x1 = math.sqrt(abar_prev) * beta_t / (1 - abar_t)
                coef_xt = math.sqrt(alpha_t) * (1 - abar_prev) / (1 - abar_t)
                x = coef_x1 * x1 + coef_xt * x
                if t > 0:
                    variance = max((1 - abar_prev) / (1 - abar_t) * beta_t, 1e-20)
                    x = x + math.sqrt(variance) * randn(x.shape, generator, x)
            if traj is not None:
                traj.append(x)
        return SampleResult(sample=x, trajectory=traj, nfe=nfe, sampler=sampler)

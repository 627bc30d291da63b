"""FiLM conditioning terms shared by the drift networks (ConditionalUnet1D, FiLMMLP).

Every conditioned block holds `film_time: Linear(time_dim -> 2C)` and `film_obs: Linear(obs_dim -> 2C)` (no bias),
the two column blocks of Diffusion Policy's single Linear over Mish([t; c]). Since Mish acts elementwise, a
block's FiLM terms are exactly W_t Mish(t) + W_c Mish(c) + bias: `obs_film` computes the observation part once
per policy step, `time_film` the lambda part (constant on a fixed grid, so cacheable), `combine_film` adds them.

A network built with a step encoder (`make_step_encoder`, for Temporal Policy's shortcut training) also takes the
size d of the jump it is asked for: its time embedding is time_encoder(lam) + step_encoder(d), d = 0 meaning the
instantaneous drift (the plain network). The step is part of the time terms, so it is cached with them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from tp_policy_node.models.embeddings import SinusoidalTimeEmbedding


def make_time_encoder(dim: int, time_scale: float) -> nn.Sequential:
    """Sinusoidal embedding of a time in [0, 1] followed by Diffusion Policy's 2-layer MLP."""
    return nn.Sequential(
        SinusoidalTimeEmbedding(dim, time_scale), nn.Linear(dim, 4 * dim), nn.Mish(), nn.Linear(4 * dim, dim)
    )


def make_step_encoder(dim: int, time_scale: float, enabled: bool) -> nn.Sequential | None:
    """The embedding of the jump size d in [0, 1] (shortcut training), or None for a plain drift network."""
    return make_time_encoder(dim, time_scale) if enabled else None


class FiLMTerms:
    """Mixin for a network with `time_encoder`, `step_encoder` (or None), `obs_dim` and `film_blocks()`."""

    def time_film(self, lam: torch.Tensor, step: torch.Tensor | None = None) -> list[torch.Tensor]:
        """The lambda- (and jump-size-) dependent FiLM part of every block: lam, step (B,) -> [(B, 2C)]
        (includes the biases). `step` is ignored by a network without a step encoder; None means d = 0."""
        t = self.time_encoder(lam)
        if self.step_encoder is not None:
            t = t + self.step_encoder(torch.zeros_like(lam) if step is None else step.to(lam).expand_as(lam))
        t = F.mish(t)
        return [b.film_time(t) for b in self.film_blocks()]

    def obs_film(self, obs: torch.Tensor | None) -> list[torch.Tensor] | None:
        """The observation-dependent FiLM part of every block: obs (B, obs_dim) -> [(B, 2C)]; run once per step."""
        if self.obs_dim == 0:
            return None
        if obs is None or obs.shape[-1] != self.obs_dim:
            got = None if obs is None else tuple(obs.shape)
            raise ValueError(f"{type(self).__name__} expects an observation vector of {self.obs_dim} features, "
                             f"got {got}")
        c = F.mish(obs)
        return [b.film_obs(c) for b in self.film_blocks()]

    @staticmethod
    def combine_film(time_terms: list[torch.Tensor], obs_terms: list[torch.Tensor] | None) -> list[torch.Tensor]:
        if obs_terms is None:
            return time_terms
        return [t + o for t, o in zip(time_terms, obs_terms)]

"""FiLM conditioning terms shared by the drift networks (ConditionalUnet1D, FiLMMLP).

Every conditioned block holds `film_time: Linear(time_dim -> 2C)` and `film_obs: Linear(obs_dim -> 2C)` (no bias),
the two column blocks of Diffusion Policy's single Linear over Mish([t; c]). Since Mish acts elementwise, a
block's FiLM terms are exactly W_t Mish(t) + W_c Mish(c) + bias: `obs_film` computes the observation part once
per policy step, `time_film` the lambda part (constant on a fixed grid, so cacheable), `combine_film` adds them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


class FiLMTerms:
    """Mixin for a network with `time_encoder`, `obs_dim` and `film_blocks()`."""

    def time_film(self, lam: torch.Tensor) -> list[torch.Tensor]:
        """The lambda-dependent FiLM part of every block: lam (B,) -> [(B, 2C)] (includes the biases)."""
        t = F.mish(self.time_encoder(lam))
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

"""A small MLP drift network for low-dimensional problems (toy checks of the generative methods).

Same call signature as ConditionalUnet1D.forward, so every generative method trains and samples it alike:
(sample (B, H, D), lam (B,), source (B, H, D) or None, obs (B, C) or None) -> (B, H, D).
"""

from __future__ import annotations

import torch
from torch import nn

from tp_policy_node.models.embeddings import SinusoidalTimeEmbedding


class MLPField(nn.Module):
    def __init__(self, horizon: int, dim: int, source: bool, obs_dim: int = 0, hidden: int = 128, layers: int = 3,
                 time_embed_dim: int = 32, time_scale: float = 100.0):
        super().__init__()
        self.horizon, self.dim, self.use_source, self.obs_dim = horizon, dim, source, obs_dim
        self.time = SinusoidalTimeEmbedding(time_embed_dim, time_scale)
        width = horizon * dim * (2 if source else 1) + obs_dim + time_embed_dim
        mods: list[nn.Module] = []
        for _ in range(layers):
            mods += [nn.Linear(width, hidden), nn.SiLU()]
            width = hidden
        mods.append(nn.Linear(width, horizon * dim))
        self.net = nn.Sequential(*mods)

    def forward(self, sample, lam, source=None, obs=None):
        b = sample.shape[0]
        if lam.ndim == 0:
            lam = lam.expand(b)
        parts = [sample.reshape(b, -1)]
        if self.use_source:
            parts.append(source.reshape(b, -1))
        if self.obs_dim:
            parts.append(obs.reshape(b, -1))
        parts.append(self.time(lam))
        return self.net(torch.cat(parts, dim=-1)).reshape(b, self.horizon, self.dim)

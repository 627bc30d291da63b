"""Embeddings of the interpolation time lambda (or a diffusion step) for FiLM conditioning."""

from __future__ import annotations

import math

import torch
from torch import nn


class SinusoidalTimeEmbedding(nn.Module):
    """Transformer-style sinusoidal embedding of a continuous time in [0, 1].

    Diffusion Policy embeds integer steps 0..100 with max period 10000; a raw lambda in [0, 1] would only use the
    lowest frequencies, so lambda is first multiplied by `time_scale` (method.md: "scale lam accordingly, e.g.
    lam * 1000").
    """

    def __init__(self, dim: int, time_scale: float = 1000.0, max_period: float = 10000.0):
        super().__init__()
        if dim % 2:
            raise ValueError(f"time embedding dim must be even, got {dim}")
        self.dim = dim
        self.time_scale = float(time_scale)
        half = dim // 2
        freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32) / max(half - 1, 1))
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, lam: torch.Tensor) -> torch.Tensor:
        """lam: (B,) in [0, 1] -> (B, dim)."""
        arg = (lam.to(self.freqs.dtype) * self.time_scale)[:, None] * self.freqs[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)

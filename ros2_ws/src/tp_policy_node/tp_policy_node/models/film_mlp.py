"""A FiLM-conditioned residual MLP drift network over the flattened chunk (the U-Net's state-only rival).

The chunk is short (16 rows of 9 values), so a plain MLP over the whole flattened chunk sees every row at once
where the U-Net builds that view through three levels of kernel-5 convolutions. Issue 17 measured such a network
(1M parameters, a 2-layer encoder of the low-dim conditioning) well ahead of the cpu-preset U-Net per training
step on a state-only benchmark; this file is that test-bed, built into the library so both are compared on the
same data, windows, steps and batch, and selectable as `policy.network: film_mlp`.

Same interface as ConditionalUnet1D (`time_film`, `obs_film`, `combine_film` from models/film.py,
`forward_with_film`, `film_blocks`), so the policy's hoisted inference (observation FiLM once per step, time FiLM
cached per grid point) and the ONNX export run it unchanged:
    h = Linear([x_lam; x0] flattened)
    per block: h = h + W2 Dropout(Mish((1 + scale) * W1 Mish(LayerNorm(h)) + bias)),  (scale, bias) = FiLM(lam, c)
    out = Linear(Mish(LayerNorm(h))) reshaped to (H, D)

With `step_embedding` (Temporal Policy's shortcut training) the time terms also embed the jump size d
(models/film.py). FiLM uses (1 + scale), not the U-Net's raw scale: a residual MLP should start as the identity on its
features, not with every block's scale near 0.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from tp_policy_node.models.film import FiLMTerms, make_step_encoder, make_time_encoder


class FiLMResidualBlock(nn.Module):
    """LayerNorm -> Linear -> FiLM -> Mish -> Dropout -> Linear, added to the input."""

    def __init__(self, width: int, time_dim: int, obs_dim: int, dropout: float):
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.fc1 = nn.Linear(width, width)
        self.fc2 = nn.Linear(width, width)
        self.dropout = nn.Dropout(dropout)
        self.out_ch = width
        self.film_time = nn.Linear(time_dim, 2 * width)
        self.film_obs = nn.Linear(obs_dim, 2 * width, bias=False) if obs_dim > 0 else None

    def forward(self, h: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        scale, bias = film[:, : self.out_ch], film[:, self.out_ch :]
        out = self.fc1(F.mish(self.norm(h)))
        out = self.dropout(F.mish((1 + scale) * out + bias))
        return h + self.fc2(out)


class FiLMMLP(FiLMTerms, nn.Module):
    """b_theta(x, x0, lambda, c): (B, T, sample_dim) sample [+ (B, T, source_dim) source] -> (B, T, sample_dim)."""

    def __init__(
        self,
        horizon: int,
        sample_dim: int,
        source_dim: int = 0,
        obs_dim: int = 0,
        width: int = 512,
        blocks: int = 3,
        time_embed_dim: int = 64,
        time_scale: float = 1000.0,
        dropout: float = 0.0,
        step_embedding: bool = False,
    ):
        super().__init__()
        if blocks < 1 or width < 1:
            raise ValueError(f"film_mlp needs blocks >= 1 and width >= 1, got {blocks}, {width}")
        self.horizon, self.sample_dim, self.source_dim, self.obs_dim = horizon, sample_dim, source_dim, obs_dim
        self.time_encoder = make_time_encoder(time_embed_dim, time_scale)
        self.step_encoder = make_step_encoder(time_embed_dim, time_scale, step_embedding)
        self.inp = nn.Linear(horizon * (sample_dim + source_dim), width)
        self.blocks = nn.ModuleList(FiLMResidualBlock(width, time_embed_dim, obs_dim, dropout) for _ in range(blocks))
        self.out_norm = nn.LayerNorm(width)
        self.out = nn.Linear(width, horizon * sample_dim)

    # ------------------------------------------------------------------ FiLM terms (as ConditionalUnet1D)
    def film_blocks(self) -> list[FiLMResidualBlock]:
        return list(self.blocks)

    # ------------------------------------------------------------------ body
    def forward_with_film(
        self, sample: torch.Tensor, source: torch.Tensor | None, film: list[torch.Tensor]
    ) -> torch.Tensor:
        x = sample if source is None else torch.cat([sample, source], dim=-1)
        if x.shape[1:] != (self.horizon, self.sample_dim + self.source_dim):
            raise ValueError(
                f"film_mlp expects ({self.horizon}, {self.sample_dim} + {self.source_dim}) inputs, got "
                f"{tuple(x.shape[1:])}"
            )
        b = x.shape[0]
        h = self.inp(x.reshape(b, -1))
        for block, terms in zip(self.blocks, film):
            h = block(h, terms.expand(b, -1))
        return self.out(F.mish(self.out_norm(h))).reshape(b, self.horizon, self.sample_dim)

    def forward(self, sample, lam, source=None, obs=None, step=None):
        if lam.ndim == 0:
            lam = lam.expand(sample.shape[0])
        film = self.combine_film(self.time_film(lam, step), self.obs_film(obs))
        return self.forward_with_film(sample, source, film)

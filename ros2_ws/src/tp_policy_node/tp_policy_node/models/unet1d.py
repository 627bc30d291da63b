"""1D conditional U-Net over the chunk's time axis (Diffusion Policy's ConditionalUnet1D, one readable file).

Conv1d-GroupNorm-Mish residual blocks (kernel 5 in the presets), FiLM conditioning (per-channel scale and bias
predicted from the conditioning vector), down/up-sampling by 2, skip connections. Differences from Diffusion
Policy's file, all needed by Temporal Policy:
- `source_dim` extra input channels carry x0 (the state history), concatenated with the generated sample along
  the feature axis (method.md); the output has only the sample's `sample_dim` channels.
- The time input is a continuous lambda in [0, 1], embedded by `SinusoidalTimeEmbedding` (scaled by 1000);
  with `step_embedding` (shortcut training) the jump size d is embedded the same way and added (models/film.py).
- FiLM is linear after a Mish that acts elementwise, so every block's FiLM terms split exactly into a time part
  and an observation part: Linear(Mish([t; c])) = W_t Mish(t) + W_c Mish(c) + bias. `obs_film` computes the
  observation part once per policy step and `time_film` the time part (constant for a fixed lambda grid, so
  cacheable); `forward_with_film` runs the convolutional body. `forward` is the plain composition of the three.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from tp_policy_node.models.film import FiLMTerms, make_step_encoder, make_time_encoder


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, in_ch: int, out_ch: int, kernel_size: int, n_groups: int = 8):
        super().__init__()
        self.conv = nn.Conv1d(in_ch, out_ch, kernel_size, padding=kernel_size // 2)
        self.norm = nn.GroupNorm(n_groups, out_ch)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.mish(self.norm(self.conv(x)))


class ConditionalResidualBlock1D(nn.Module):
    """Two Conv1dBlocks; FiLM (scale, bias) from the conditioning between them; 1x1 residual projection."""

    def __init__(self, in_ch: int, out_ch: int, time_dim: int, obs_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.block1 = Conv1dBlock(in_ch, out_ch, kernel_size, n_groups)
        self.block2 = Conv1dBlock(out_ch, out_ch, kernel_size, n_groups)
        self.out_ch = out_ch
        # One Linear(time_dim + obs_dim -> 2 out_ch) in Diffusion Policy, stored as its two column blocks.
        self.film_time = nn.Linear(time_dim, 2 * out_ch)
        self.film_obs = nn.Linear(obs_dim, 2 * out_ch, bias=False) if obs_dim > 0 else None
        self.residual = nn.Conv1d(in_ch, out_ch, 1) if in_ch != out_ch else nn.Identity()

    def forward(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """x: (B, in_ch, T); film: (B, 2 out_ch) = [scale; bias]."""
        out = self.block1(x)
        scale, bias = film[:, : self.out_ch, None], film[:, self.out_ch :, None]
        out = self.block2(scale * out + bias)
        return out + self.residual(x)


class ConditionalUnet1D(FiLMTerms, nn.Module):
    """b_theta(x, x0, lambda, c): (B, T, sample_dim) sample [+ (B, T, source_dim) source] -> (B, T, sample_dim)."""

    def __init__(
        self,
        sample_dim: int,
        source_dim: int = 0,
        obs_dim: int = 0,
        time_embed_dim: int = 256,
        down_dims: Sequence[int] = (256, 512, 1024),
        kernel_size: int = 5,
        n_groups: int = 8,
        time_scale: float = 1000.0,
        step_embedding: bool = False,
    ):
        super().__init__()
        if not down_dims:
            raise ValueError("down_dims must name at least one level")
        for dim in down_dims:
            if dim % n_groups:
                raise ValueError(f"down_dims {tuple(down_dims)} must be multiples of n_groups = {n_groups}")
        self.sample_dim, self.source_dim, self.obs_dim = sample_dim, source_dim, obs_dim
        self.num_levels = len(down_dims)
        self.time_encoder = make_time_encoder(time_embed_dim, time_scale)
        self.step_encoder = make_step_encoder(time_embed_dim, time_scale, step_embedding)

        def block(i: int, o: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(i, o, time_embed_dim, obs_dim, kernel_size, n_groups)

        dims = [sample_dim + source_dim, *down_dims]
        self.down = nn.ModuleList()
        for level, (d_in, d_out) in enumerate(zip(dims[:-1], dims[1:])):
            last = level == len(down_dims) - 1
            self.down.append(
                nn.ModuleList(
                    [block(d_in, d_out), block(d_out, d_out), nn.Conv1d(d_out, d_out, 3, 2, 1) if not last else None]
                )
            )
        self.mid = nn.ModuleList([block(dims[-1], dims[-1]), block(dims[-1], dims[-1])])
        self.up = nn.ModuleList()
        for d_in, d_out in reversed(list(zip(dims[1:-1], dims[2:]))):
            self.up.append(
                nn.ModuleList([block(2 * d_out, d_in), block(d_in, d_in), nn.ConvTranspose1d(d_in, d_in, 4, 2, 1)])
            )
        self.final = nn.Sequential(Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups))
        self.final_proj = nn.Conv1d(down_dims[0], sample_dim, 1)

    # ------------------------------------------------------------------ FiLM terms
    def film_blocks(self) -> list[ConditionalResidualBlock1D]:
        """Every conditioned block, in the order forward_with_film consumes their FiLM terms."""
        blocks = [b for level in self.down for b in level[:2]]
        blocks += list(self.mid)
        blocks += [b for level in self.up for b in level[:2]]
        return blocks

    # ------------------------------------------------------------------ body
    def forward_with_film(
        self, sample: torch.Tensor, source: torch.Tensor | None, film: list[torch.Tensor]
    ) -> torch.Tensor:
        """sample (B, T, sample_dim), source (B, T, source_dim) or None, film from time_film/obs_film."""
        x = sample if source is None else torch.cat([sample, source], dim=-1)
        if x.shape[-1] != self.sample_dim + self.source_dim:
            raise ValueError(
                f"U-Net expects {self.sample_dim} sample + {self.source_dim} source features, got {x.shape[-1]}"
            )
        steps = x.shape[1]
        if steps % 2 ** (self.num_levels - 1):
            raise ValueError(f"chunk length {steps} must be divisible by 2^{self.num_levels - 1} for this U-Net")
        x = x.transpose(1, 2)
        terms = iter(film)
        skips = []
        for block1, block2, downsample in self.down:
            x = block2(block1(x, next(terms)), next(terms))
            skips.append(x)
            if downsample is not None:
                x = downsample(x)
        for block in self.mid:
            x = block(x, next(terms))
        for block1, block2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = block2(block1(x, next(terms)), next(terms))
            x = upsample(x)
        x = self.final_proj(self.final(x))
        return x.transpose(1, 2)

    def forward(
        self,
        sample: torch.Tensor,
        lam: torch.Tensor,
        source: torch.Tensor | None = None,
        obs: torch.Tensor | None = None,
        step: torch.Tensor | None = None,
    ) -> torch.Tensor:
        if lam.ndim == 0:
            lam = lam.expand(sample.shape[0])
        film = self.combine_film(self.time_film(lam, step), self.obs_film(obs))
        return self.forward_with_film(sample, source, film)

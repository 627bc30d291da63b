"""Exponential moving average of the weights with Diffusion Policy's warm-up schedule.

decay(step) = clamp(1 - (1 + step / inv_gamma)^-power, min_decay, max_decay), 0 for the first update
(diffusers' EMAModel / Diffusion Policy's EMAModel with power 0.75).
"""

from __future__ import annotations

import copy

import torch
from torch import nn


def ema_decay(step: int, power: float, inv_gamma: float, min_decay: float, max_decay: float, after: int = 0) -> float:
    """The EMA decay used for the update after optimizer step number `step` (1-based)."""
    s = max(0, step - after - 1)
    if s <= 0:
        return 0.0
    value = 1.0 - (1.0 + s / inv_gamma) ** -power
    return max(min_decay, min(value, max_decay))


class EMA:
    def __init__(self, model: nn.Module, power: float = 0.75, inv_gamma: float = 1.0,
                 min_decay: float = 0.0, max_decay: float = 0.9999, update_after_step: int = 0):
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.power, self.inv_gamma = power, inv_gamma
        self.min_decay, self.max_decay, self.after = min_decay, max_decay, update_after_step

    @torch.no_grad()
    def update(self, model: nn.Module, step: int) -> float:
        """Blend `model`'s weights in after optimizer step `step` (1-based); returns the decay used."""
        decay = ema_decay(step, self.power, self.inv_gamma, self.min_decay, self.max_decay, self.after)
        ema_params = list(self.model.parameters())
        # ema <- decay * ema + (1 - decay) * p, as one multi-tensor op (2x faster than a Python loop on CPU).
        torch._foreach_lerp_(ema_params, [p.detach() for p in model.parameters()], 1.0 - decay)
        for ema_b, b in zip(self.model.buffers(), model.buffers()):
            ema_b.copy_(b)
        return decay

"""The policy's input at one policy tick: the contract between resampler, dataset windows and policy.

The live resampler (policy node, closed-loop evaluation) and the dataset windows (training, offline
evaluation) both produce `Observation`s; the policy consumes them. Every window is on the policy grid and
has its newest entry last.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Observation:
    stamp_s: float  # the tick time t; chunks computed from this observation carry it as their stamp
    state_history: np.ndarray  # (H, D) s[t-H+1 .. t], un-normalized: Temporal Policy's source x0
    low_dim: np.ndarray  # (To, L) low-dim conditioning window, L may be 0
    images: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> (To, h, w, 3) uint8 RGB

    def check_finite(self) -> None:
        """Refuse NaN/Inf before they reach a network (images are uint8 and cannot hold them)."""
        for label, arr in (("state_history", self.state_history), ("low_dim", self.low_dim)):
            if not np.all(np.isfinite(arr)):
                rows = sorted({int(i) for i in np.argwhere(~np.isfinite(arr))[:, 0]})
                raise ValueError(f"observation at t={self.stamp_s:.3f} s: {label} is not finite in rows {rows}")

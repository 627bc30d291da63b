"""One per-dimension normalizer (standardization) shared by x0 and x1, with a floored spread.

State and action share one representation, so x0 and x1 share ONE normalizer fitted on the training states
(method.md). Each dimension's spread is max(std, range_fraction * (max - min), min_spread): a nearly constant
dimension (a gripper that rarely moves) would otherwise blow up to huge normalized values and make the temporal
coupling look worse than pure noise. The same class (fitted separately) normalizes low-dim conditioning.
It also keeps each dimension's data range (`low`, `high`): the policy clamps its chunks to the demos' range
(policy/processing.py `clamp_to_range`), as Diffusion Policy clips its actions to the normalized data range,
and, for a dimension that takes only a few distinct values in the data (the hand's velocity command: open, stop,
close), those values (`levels`): the policy snaps its chunks onto them (`snap_to_levels`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

# A dimension with at most this many distinct values in the fitted data is discrete (its values kept as levels).
MAX_LEVELS = 4


@dataclass(frozen=True)
class NormalizerConfig:
    min_spread: float = 1e-3  # absolute floor, in the dimension's units
    range_fraction: float = 0.2  # floor relative to the dimension's range: normalized values stay within +-1/this

    def validate(self) -> None:
        if not self.min_spread > 0:
            raise ValueError(f"min_spread must be > 0, got {self.min_spread}")
        if not 0 <= self.range_fraction <= 1:
            raise ValueError(f"range_fraction must be in [0, 1], got {self.range_fraction}")


class Normalizer:
    """x_norm = (x - mean) / spread per dimension; works on numpy arrays and torch tensors (last axis = D)."""

    def __init__(self, mean, spread, names=None, low=None, high=None, levels=None):
        self.mean = np.asarray(mean, dtype=np.float64).reshape(-1)
        self.spread = np.asarray(spread, dtype=np.float64).reshape(-1)
        if self.mean.shape != self.spread.shape:
            raise ValueError(f"normalizer mean {self.mean.shape} and spread {self.spread.shape} differ")
        # The fitted data's range; None for records written before it was kept (then nothing is clamped).
        self.low = None if low is None else np.asarray(low, dtype=np.float64).reshape(-1)
        self.high = None if high is None else np.asarray(high, dtype=np.float64).reshape(-1)
        if (self.low is None) != (self.high is None) or (
            self.low is not None and (self.low.shape != self.mean.shape or self.high.shape != self.mean.shape
                                      or not np.all(self.low <= self.high))
        ):
            raise ValueError("normalizer low/high must both be given, match the mean's shape and have low <= high")
        if not (np.all(np.isfinite(self.mean)) and np.all(np.isfinite(self.spread)) and np.all(self.spread > 0)):
            raise ValueError("normalizer mean/spread must be finite and spread > 0")
        self.names = tuple(names) if names is not None else tuple(str(i) for i in range(self.dim))
        if len(self.names) != self.dim:
            raise ValueError(f"normalizer has {self.dim} dims but {len(self.names)} names")
        # Per dimension the sorted distinct values of a discrete dimension, else None; None for records without.
        self.levels = None if levels is None else tuple(
            None if v is None else tuple(float(x) for x in v) for v in levels)
        if self.levels is not None and (len(self.levels) != self.dim or any(
                v is not None and (not v or not all(np.isfinite(v))) for v in self.levels)):
            raise ValueError(f"normalizer levels must name {self.dim} dimensions, each null or finite values")

    @property
    def dim(self) -> int:
        return int(self.mean.size)

    @classmethod
    def fit(cls, data: np.ndarray, config: NormalizerConfig | None = None, names=None) -> "Normalizer":
        """Fit on rows of `data` (N, D)."""
        config = config or NormalizerConfig()
        data = np.asarray(data, dtype=np.float64)
        if data.ndim != 2:
            raise ValueError(f"normalizer fit needs (N, D) data, got {data.shape}")
        if data.shape[1] == 0:
            return cls(np.zeros(0), np.ones(0), names)
        if data.shape[0] == 0:
            raise ValueError("normalizer fit needs at least one row")
        if not np.all(np.isfinite(data)):
            raise ValueError("normalizer fit data holds NaN or Inf")
        std = data.std(axis=0)
        span = data.max(axis=0) - data.min(axis=0)
        spread = np.maximum(np.maximum(std, config.range_fraction * span), config.min_spread)
        levels = []
        for column in data.T:
            distinct = np.unique(column)
            levels.append(distinct.tolist() if distinct.size <= MAX_LEVELS else None)
        return cls(data.mean(axis=0), spread, names, data.min(axis=0), data.max(axis=0), levels)

    def _check(self, x) -> None:
        if x.shape[-1] != self.dim:
            raise ValueError(f"normalizer expects {self.dim} features in the last axis, got shape {tuple(x.shape)}")

    def normalize(self, x):
        self._check(x)
        if isinstance(x, torch.Tensor):
            m, s = (torch.as_tensor(a, dtype=x.dtype, device=x.device) for a in (self.mean, self.spread))
            return (x - m) / s
        return (np.asarray(x, dtype=np.float64) - self.mean) / self.spread

    def unnormalize(self, x):
        self._check(x)
        if isinstance(x, torch.Tensor):
            m, s = (torch.as_tensor(a, dtype=x.dtype, device=x.device) for a in (self.mean, self.spread))
            return x * s + m
        return np.asarray(x, dtype=np.float64) * self.spread + self.mean

    def to_dict(self) -> dict:
        # Python floats print their shortest round-tripping repr, so JSON preserves the float64 values exactly.
        out = {"names": list(self.names), "mean": self.mean.tolist(), "spread": self.spread.tolist()}
        if self.low is not None:
            out |= {"low": self.low.tolist(), "high": self.high.tolist()}
        if self.levels is not None:
            out["levels"] = [None if v is None else list(v) for v in self.levels]
        return out

    @classmethod
    def from_dict(cls, data: dict) -> "Normalizer":
        try:
            return cls(data["mean"], data["spread"], data.get("names"), data.get("low"), data.get("high"),
                       data.get("levels"))
        except KeyError as exc:
            raise ValueError(f"normalizer record lacks {exc.args[0]!r}") from None

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, Normalizer)
            and np.array_equal(self.mean, other.mean)
            and np.array_equal(self.spread, other.spread)
            and self.names == other.names
        )

"""Static coupling cost (paper Sec. III-B): E||x1 - x0||^2 on standardized data, against 2 H D.

For an independent Gaussian source the expected cost is 2 H D (both marginals standardized); the temporal
coupling must come out far below it. Because the normalizer floors each dimension's spread, the data's own
marginals may have E||x||^2 < H D; the cost of an independent coupling of these very marginals,
E||x0||^2 + E||x1||^2 (+ the mean term), is reported too.
"""

from __future__ import annotations

import numpy as np


def static_coupling_cost(x0: np.ndarray, x1: np.ndarray) -> dict:
    """x0, x1: (N, H, D) normalized pairs -> {temporal, independent_gaussian (2HD), ratio, ...}."""
    x0 = np.asarray(x0, dtype=np.float64)
    x1 = np.asarray(x1, dtype=np.float64)
    if x0.shape != x1.shape or x0.ndim != 3:
        raise ValueError(f"x0 and x1 must both be (N, H, D), got {x0.shape} and {x1.shape}")
    n, h, d = x0.shape
    temporal = float(((x1 - x0) ** 2).sum(axis=(1, 2)).mean())
    gaussian = 2.0 * h * d
    # An independent coupling of the empirical marginals: E||x1||^2 + E||x0||^2 - 2 E[x1]^T E[x0].
    m0, m1 = x0.mean(axis=0), x1.mean(axis=0)
    independent = float((x0**2).sum(axis=(1, 2)).mean() + (x1**2).sum(axis=(1, 2)).mean() - 2.0 * (m0 * m1).sum())
    return {
        "temporal": temporal,
        "independent_gaussian_2HD": gaussian,
        "ratio_to_2HD": temporal / gaussian,
        "independent_empirical": independent,
        "ratio_to_independent_empirical": temporal / independent if independent > 0 else None,
        "pairs": int(n),
        "H": int(h),
        "D": int(d),
    }

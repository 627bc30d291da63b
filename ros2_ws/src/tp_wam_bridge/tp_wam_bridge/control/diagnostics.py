"""Per-cycle records kept in preallocated ring buffers (no allocation in the 500 Hz loop) and their summaries."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Summary:
    """Distribution of one recorded quantity over the cycles kept [unit of the record]."""

    count: int
    mean: float
    p50: float
    p99: float
    max: float

    def scaled(self, factor: float) -> Summary:
        return Summary(self.count, self.mean * factor, self.p50 * factor, self.p99 * factor, self.max * factor)


class RingRecord:
    """The last `capacity` rows of a fixed set of float columns."""

    def __init__(self, columns: tuple[str, ...], capacity: int):
        self.columns = tuple(columns)
        self.capacity = int(capacity)
        self._data = np.full((self.capacity, len(self.columns)), np.nan)
        self._index = {c: i for i, c in enumerate(self.columns)}
        self.count = 0  # rows ever appended

    def append(self, *values: float) -> None:
        self._data[self.count % self.capacity] = values
        self.count += 1

    def column(self, name: str) -> np.ndarray:
        """The kept values of one column, oldest first."""
        n = min(self.count, self.capacity)
        col = self._data[:, self._index[name]]
        if self.count <= self.capacity:
            return col[:n].copy()
        start = self.count % self.capacity
        return np.concatenate([col[start:], col[:start]])

    def summary(self, name: str) -> Summary:
        values = self.column(name)
        values = values[np.isfinite(values)]
        if values.size == 0:
            return Summary(0, float("nan"), float("nan"), float("nan"), float("nan"))
        return Summary(int(values.size), float(values.mean()), float(np.percentile(values, 50)),
                       float(np.percentile(values, 99)), float(values.max()))

    def clear(self) -> None:
        self._data[:] = np.nan
        self.count = 0

"""Tracking error between two joint streams: the simulated follower of a replay vs the recorded one.

The reference is linearly interpolated at the stamps of the stream under test, inside their common time
range, skipping stretches where the reference has a gap (no sample for longer than `max_gap_s`); errors
are per joint [rad]: RMS, mean, 95th percentile and maximum of |actual - reference|. With `max_lag_s` the
comparison also reports the time shift of the actual stream that minimizes the total RMS (a replay delays
the follower by the bridge's and the transport's latencies; the shifted RMS separates that delay from
tracking error).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class JointStream:
    stamps_s: np.ndarray  # (n,) increasing
    position: np.ndarray  # (n, J)
    names: tuple[str, ...]
    label: str = ""

    def __post_init__(self) -> None:
        t, q = np.asarray(self.stamps_s, float), np.asarray(self.position, float)
        if t.ndim != 1 or q.ndim != 2 or q.shape != (t.size, len(self.names)):
            raise ValueError(f"{self.label or 'stream'}: stamps {t.shape} and positions {q.shape} do not fit "
                             f"{len(self.names)} joints")
        if t.size < 2:
            raise ValueError(f"{self.label or 'stream'}: needs at least 2 samples, has {t.size}")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"{self.label or 'stream'}: stamps are not strictly increasing")
        object.__setattr__(self, "stamps_s", t)
        object.__setattr__(self, "position", q)

    def columns(self, names: tuple[str, ...]) -> "JointStream":
        missing = [n for n in names if n not in self.names]
        if missing:
            raise ValueError(f"{self.label or 'stream'} lacks joints {missing} (it has {list(self.names)})")
        idx = [self.names.index(n) for n in names]
        return JointStream(self.stamps_s, self.position[:, idx], tuple(names), self.label)

    def stretches(self, max_gap_s: float) -> list[tuple[int, int]]:
        """[start, stop) index ranges without a gap longer than max_gap_s between samples, in time order."""
        breaks = np.flatnonzero(np.diff(self.stamps_s) > max_gap_s) + 1
        edges = [0, *breaks.tolist(), self.stamps_s.size]
        return list(zip(edges[:-1], edges[1:]))

    def slice(self, start: int, stop: int) -> "JointStream":
        return JointStream(self.stamps_s[start:stop], self.position[start:stop], self.names, self.label)


@dataclass(frozen=True)
class JointError:
    name: str
    rms_rad: float
    mean_rad: float  # signed: actual - reference
    p95_rad: float
    max_rad: float


@dataclass(frozen=True)
class TrackingReport:
    actual: str
    reference: str
    samples: int
    start_s: float
    end_s: float
    joints: tuple[JointError, ...]
    best_lag_s: float | None = None  # shift of the actual stream minimizing the RMS (None: not searched)
    rms_at_best_lag_rad: float | None = None

    @property
    def total_rms_rad(self) -> float:
        return float(np.sqrt(np.mean([j.rms_rad**2 for j in self.joints])))

    @property
    def max_rad(self) -> float:
        return max(j.max_rad for j in self.joints)

    def table(self) -> str:
        lines = [
            f"tracking error of {self.actual} vs {self.reference}: {self.samples} samples over "
            f"{self.end_s - self.start_s:.2f} s",
            f"{'joint':<14}{'rms [rad]':>12}{'mean [rad]':>12}{'p95 [rad]':>12}{'max [rad]':>12}",
        ]
        for j in self.joints:
            lines.append(f"{j.name:<14}{j.rms_rad:>12.5f}{j.mean_rad:>12.5f}{j.p95_rad:>12.5f}{j.max_rad:>12.5f}")
        lines.append(f"{'all':<14}{self.total_rms_rad:>12.5f}{'':>12}{'':>12}{self.max_rad:>12.5f}")
        if self.best_lag_s is not None:
            lines.append(f"best time shift {self.best_lag_s * 1000:+.1f} ms: rms {self.rms_at_best_lag_rad:.5f} rad")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        out = asdict(self)
        out["total_rms_rad"] = self.total_rms_rad
        out["max_rad"] = self.max_rad
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)


def _resample(reference: JointStream, t: np.ndarray, max_gap_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Reference positions at times t (inside its range) and a mask of the times not inside a gap."""
    rt = reference.stamps_s
    inside = (t >= rt[0]) & (t <= rt[-1])
    i = np.clip(np.searchsorted(rt, t, side="right"), 1, rt.size - 1)
    ok = inside & ((rt[i] - rt[i - 1]) <= max_gap_s)
    q = np.stack([np.interp(t, rt, reference.position[:, j]) for j in range(len(reference.names))], axis=1)
    return q, ok


def compare_streams(
    actual: JointStream,
    reference: JointStream,
    max_gap_s: float = 0.05,
    max_lag_s: float = 0.0,
    lag_step_s: float = 0.002,
) -> TrackingReport:
    """Per-joint error of `actual` against `reference` (joints matched by name, in actual's order)."""
    reference = reference.columns(actual.names)
    q_ref, ok = _resample(reference, actual.stamps_s, max_gap_s)
    if ok.sum() < 2:
        raise ValueError(
            f"{actual.label} ({actual.stamps_s[0]:.3f}..{actual.stamps_s[-1]:.3f} s) and {reference.label} "
            f"({reference.stamps_s[0]:.3f}..{reference.stamps_s[-1]:.3f} s) do not overlap in time"
        )
    err = actual.position[ok] - q_ref[ok]
    absolute = np.abs(err)
    joints = tuple(
        JointError(
            name=name,
            rms_rad=float(np.sqrt(np.mean(err[:, j] ** 2))),
            mean_rad=float(np.mean(err[:, j])),
            p95_rad=float(np.percentile(absolute[:, j], 95)),
            max_rad=float(np.max(absolute[:, j])),
        )
        for j, name in enumerate(actual.names)
    )
    best_lag = best_rms = None
    if max_lag_s > 0:
        shifts = np.arange(-max_lag_s, max_lag_s + lag_step_s / 2, lag_step_s)
        rms = []
        for s in shifts:
            q_s, ok_s = _resample(reference, actual.stamps_s - s, max_gap_s)
            rms.append(np.sqrt(np.mean((actual.position[ok_s] - q_s[ok_s]) ** 2)) if ok_s.sum() > 1 else np.inf)
        k = int(np.argmin(rms))
        best_lag, best_rms = float(shifts[k]), float(rms[k])
    t_ok = actual.stamps_s[ok]
    return TrackingReport(
        actual=actual.label or "actual",
        reference=reference.label or "reference",
        samples=int(ok.sum()),
        start_s=float(t_ok[0]),
        end_s=float(t_ok[-1]),
        joints=joints,
        best_lag_s=best_lag,
        rms_at_best_lag_rad=best_rms,
    )

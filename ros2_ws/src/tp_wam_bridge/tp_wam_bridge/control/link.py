"""Freshness of a measured stream (the leader link, the follower state), in the bridge's own clock.

A sample is fresh when its stamp is newer than the last one seen and all its values are finite. The stream is
lost once no fresh sample came for `timeout_s` (the lab's leader link: 20 ms = 10 missed 2 ms cycles), and
comes back only after fresh samples kept arriving (no gap beyond the timeout) for `relink_after_s`, so one
stray packet does not re-engage the coupling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tp_wam_bridge.cell_io import ArmState


@dataclass(frozen=True)
class LinkEvent:
    """What changed in this cycle: the link was just lost or just restored (at most one is True)."""

    lost: bool = False
    restored: bool = False


class LinkMonitor:
    def __init__(self, timeout_s: float, relink_after_s: float, name: str = "leader"):
        self.timeout_s = float(timeout_s)
        self.relink_after_s = float(relink_after_s)
        self.name = name
        self.linked = False
        self.losses = 0
        self._last_stamp = -math.inf
        self._last_fresh_t = -math.inf
        self._fresh_since_t = math.inf  # start of the current run of fresh samples
        self.last_reason = f"{name}: no state received yet"

    def update(self, t_s: float, sample: ArmState | None) -> LinkEvent:
        fresh = sample is not None and sample.stamp_s > self._last_stamp and _finite(sample)
        if fresh:
            if t_s - self._last_fresh_t > self.timeout_s:
                self._fresh_since_t = t_s
            self._last_stamp = sample.stamp_s
            self._last_fresh_t = t_s
        gap_s = t_s - self._last_fresh_t
        if self.linked and gap_s > self.timeout_s:
            self.linked = False
            self.losses += 1
            self.last_reason = f"{self.name} link lost: no fresh state for {gap_s * 1e3:.1f} ms > " \
                               f"{self.timeout_s * 1e3:.1f} ms"
            return LinkEvent(lost=True)
        if not self.linked and fresh and t_s - self._fresh_since_t >= self.relink_after_s - 1e-12:
            self.linked = True
            self.last_reason = f"{self.name} link up: fresh state for {(t_s - self._fresh_since_t) * 1e3:.1f} ms"
            return LinkEvent(restored=True)
        return LinkEvent()

    def age_s(self, t_s: float) -> float:
        """Time since the last fresh sample [s] (inf before the first)."""
        return t_s - self._last_fresh_t


def _finite(sample: ArmState) -> bool:
    return bool(np.isfinite(sample.q_rad).all() and np.isfinite(sample.dq_rad_s).all())

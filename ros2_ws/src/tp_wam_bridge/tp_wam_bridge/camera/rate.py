"""Rate control for camera frames: which frames to publish so the long-run rate is the requested one."""

from __future__ import annotations

import math


class RateGate:
    """Absolute-deadline frame selection at `rate_hz` (0 = every frame).

    A frame is admitted when it arrives no earlier than `tolerance` periods before the next slot; the
    slot then advances by one period. The tolerance absorbs arrival jitter (a 30 FPS camera published at
    30 Hz would otherwise lose every frame that comes 1 ms early), and slots keep their phase, so 12 Hz
    from a 30 FPS camera averages 12 Hz instead of 10. After a stall the schedule restarts from now
    instead of bursting to catch up.
    """

    def __init__(self, rate_hz: float, tolerance: float = 0.25):
        if not (rate_hz >= 0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be >= 0 (0 = every frame), got {rate_hz}")
        if not 0 <= tolerance < 1:
            raise ValueError(f"tolerance must be in [0, 1), got {tolerance}")
        self.period_s = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self.tolerance = tolerance
        self.next_s: float | None = None

    def admit(self, now_s: float) -> bool:
        if self.period_s == 0.0:
            return True
        if self.next_s is None:
            self.next_s = now_s + self.period_s
            return True
        if now_s < self.next_s - self.tolerance * self.period_s:
            return False
        self.next_s += self.period_s
        if self.next_s <= now_s:  # stalled for more than a period: restart the schedule
            self.next_s = now_s + self.period_s
        return True

    def wait_s(self, now_s: float) -> float:
        """How long a paced source (a file) should sleep before its next frame."""
        if self.period_s == 0.0 or self.next_s is None:
            return 0.0
        return max(0.0, self.next_s - now_s)

    def reset(self) -> None:
        self.next_s = None

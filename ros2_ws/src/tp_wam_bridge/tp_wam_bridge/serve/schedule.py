"""What the bridge node publishes in each 500 Hz cycle, and handing it to a publisher thread.

`BridgeSchedule.due(state, arbitration)` decides per cycle, from the state's own clock: leader and follower
joint states whenever the backend delivered new ones (a state whose arm stamp did not advance is not new:
republishing it would give the resampler duplicated stamps), the hand state and the applied hand command at
the cell spec's rates, and the arbitration state at 10 Hz and on every change (architecture.md).

`PublishQueue` moves those messages off the control thread: the 500 Hz loop must not wait on serialization
or DDS. It keeps the newest items when the publisher falls behind and counts what it dropped.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from tp_wam_bridge.cell_io import CellState
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.msgs.convert import ArbitrationData


class RateSchedule:
    """Due at whole multiples k / rate_hz of the clock (the first call is due); skips slots that fell between calls.

    Whole multiples, not multiples from the first call: a 50 Hz stream then has a sample at every 10 Hz grid tick,
    as the lockstep runner's streams from a start at a whole second have (sim/lockstep.py), so the policy's
    observation of a tick is complete when that tick's samples are in, not up to a period later.
    """

    EPS_S = 1e-6  # stamps of ~1.8e9 s carry ~1e-7 s of rounding

    def __init__(self, rate_hz: float):
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.period_s = 1.0 / rate_hz
        self.next_s = -math.inf

    def due(self, t_s: float) -> bool:
        if t_s + self.EPS_S < self.next_s:
            return False
        # the next whole multiple of the period after t
        self.next_s = (math.floor((t_s + self.EPS_S) / self.period_s) + 1) * self.period_s
        return True


@dataclass(frozen=True)
class Due:
    """What to publish this cycle."""

    follower: bool = False
    leader: bool = False
    hand: bool = False
    applied: bool = False
    arbitration: bool = False


def _arbitration_key(arb: ArbitrationData) -> tuple:
    return (arb.mode, arb.requested_mode, arb.reason, arb.leader_linked, arb.transitions)


class BridgeSchedule:
    def __init__(self, spec: CellSpec, arbitration_rate_hz: float = 10.0):
        self.hand = RateSchedule(spec.hand.state.rate_hz)
        self.applied = RateSchedule(spec.hand.applied_rate_hz)
        self.arbitration = RateSchedule(arbitration_rate_hz)
        self._follower_stamp = -math.inf
        self._leader_stamp = -math.inf
        self._hand_stamp = -math.inf
        self._arb_key: tuple | None = None

    def due(self, state: CellState, arbitration: ArbitrationData) -> Due:
        t = state.t_s
        follower = state.follower.stamp_s > self._follower_stamp
        leader = state.leader.stamp_s > self._leader_stamp
        if follower:
            self._follower_stamp = state.follower.stamp_s
        if leader:
            self._leader_stamp = state.leader.stamp_s
        hand = False
        if state.hand.stamp_s > self._hand_stamp and self.hand.due(t):
            self._hand_stamp = state.hand.stamp_s
            hand = True
        key = _arbitration_key(arbitration)
        changed = key != self._arb_key
        arb = self.arbitration.due(t) or changed
        if arb:
            self._arb_key = key
        return Due(follower, leader, hand, self.applied.due(t), arb)


class PublishQueue:
    """A bounded hand-over from the control thread to a publisher thread (newest kept, drops counted)."""

    def __init__(self, publish: Callable[[Any], None], capacity: int = 2000,
                 on_error: Callable[[BaseException], None] | None = None):
        self.publish = publish
        self.on_error = on_error
        self._items: deque = deque(maxlen=capacity)
        self._cv = threading.Condition()
        self._stop = False
        self.put_count = 0
        self.published = 0
        self.dropped = 0
        self.errors = 0
        self._thread: threading.Thread | None = None

    def put(self, item: Any) -> None:
        """Never blocks: when full, the oldest item is dropped."""
        with self._cv:
            if len(self._items) == self._items.maxlen:
                self.dropped += 1
            self._items.append(item)
            self.put_count += 1
            self._cv.notify()

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="bridge-publisher", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Publish what is queued, then end the thread."""
        with self._cv:
            self._stop = True
            self._cv.notify()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._items and not self._stop:
                    self._cv.wait(0.5)
                if not self._items and self._stop:
                    return
                batch = list(self._items)
                self._items.clear()
            for item in batch:
                try:
                    self.publish(item)
                    self.published += 1
                except Exception as exc:  # a publish failure must not end the thread
                    self.errors += 1
                    if self.on_error is not None:
                        self.on_error(exc)

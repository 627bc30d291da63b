"""When the policy runs: the receding-horizon schedule, one implementation for the policy node and the evaluation.

The paper deploys Temporal Policy with receding horizon control: predict H = 16 rows, execute K = 8, then query
the network again (Sec. III-C; method.md "Windows"). The node ticks at 10 Hz, but a tick only starts an inference
when it is due:
- `execute` (the default): when waiting for the next tick would let the rows in use run out before the next
  chunk could arrive, i.e. when the time left until the last executed row of the newest chunk is below the
  expected delay (an EMA of the measured observation-to-delivery delays) plus one tick period (`lead_s`
  replaces that estimate with a fixed lead). Also at once when the bridge does not run the newest chunk:
  none yet, the bridge rejected it, or the bridge waits in HOLD for a chunk while POLICY is requested.
- `tick`: at every tick (the newest chunk replaces the previous one); measured: it breaks the policies trained
  here (docs/results.md), so it is an option for policies trained for it.
A chunk still being computed or delivered makes no new inference start (`busy_until_s`).

The policy node (nodes/policy_node.py) and the lockstep harness (evaluation/harness.py) both build one
`ReplanSchedule` and feed it the same events (`delivered`, `on_arbitration`), so the schedule that is evaluated
is the schedule that runs on the cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import ChunkData

REPLAN_MODES = ("execute", "tick")


@dataclass(frozen=True)
class ReplanState:
    """What the schedule knows at a moment (the node publishes it in tp_msgs/PolicyStatus)."""

    mode: str
    time_left_s: float  # until the last executed row of the newest delivered chunk (nan: none)
    lead_s: float
    expected_delay_s: float  # nan before the first delivery
    last_sequence: int  # of the newest delivered chunk (-1: none)


class ReplanSchedule:
    EMA_WEIGHT = 0.3  # of the newest delay in the expected-delay estimate

    def __init__(self, mode: str, period_s: float, lead_s: float | None = None):
        if mode not in REPLAN_MODES:
            raise ConfigError("replan", f"must be one of {list(REPLAN_MODES)}, got {mode!r}")
        if not period_s > 0:
            raise ConfigError("replan", f"the tick period must be > 0 s, got {period_s}")
        if lead_s is not None and not lead_s >= 0:
            raise ConfigError("replan_lead_s", f"must be >= 0 s, got {lead_s}")
        self.mode = mode
        self.period_s = float(period_s)
        self.fixed_lead_s = lead_s
        self.busy_until_s = -math.inf
        self.expected_delay_s: float | None = None
        self.end_of_execute_s: float | None = None  # last executed row of the newest delivered chunk
        self.last_sequence = -1
        self._replan_now = False
        self._rejected_seen: int | None = None

    # ------------------------------------------------------------------------------------------ events
    def delivered(self, chunk: ChunkData, delivered_s: float) -> None:
        """A chunk reaches the bridge at `delivered_s` (the node: when it is published; the harness: after the
        simulated inference latency). Until then no new inference starts."""
        times = chunk.row_times_s()
        self.end_of_execute_s = float(times[chunk.first_future_index + chunk.execute_steps - 1])
        self.last_sequence = int(chunk.sequence)
        self.busy_until_s = float(delivered_s)
        delay = float(delivered_s) - float(chunk.stamp_s)
        e = self.expected_delay_s
        self.expected_delay_s = delay if e is None else (1 - self.EMA_WEIGHT) * e + self.EMA_WEIGHT * delay
        self._replan_now = False

    def on_arbitration(self, mode: Mode, requested_mode: Mode, rejected_chunks: int) -> None:
        """The bridge's published state: replan at the next tick when it rejected a chunk since the last call, or
        holds while POLICY is requested (it waits for a chunk it can run)."""
        rejected = int(rejected_chunks)
        if self._rejected_seen is not None and rejected > self._rejected_seen:
            self._replan_now = True
        self._rejected_seen = rejected
        if Mode(requested_mode) == Mode.POLICY and Mode(mode) == Mode.HOLD:
            self._replan_now = True

    # ------------------------------------------------------------------------------------------ decisions
    def lead_s(self) -> float:
        if self.fixed_lead_s is not None:
            return self.fixed_lead_s
        return (self.expected_delay_s or 0.0) + self.period_s

    def time_left_s(self, now_s: float) -> float:
        return math.nan if self.end_of_execute_s is None else self.end_of_execute_s - now_s

    def due(self, now_s: float) -> bool:
        """Does the tick at `now_s` start an inference?"""
        if now_s < self.busy_until_s - 1e-9:
            return False
        if self.mode == "tick" or self._replan_now:
            return True
        left = self.time_left_s(now_s)
        return not math.isfinite(left) or left < self.lead_s() - 1e-9

    def state(self, now_s: float) -> ReplanState:
        e = self.expected_delay_s
        return ReplanState(self.mode, self.time_left_s(now_s), self.lead_s(), math.nan if e is None else e,
                           self.last_sequence)

"""One policy tick: the newest complete observation -> the policy -> an ActionChunk, or why not.

The observation is taken at the resampler's `ready_time_s()`: the newest grid tick at which every input
has arrived, so the live window equals the one the converter cuts from a bag at that tick (no train/serve
skew). The chunk is stamped with that observation time; its latency is measured from the observation
time to the moment the chunk is handed to the publisher (what tp_msgs/ActionChunk defines), so the
executor can skip the steps that are already in the past.

No chunk comes out when the replanning schedule (serve/replan.py) says none is due, when an input is missing,
stale (the newest complete tick lags the clock by more than `max_input_delay_s`: some stream stopped),
malformed, or when no new tick completed since the last chunk; the outcome names the input so the node can
warn about exactly that. Every tick, with or without a chunk, yields a `PolicyStatusData` (`status`): the
node publishes it as its liveness signal, the harness hands it to the bridge core the same way.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from tp_policy_node.data.observation import Observation
from tp_policy_node.data.resampler import NotReady
from tp_policy_node.serve.inputs import PolicyInputs
from tp_policy_node.serve.replan import ReplanSchedule
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.msgs.convert import ChunkData, MessageError, PolicyStatusData


def warmup_observation(spec: CellSpec, stamp_s: float = 0.0) -> Observation:
    """A well-formed observation of the spec's shapes (zeros), to run the policy once before the first tick."""
    w = spec.windows
    images = {
        c.name: np.zeros((w.obs_window, c.policy_height, c.policy_width, 3), dtype=np.uint8)
        for c in spec.policy_cameras
    }
    return Observation(
        stamp_s=stamp_s,
        state_history=np.zeros((w.horizon, spec.state_dim)),
        low_dim=np.zeros((w.obs_window, spec.low_dim_dim)),
        images=images,
    )


def default_sampler(policy: Any) -> str:
    """The sampler `act(sampler=None)` uses: the checkpoint's inference config, else the method's default."""
    return policy.config.inference.sampler or policy.model.method.default_sampler


class ChunkPolicy(Protocol):
    """What the tick needs from `tp_policy_node.policy` (the inference object)."""

    def act(self, obs: Observation, nfe: int | None = None, sampler: str | None = None,
            noise_scale: float | None = None) -> Any: ...

    def to_chunk(self, obs: Observation, out: Any, sequence: int) -> ChunkData: ...


@dataclass(frozen=True)
class TickSettings:
    nfe: int | None = 10
    sampler: str | None = None  # None: the method's default
    noise_scale: float | None = 1.0
    execute_steps: int = 0  # 0: the checkpoint's
    max_input_delay_s: float = 0.3


@dataclass(frozen=True)
class TickOutcome:
    chunk: ChunkData | None
    problem: str | None = None  # why there is no chunk; None with a chunk or when nothing new arrived
    key: str = ""  # what the problem is about (an input name, 'policy'): the warning-throttle key
    observation_s: float | None = None
    compute_s: float = 0.0  # time spent in the policy
    encode_s: float = 0.0  # of which: preprocessing + observation encoder (once per tick)
    nfe: int = 0  # integration steps the policy ran


NOT_DUE = "not due"  # TickOutcome.key of a tick at which the schedule starts no inference


class TickTrigger:
    """When the node ticks: as soon as the observation of a new grid tick is complete (every input has data at or
    after it), as the lockstep harness ticks right after each grid tick once its streams are in; and 1.5 periods
    after the last tick when none came, so a stalled input still gets its warning and the node's status still
    goes out (such a tick starts no inference on an observation already considered: PolicyTicker.tick). A timer
    of a fixed phase would take each observation up to a period late (measured over ROS: one tick late, which
    made the receding horizon replan every 5 ticks instead of the evaluated 7)."""

    def __init__(self, period_s: float):
        self.period_s = float(period_s)
        self.last_ready_s: float | None = None
        self.next_tick_s = -math.inf

    STALL_PERIODS = 1.5  # without a new observation for this many periods, a tick all the same

    def due(self, now_s: float, ready_s: float | None) -> bool:
        new = ready_s is not None and (self.last_ready_s is None or ready_s > self.last_ready_s + 1e-9)
        if not new and now_s < self.next_tick_s - 1e-9:
            return False
        if ready_s is not None:
            self.last_ready_s = ready_s if self.last_ready_s is None else max(self.last_ready_s, ready_s)
        self.next_tick_s = now_s + self.STALL_PERIODS * self.period_s
        return True


class PolicyTicker:
    """Builds observations from live inputs and runs the policy on them when the schedule says so (thread-safe
    with the inputs' lock). Without a schedule every tick with a new observation runs the policy."""

    def __init__(self, policy: ChunkPolicy, inputs: PolicyInputs, clock: Callable[[], float] = time.time,
                 schedule: ReplanSchedule | None = None):
        self.policy = policy
        self.inputs = inputs
        self.clock = clock
        self.schedule = schedule
        self.sequence = 0
        self.ticks = 0
        self.last_observation_s: float | None = None
        self.considered_s: float | None = None  # newest observation a tick found no chunk due on
        self.skipped_no_new = 0

    def delivered(self, chunk: ChunkData, delivered_s: float) -> None:
        """The chunk of the last tick reaches the bridge at `delivered_s` (published, or after the latency)."""
        if self.schedule is not None:
            self.schedule.delivered(chunk, delivered_s)

    def status(self, outcome: TickOutcome, now_s: float) -> PolicyStatusData:
        """What the node publishes after a tick (tp_msgs/PolicyStatus)."""
        if self.schedule is not None:
            st = self.schedule.state(now_s)
            replan, left, lead, delay, last = st.mode, st.time_left_s, st.lead_s, st.expected_delay_s, st.last_sequence
        else:
            replan, left, lead, delay, last = "tick", float("nan"), 0.0, float("nan"), self.sequence - 1
        return PolicyStatusData(now_s, self.ticks, outcome.chunk is not None, last, replan, left, lead, delay,
                                outcome.problem or "")

    def _stale_input(self, now_s: float) -> tuple[str, str, float]:
        newest = self.inputs.resampler.newest_stamps()
        name = min((n for n, t in newest.items() if t is not None), key=lambda n: newest[n])
        return name, self.inputs.resampler.inputs[name], now_s - newest[name]

    def tick(self, settings: TickSettings) -> TickOutcome:
        resampler = self.inputs.resampler
        now = self.clock()
        self.ticks += 1
        if self.schedule is not None and not self.schedule.due(now):
            # This observation was considered and no chunk was due: a later tick on it would start from a state
            # that is older than the harness's ever is (its ticks each have a new one). The next new one is used.
            with self.inputs.lock:
                ready = resampler.ready_time_s()
            if ready is not None:
                self.considered_s = ready if self.considered_s is None else max(self.considered_s, ready)
            return TickOutcome(None, None, key=NOT_DUE)
        with self.inputs.lock:
            ready = resampler.ready_time_s()
            if ready is None:
                missing = [n for n, t in resampler.newest_stamps().items() if t is None]
                topics = ", ".join(f"{n} ({resampler.inputs[n]})" for n in missing)
                return TickOutcome(None, f"no data yet from {topics}", key="missing " + ",".join(missing))
            if now - ready > settings.max_input_delay_s:
                name, topic, age = self._stale_input(now)
                return TickOutcome(
                    None,
                    f"stale input {name} ({topic}): newest message {age:.3f} s old, the newest complete "
                    f"observation is {now - ready:.3f} s old (limit {settings.max_input_delay_s:.3f} s)",
                    key=f"stale {name}",
                    observation_s=ready,
                )
            seen = max((t for t in (self.last_observation_s, self.considered_s) if t is not None), default=None)
            if seen is not None and ready <= seen:
                self.skipped_no_new += 1
                return TickOutcome(None, None, key="no new observation", observation_s=ready)
            try:
                obs = resampler.observation(ready)
            except (MessageError, ValueError) as exc:
                return TickOutcome(None, f"cannot build the observation at t={ready:.3f} s: {exc}", key="observation")
        if isinstance(obs, NotReady):
            return TickOutcome(None, str(obs), key=f"not ready {obs.input}", observation_s=ready)
        t0 = time.perf_counter()
        try:
            out = self.policy.act(obs, nfe=settings.nfe, sampler=settings.sampler, noise_scale=settings.noise_scale)
            chunk = self.policy.to_chunk(obs, out, self.sequence)
        except ValueError as exc:  # the policy refuses NaN / malformed observations with a ValueError
            return TickOutcome(None, f"policy refused the observation at t={obs.stamp_s:.3f} s: {exc}",
                               key="policy", observation_s=obs.stamp_s)
        except RuntimeError as exc:  # ... and refuses to return a non-finite chunk
            return TickOutcome(None, f"policy failed at t={obs.stamp_s:.3f} s: {exc}", key="policy",
                               observation_s=obs.stamp_s)
        compute = time.perf_counter() - t0
        changes = {"inference_latency_s": max(0.0, self.clock() - chunk.stamp_s)}
        if settings.execute_steps:
            changes["execute_steps"] = settings.execute_steps
        chunk = dataclasses.replace(chunk, **changes)
        self.sequence += 1
        self.last_observation_s = obs.stamp_s
        return TickOutcome(chunk, None, key="", observation_s=obs.stamp_s, compute_s=compute,
                           encode_s=float(getattr(out, "encode_s", 0.0)), nfe=int(getattr(out, "nfe", 0) or 0))

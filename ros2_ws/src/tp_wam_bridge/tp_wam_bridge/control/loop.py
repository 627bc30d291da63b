"""The control loop: read the backend, run the controller, write the command, once per period.

The same `cycle()` runs in both modes:
- lockstep (`run_lockstep`): back to back, as fast as the CPU allows, for the simulated cell (the backend's
  write advances simulated time by one period);
- stepped by the backend (`wait_for_state` given, e.g. the udp backend's toward a simulated cell on sim time):
  on its own thread, one cycle per new state, as soon as it arrives: the simulated arms wait for the answer to
  each state (lockstep) and the loop never runs ahead of them or skips one; no new state within
  STEP_WAIT_S (the cell paused or gone) runs no cycle;
- real time (`start` / `run_realtime`): on its own thread against absolute deadlines t0 + k * period on the
  monotonic clock, so errors never accumulate (no drift). Each wait sleeps until `spin_s` before the deadline
  and busy-waits the rest (the OS wakes a sleeper up to a few 100 us late). A cycle that overruns the next
  deadline is counted, and the deadlines it missed are skipped (no burst of catch-up cycles).
  Python's cyclic garbage collector is the loop's to run (`gc_control`): the objects that exist when the loop
  starts are frozen out of it, automatic collection is off while the loop runs, and the young generations are
  collected by the loop itself in the slack before a deadline (tens of microseconds each), never in the middle
  of a cycle; the whole heap every ten minutes or so. An automatic full collection of a process holding torch,
  ROS and the models takes milliseconds, at any moment.

The timing record keeps, per cycle: the lateness of its start after its deadline, its period error (start to
start minus the nominal period) and its compute time; `timing()` summarises them.
"""

from __future__ import annotations

import gc
import logging
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from tp_wam_bridge.cell_io import CellCommand, CellState, Controller
from tp_wam_bridge.control.diagnostics import RingRecord, Summary

log = logging.getLogger("tp_wam_bridge.loop")

TIMING_COLUMNS = ("deadline_s", "lateness_s", "period_error_s", "compute_s")


@dataclass(frozen=True)
class LoopTiming:
    """Timing of the recorded cycles [s]."""

    cycles: int
    overruns: int  # cycles whose compute ran past the next deadline
    missed_deadlines: int  # deadlines skipped because of overruns
    late_cycles: int  # cycles starting later than late_threshold_s after their deadline
    lateness: Summary
    period_error: Summary  # |start-to-start period - nominal|
    compute: Summary

    def describe(self) -> str:
        us = 1e6
        return (f"{self.cycles} cycles, {self.overruns} overruns ({self.missed_deadlines} deadlines skipped), "
                f"{self.late_cycles} late; period error p50 {self.period_error.p50 * us:.0f} us, "
                f"p99 {self.period_error.p99 * us:.0f} us, max {self.period_error.max * us:.0f} us; "
                f"lateness p99 {self.lateness.p99 * us:.0f} us, max {self.lateness.max * us:.0f} us; "
                f"compute p50 {self.compute.p50 * us:.0f} us, p99 {self.compute.p99 * us:.0f} us")


class ControlLoop:
    def __init__(
        self,
        backend,
        controller: Controller,
        period_s: float,
        *,
        spin_s: float = 0.0004,
        record_cycles: int = 60_000,
        late_threshold_s: float = 0.002,
        cpu: int | None = None,
        realtime_priority: int | None = None,
        gc_control: bool = True,
        on_cycle: Callable[[CellState, CellCommand], None] | None = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        phase_s: float = 0.0,
        wait_for_state: Callable[[float], bool] | None = None,
    ):
        self.backend = backend
        self.controller = controller
        self.period_s = float(period_s)
        self.spin_s = float(spin_s)
        self.late_threshold_s = float(late_threshold_s)
        self.cpu = cpu
        self.realtime_priority = realtime_priority
        self.gc_control = bool(gc_control)
        self.gc_collections = 0
        self.on_cycle = on_cycle
        self.wait_for_state = wait_for_state
        self._clock_ns = clock_ns
        # Deadlines lie this far after whole periods from the start: on a stepped clock (sim time, which moves in
        # whole periods) half a period keeps every deadline clear of the clock's own ticks.
        self.phase_ns = int(round(phase_s * 1e9))
        self.record = RingRecord(TIMING_COLUMNS, record_cycles)
        self.cycles = 0
        self.overruns = 0
        self.missed_deadlines = 0
        self.late_cycles = 0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @classmethod
    def from_config(cls, backend, controller, loop_config, period_s: float, **kwargs) -> ControlLoop:
        """Build from a control.config.LoopConfig."""
        return cls(backend, controller, period_s, spin_s=loop_config.spin_s, record_cycles=loop_config.record_cycles,
                   late_threshold_s=loop_config.late_threshold_s, cpu=loop_config.cpu,
                   realtime_priority=loop_config.realtime_priority, gc_control=loop_config.gc_control, **kwargs)

    # ------------------------------------------------------------------------------------------ one cycle
    def cycle(self) -> CellCommand:
        state = self.backend.read()
        command = self.controller.control(state)
        self.backend.write(command)
        if self.on_cycle is not None:
            self.on_cycle(state, command)
        return command

    # ------------------------------------------------------------------------------------------ lockstep
    def run_lockstep(self, cycles: int) -> None:
        """Run `cycles` cycles back to back (simulated time; lateness and period error are zero by definition)."""
        for _ in range(int(cycles)):
            t0 = time.perf_counter()
            self.cycle()
            self._count(0.0, 0.0, 0.0, time.perf_counter() - t0)

    # ------------------------------------------------------------------------------------------ real time
    def start(self) -> None:
        """Run the real-time loop on its own thread until stop()."""
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("the control loop is already running")
        self._stop.clear()
        self._thread = threading.Thread(target=self._thread_main, name="tp_bridge_500hz", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 1.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("the control loop thread did not stop within %.1f s", timeout_s)
            self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _thread_main(self) -> None:
        try:
            self.run_realtime()
        except BaseException as exc:  # the loop's owner decides what to do; the backend's watchdog holds the arm
            self.error = exc
            log.exception("control loop stopped by an error")

    def run_realtime(self, duration_s: float | None = None) -> None:
        """Run against absolute deadlines in this thread, until stop() or for duration_s."""
        self._prepare_thread()
        managed_gc = self.gc_control and gc.isenabled()
        if managed_gc:
            gc.collect()
            gc.freeze()
            gc.disable()
        try:
            if self.wait_for_state is not None:
                self._run_stepped(managed_gc)
            else:
                self._run_realtime(duration_s, managed_gc)
        finally:
            if managed_gc:
                gc.unfreeze()
                gc.enable()

    # Young-generation collections in the slack: at most one per GC_EVERY cycles, when this much time is left.
    GC_EVERY = 25
    GC_SLACK_NS = 1_000_000

    def _run_realtime(self, duration_s: float | None, managed_gc: bool) -> None:
        period_ns = int(round(self.period_s * 1e9))
        spin_ns = int(self.spin_s * 1e9)
        clock = self._clock_ns
        since_gc = 0
        t0 = clock() + period_ns + self.phase_ns
        deadline = t0
        end = None if duration_s is None else t0 + int(duration_s * 1e9)
        prev_start = None
        while not self._stop.is_set():
            if end is not None and deadline >= end:
                break
            since_gc += 1
            if managed_gc and since_gc >= self.GC_EVERY and deadline - clock() > self.GC_SLACK_NS + spin_ns:
                # Generation 0 each time, 1 every 20th (about a second), the rest of the heap every 12000th
                # (about 10 minutes; a long-running node must not keep its cyclic garbage forever).
                n = self.gc_collections
                gc.collect(2 if n % 12000 == 11999 else 1 if n % 20 == 19 else 0)
                self.gc_collections += 1
                since_gc = 0
            start = self._wait_until(deadline, spin_ns)
            self.cycle()
            done = clock()
            lateness = (start - deadline) * 1e-9
            period_err = 0.0 if prev_start is None else abs((start - prev_start) - period_ns) * 1e-9
            prev_start = start
            self._count((deadline - t0) * 1e-9, lateness, period_err, (done - start) * 1e-9)
            deadline += period_ns
            if done > deadline:
                # Overrun: skip the deadlines already passed instead of running a burst of late cycles.
                missed = int((done - deadline) // period_ns + 1)
                self.overruns += 1
                counted = missed if end is None else max(0, min(missed, -(-(end - deadline) // period_ns)))
                self.missed_deadlines += counted
                deadline += missed * period_ns

    STEP_WAIT_S = 0.05  # wall time a stepped loop waits for the next state before looking at stop() again

    def _run_stepped(self, managed_gc: bool) -> None:
        """One cycle per new state of the backend (lockstep with a simulated cell): no deadlines, no lateness."""
        since_gc = 0
        while not self._stop.is_set():
            if not self.wait_for_state(self.STEP_WAIT_S):
                continue
            t0 = time.perf_counter()
            self.cycle()
            self._count(0.0, 0.0, 0.0, time.perf_counter() - t0)
            since_gc += 1
            if managed_gc and since_gc >= self.GC_EVERY:  # the young generations between states
                n = self.gc_collections
                gc.collect(2 if n % 12000 == 11999 else 1 if n % 20 == 19 else 0)
                self.gc_collections += 1
                since_gc = 0

    def _wait_until(self, deadline_ns: int, spin_ns: int) -> int:
        clock = self._clock_ns
        while True:
            now = clock()
            remaining = deadline_ns - now
            if remaining <= 0:
                return now
            if remaining > spin_ns:
                time.sleep((remaining - spin_ns) * 1e-9)

    def _prepare_thread(self) -> None:
        # Other Python threads (ROS callbacks, the publisher) hold the GIL for up to the switch interval (5 ms by
        # default) before the loop's thread gets it back: that interval is a floor under the loop's jitter, so it
        # is cut to a twentieth of the period (100 us at 500 Hz).
        if sys.getswitchinterval() > self.period_s / 20:
            sys.setswitchinterval(self.period_s / 20)
        if self.cpu is not None and hasattr(os, "sched_setaffinity"):
            try:
                os.sched_setaffinity(0, {int(self.cpu)})
            except OSError as exc:
                log.warning("cannot pin the control loop to CPU %s: %s", self.cpu, exc)
        if self.realtime_priority is not None and hasattr(os, "sched_setscheduler"):
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(self.realtime_priority)))
            except (OSError, PermissionError) as exc:
                log.warning("cannot give the control loop SCHED_FIFO priority %s: %s (needs CAP_SYS_NICE / "
                            "rtprio in limits.conf)", self.realtime_priority, exc)

    # ------------------------------------------------------------------------------------------ record
    def _count(self, deadline_s: float, lateness_s: float, period_err_s: float, compute_s: float) -> None:
        self.cycles += 1
        if lateness_s > self.late_threshold_s:
            self.late_cycles += 1
        self.record.append(deadline_s, lateness_s, period_err_s, compute_s)

    def timing(self) -> LoopTiming:
        return LoopTiming(
            cycles=self.cycles,
            overruns=self.overruns,
            missed_deadlines=self.missed_deadlines,
            late_cycles=self.late_cycles,
            lateness=self.record.summary("lateness_s"),
            period_error=self.record.summary("period_error_s"),
            compute=self.record.summary("compute_s"),
        )

    def reset_timing(self) -> None:
        self.record.clear()
        self.cycles = self.overruns = self.missed_deadlines = self.late_cycles = 0


def real_time_report(wall_s: float, cycles: int, missed: int, rate_hz: float, exempt: bool = False) -> str | None:
    """A warning when a wall-clock loop ran fewer than 90 % of its cycles over `wall_s` (None when held, or
    `exempt`: a loop on sim time keeps its rate in simulated time by construction)."""
    if exempt or wall_s <= 0 or cycles + missed == 0:
        return None
    achieved = cycles / wall_s
    if achieved >= 0.9 * rate_hz:
        return None
    return (f"real time is not held: the {rate_hz:g} Hz loop ran {achieved:.0f} cycles/s over the last "
            f"{wall_s:.1f} s ({missed} deadlines missed); states and commands come late and the link monitors "
            "may hold the arm. On a busy machine run the simulated cell on sim time (use_sim_time:=true); on the "
            "cell give the bridge its own core (loop.cpu, loop.realtime_priority)")

"""The BarrettHand driver: a worker thread owns the serial client so the 500 Hz loop never waits on the line.

The loop calls `command_velocity` (stores the newest command, returns at once) and `state` (the newest
measured joint state, stamped when it was measured). The worker connects (open, HI, RealTime), then exchanges
RealTime blocks as fast as the line allows (~50 Hz at 9600 baud), each carrying the newest velocity command.
A failure (ERR, timeout, hang-up) is logged and counted, the state stops advancing (so consumers see it go
stale) and the worker reconnects with a growing back-off. Velocities: the spread command drives the spread
motor, the grasp command all three fingers (HandCommand semantics: positive grasp closes).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tp_wam_bridge.cell_io import HandState
from tp_wam_bridge.hand.bh8_client import BH8Client
from tp_wam_bridge.hand.bh8_protocol import BH8Disconnected, BH8Error, BH8Timeout, HandCalibration
from tp_wam_bridge.msgs.convert import HandCommandData

log = logging.getLogger("tp_wam_bridge.bh8")


@dataclass(frozen=True)
class HandDriverStatus:
    connected: bool
    exchanges: int
    errors: int
    reconnects: int
    last_error: str


class BH8HandDriver:
    def __init__(self, make_client: Callable[[], BH8Client], calibration: HandCalibration | None = None,
                 max_velocity_rad_s: float = 2.0, min_period_s: float = 0.0, initialize: bool = True,
                 backoff_s: tuple[float, float] = (0.2, 5.0), clock: Callable[[], float] = time.time):
        self.make_client = make_client
        self.calibration = calibration or HandCalibration()
        self.counts_per_rad = self.calibration.counts_per_rad()
        self.max_velocity_rad_s = float(max_velocity_rad_s)
        self.min_period_s = float(min_period_s)
        self.initialize = initialize
        self.backoff_s = backoff_s
        self.clock = clock
        self._lock = threading.Lock()
        self._command = np.zeros(2)  # spread, grasp [rad/s]
        self._state: HandState | None = None
        self._connected = False
        self._exchanges = 0
        self._errors = 0
        self._reconnects = 0
        self._last_error = ""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.client: BH8Client | None = None

    # ------------------------------------------------------------------------------------------ loop side
    def command_velocity(self, command: HandCommandData) -> None:
        """Non-blocking: the newest spread / grasp velocity replaces the previous one."""
        v = np.clip([command.spread_velocity_rad_s, command.grasp_velocity_rad_s], -self.max_velocity_rad_s,
                    self.max_velocity_rad_s)
        if not np.all(np.isfinite(v)):
            v = np.zeros(2)
        with self._lock:
            self._command = v

    def state(self) -> HandState | None:
        with self._lock:
            return self._state

    def status(self) -> HandDriverStatus:
        with self._lock:
            return HandDriverStatus(self._connected, self._exchanges, self._errors, self._reconnects,
                                    self._last_error)

    # ------------------------------------------------------------------------------------------ worker
    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="bh8_driver", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def _run(self) -> None:
        backoff = self.backoff_s[0]
        first = True
        while not self._stop.is_set():
            try:
                self._connect()
                if not first:
                    with self._lock:
                        self._reconnects += 1
                first = False
                backoff = self.backoff_s[0]
                self._exchange_loop()
            except (BH8Error, BH8Timeout, BH8Disconnected, OSError, ValueError) as exc:
                with self._lock:
                    self._errors += 1
                    self._last_error = f"{type(exc).__name__}: {exc}"
                    self._connected = False
                log.warning("BarrettHand: %s; retrying in %.1f s", exc, backoff)
            finally:
                self._disconnect()
            self._stop.wait(backoff)
            backoff = min(backoff * 2.0, self.backoff_s[1])

    def _connect(self) -> None:
        client = self.make_client()
        self.client = client
        client.open()
        if self.initialize:
            client.initialize()
        client.enter_realtime()
        with self._lock:
            self._connected = True
        log.info("BarrettHand connected on %s (RealTime velocity mode)", client.port)

    def _disconnect(self) -> None:
        if self.client is not None:
            # Stop the motors before letting go of the line (best effort: the line may be gone).
            try:
                if self.client.in_realtime:
                    self.client.exchange(np.zeros(4))
            except (BH8Error, BH8Timeout, BH8Disconnected, OSError):
                pass
            self.client.close()
            self.client = None

    def _exchange_loop(self) -> None:
        prev_q, prev_t = None, None
        while not self._stop.is_set():
            t_start = time.monotonic()
            with self._lock:
                spread, grasp = self._command
            vel_rad = np.array([grasp, grasp, grasp, spread])
            counts = self.client.exchange(vel_rad * self.counts_per_rad)
            stamp = self.clock()
            q_hw = counts / self.counts_per_rad  # F1, F2, F3, S
            q = np.array([q_hw[3], q_hw[0], q_hw[1], q_hw[2]])  # spread, f1, f2, f3 (cell spec order)
            dq = np.zeros(4) if prev_q is None else (q - prev_q) / max(stamp - prev_t, 1e-6)
            prev_q, prev_t = q, stamp
            with self._lock:
                self._state = HandState(stamp, q, dq)
                self._exchanges += 1
            rest = self.min_period_s - (time.monotonic() - t_start)
            if rest > 0:
                self._stop.wait(rest)

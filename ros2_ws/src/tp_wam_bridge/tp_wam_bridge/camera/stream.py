"""A camera capture running on its own thread, handing frames to a callback at the requested rate."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from tp_wam_bridge.camera.capture import CameraCapture, Frame
from tp_wam_bridge.camera.rate import RateGate


class CameraStream:
    """Runs `capture.poll` on a thread; `on_frame(frame, stamp_s)` gets frames at `rate_hz` (0 = all).

    Live sources are read as fast as they deliver (so the published frame is always the newest one and
    no latency piles up in the device buffer) and the gate picks which frames go out; recordings are
    read one frame per slot, so a video file plays at the requested rate. `stamp_fn` gives the stamp of
    a frame at the moment it was read (the node passes its ROS clock); `log_fn(message)` receives the
    capture's connection events.
    """

    def __init__(
        self,
        capture: CameraCapture,
        rate_hz: float,
        on_frame: Callable[[Frame, float], None],
        stamp_fn: Callable[[], float] = time.time,
        log_fn: Callable[[str], None] = print,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.capture = capture
        self.gate = RateGate(rate_hz)
        self.on_frame = on_frame
        self.stamp_fn = stamp_fn
        self.log_fn = log_fn
        self.clock = clock
        self.published = 0
        self.skipped = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._logged = 0

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("camera stream already started")
        self._thread = threading.Thread(target=self._run, name="camera-capture", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        self.capture.close()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _flush_events(self) -> None:
        stats = self.capture.stats
        fresh = min(stats.event_total - self._logged, len(stats.events))
        for _, message in stats.events[len(stats.events) - fresh :]:
            self.log_fn(message)
        self._logged = stats.event_total

    def step(self) -> Frame | None:
        """One iteration of the thread's loop (public so a test can drive it without a thread)."""
        now = self.clock()
        if self.capture.state == "waiting":
            self._stop.wait(max(0.0, min(self.capture.next_attempt_s - now, 0.5)))
            now = self.clock()
        if not self.capture.live:
            self._stop.wait(self.gate.wait_s(now))
            now = self.clock()
        frame = self.capture.poll(now)
        self._flush_events()
        if frame is None:
            return None
        stamp = self.stamp_fn()
        if self.gate.admit(self.clock()):
            self.published += 1
            self.on_frame(frame, stamp)
            return frame
        self.skipped += 1
        return None

    def _run(self) -> None:
        while not self._stop.is_set() and self.capture.state != "ended":
            try:
                self.step()
            except Exception as exc:  # a callback failure must not silently kill the camera
                self.log_fn(f"camera stream error: {type(exc).__name__}: {exc}")
                self._stop.wait(0.1)
        self._flush_events()

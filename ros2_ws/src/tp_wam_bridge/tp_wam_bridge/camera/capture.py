"""OpenCV capture with reconnect-and-backoff, one `poll(now_s)` at a time.

`CameraCapture` is a small state machine driven by explicit time, so its behaviour is tested with a
simulated clock; `CameraStream` (stream.py) runs it on a thread for the node.

    connecting --open ok--> streaming --read fails (live source)--> waiting --backoff elapsed--> connecting
        |                      |--end of a recording, loop--> streaming (reopened at the start)
        +--open fails--> waiting   +--end of a recording, no loop--> ended

Frames are handed out as RGB uint8 at the configured output size.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np

from tp_wam_bridge.camera.source import CameraSource, CameraSourceError, backend_available, parse_source

State = Literal["connecting", "streaming", "waiting", "ended"]


@dataclass(frozen=True)
class CaptureConfig:
    source: str
    width: int = 0  # output size [px]; 0 = the source's own size (also requested from devices)
    height: int = 0
    fps: float = 0.0  # requested from devices (0 = leave the device's default)
    fourcc: str = ""  # e.g. 'MJPG' for USB cameras that need it to reach full rate at full size
    buffer_size: int = 1  # device buffer [frames]: 1 keeps latency low
    loop: bool = True  # recordings: start over at the end
    open_timeout_s: float = 5.0
    read_timeout_s: float = 2.0
    rtsp_transport: Literal["tcp", "udp"] = "tcp"
    backoff_initial_s: float = 0.5
    backoff_max_s: float = 10.0
    backoff_factor: float = 2.0


@dataclass(frozen=True)
class Frame:
    rgb: np.ndarray  # (H, W, 3) uint8
    index: int  # frames delivered since start (across reconnects)
    source_index: int  # frame number within the current connection


@dataclass
class CaptureStats:
    frames: int = 0
    opens: int = 0
    failed_opens: int = 0
    drops: int = 0
    loops: int = 0
    events: list[tuple[float, str]] = field(default_factory=list)  # (time, message), the newest ones last
    event_total: int = 0  # events ever emitted (the list keeps only the newest)


class Backoff:
    """Exponential reconnect delay: initial, initial * factor, ... capped at max; reset on success."""

    def __init__(self, initial_s: float, max_s: float, factor: float):
        if not (initial_s > 0 and max_s >= initial_s and factor >= 1):
            raise ValueError(
                f"backoff needs initial_s > 0, max_s >= initial_s and factor >= 1 "
                f"(got {initial_s}, {max_s}, {factor})"
            )
        self.initial_s, self.max_s, self.factor = initial_s, max_s, factor
        self.attempt = 0

    def next_delay_s(self) -> float:
        delay = min(self.max_s, self.initial_s * self.factor**self.attempt)
        self.attempt += 1
        return delay

    def reset(self) -> None:
        self.attempt = 0


Opener = Callable[[CameraSource, CaptureConfig], Any]


def open_video_capture(source: CameraSource, config: CaptureConfig) -> Any:
    """Open `source` with OpenCV; returns an opened cv2.VideoCapture or raises CameraSourceError."""
    if not backend_available(source.api):
        raise CameraSourceError(
            f"this OpenCV build has no {source.api_name} backend, needed for {source.describe()} "
            "(see cv2.getBuildInformation(); Ubuntu's python3-opencv has GStreamer, the PyPI wheels do not)"
        )
    params: list[int] = []
    if source.kind in ("url", "file", "gstreamer"):
        params = [
            cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(config.open_timeout_s * 1000),
            cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(config.read_timeout_s * 1000),
        ]  # fmt: skip
    if source.kind == "url" and str(source.target).lower().startswith("rtsp"):
        # OpenCV's FFmpeg backend reads its options from the environment when it opens a stream.
        os.environ["OPENCV_FFMPEG_CAPTURE_OPTIONS"] = f"rtsp_transport;{config.rtsp_transport}"
    cap = cv2.VideoCapture(source.target, source.api, params) if params else cv2.VideoCapture(source.target, source.api)
    if not cap.isOpened():
        cap.release()
        raise CameraSourceError(f"cannot open {source.describe()}")
    if source.kind in ("index", "device"):
        if config.fourcc:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*config.fourcc[:4].ljust(4)))
        if config.width > 0 and config.height > 0:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, config.width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, config.height)
        if config.fps > 0:
            cap.set(cv2.CAP_PROP_FPS, config.fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, config.buffer_size)
    return cap


def to_rgb(frame: np.ndarray, width: int, height: int) -> np.ndarray:
    """An OpenCV frame (BGR, BGRA or grey) -> RGB uint8 at width x height (0 keeps the size)."""
    if frame.dtype != np.uint8:
        # 16-bit sources (some machine-vision cameras): keep the 8 most significant bits.
        frame = (frame >> 8).astype(np.uint8) if frame.dtype == np.uint16 else frame.astype(np.uint8)
    if frame.ndim == 2 or frame.shape[2] == 1:
        rgb = cv2.cvtColor(frame.reshape(frame.shape[0], frame.shape[1]), cv2.COLOR_GRAY2RGB)
    elif frame.shape[2] == 4:
        rgb = cv2.cvtColor(frame, cv2.COLOR_BGRA2RGB)
    else:
        rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
    if width > 0 and height > 0 and (rgb.shape[1], rgb.shape[0]) != (width, height):
        shrink = rgb.shape[1] > width
        rgb = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return rgb


class CameraCapture:
    """One camera source, opened, read, re-opened after drops with exponential backoff."""

    def __init__(self, config: CaptureConfig, opener: Opener = open_video_capture, max_events: int = 100):
        self.config = config
        self.source = parse_source(config.source)
        self.opener = opener
        self.backoff = Backoff(config.backoff_initial_s, config.backoff_max_s, config.backoff_factor)
        self.state: State = "connecting"
        self.next_attempt_s = float("-inf")
        self.stats = CaptureStats()
        self._cap: Any = None
        self._source_index = 0
        self._max_events = max_events

    @property
    def live(self) -> bool:
        return self.source.live

    def _event(self, now_s: float, message: str) -> None:
        self.stats.events.append((now_s, message))
        self.stats.event_total += 1
        del self.stats.events[: -self._max_events]

    def _close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def _wait(self, now_s: float, why: str) -> None:
        delay = self.backoff.next_delay_s()
        self.state = "waiting"
        self.next_attempt_s = now_s + delay
        self._event(now_s, f"{why}; retrying in {delay:.2f} s")

    def poll(self, now_s: float) -> Frame | None:
        """Advance the state machine at time `now_s`; a frame when one was read (may block on live sources)."""
        if self.state == "ended":
            return None
        if self.state == "waiting":
            if now_s < self.next_attempt_s:
                return None
            self.state = "connecting"
        if self.state == "connecting":
            try:
                self._cap = self.opener(self.source, self.config)
            except CameraSourceError as exc:
                self.stats.failed_opens += 1
                self._wait(now_s, str(exc))
                return None
            self.stats.opens += 1
            self._source_index = 0
            self.state = "streaming"
            self._event(now_s, f"opened {self.source.describe()}")
        ok, frame = self._cap.read()
        if ok and frame is not None and frame.size:
            self.backoff.reset()
            rgb = to_rgb(frame, self.config.width, self.config.height)
            out = Frame(rgb=rgb, index=self.stats.frames, source_index=self._source_index)
            self.stats.frames += 1
            self._source_index += 1
            return out
        self._close()
        if self.live:
            self.stats.drops += 1
            self._wait(now_s, f"lost {self.source.describe()} after {self._source_index} frames")
        elif self.config.loop and self._source_index > 0:
            self.stats.loops += 1
            self.state = "connecting"
            self._event(now_s, f"end of {self.source.describe()}: looping")
            return self.poll(now_s)  # reopen at the start now, so a loop costs no frame slot
        elif self._source_index == 0:
            self._wait(now_s, f"{self.source.describe()} opened but delivered no frame")
        else:
            self.state = "ended"
            self._event(now_s, f"end of {self.source.describe()} after {self._source_index} frames")
        return None

    def close(self) -> None:
        self._close()
        self.state = "ended"

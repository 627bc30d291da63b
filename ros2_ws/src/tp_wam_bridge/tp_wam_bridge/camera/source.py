"""What a camera `source` string names, and how OpenCV opens it.

Accepted forms (the camera node's `source` parameter):
  "0", "2"                       a device index (V4L2 on Linux)
  "/dev/video0", "/dev/v4l/by-id/..."  a device path (V4L2)
  "gst: v4l2src ! ... ! appsink" or anything containing " ! "   a GStreamer pipeline
  "rtsp://...", "http://...", "udp://...", "file:/path/x.mp4"   a URL (FFmpeg)
  "/path/to/video.mp4"           a video file (FFmpeg)

Live sources (devices, pipelines, network URLs) deliver frames at their own pace and a failed read is a
drop to recover from; recorded sources (files, file: URLs) are read at the requested rate and end.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2

SourceKind = Literal["index", "device", "gstreamer", "url", "file"]
_URL = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")
_APPSINK = "videoconvert ! video/x-raw,format=BGR ! appsink drop=true max-buffers=1 sync=false"


class CameraSourceError(ValueError):
    """A camera source string that cannot be used (with what is wrong and what would work)."""


@dataclass(frozen=True)
class CameraSource:
    kind: SourceKind
    target: str | int  # what cv2.VideoCapture is opened with
    api: int  # cv2.CAP_* backend

    @property
    def live(self) -> bool:
        """Frames come at the source's pace and a read failure is a drop (not the end of a recording)."""
        if self.kind == "file":
            return False
        return not (self.kind == "url" and str(self.target).lower().startswith("file:"))

    @property
    def api_name(self) -> str:
        return {cv2.CAP_V4L2: "V4L2", cv2.CAP_GSTREAMER: "GStreamer", cv2.CAP_FFMPEG: "FFmpeg"}.get(
            self.api, str(self.api)
        )

    def describe(self) -> str:
        return f"{self.kind} {self.target!r} via {self.api_name}"


def parse_source(source: str | int) -> CameraSource:
    """Classify a source string (see the module docstring)."""
    if isinstance(source, int) and not isinstance(source, bool):
        return _index(source)
    text = str(source).strip()
    if not text:
        raise CameraSourceError("camera source is empty: give a device index, /dev/videoN, a pipeline, a URL or a file")
    if re.fullmatch(r"\d+", text):
        return _index(int(text))
    if text.lower().startswith("gst:"):
        return _pipeline(text[4:].strip())
    if " ! " in text:
        return _pipeline(text)
    if text.startswith("/dev/"):
        return CameraSource("device", text, cv2.CAP_V4L2)
    if _URL.match(text) and not Path(text).exists():
        return CameraSource("url", text, cv2.CAP_FFMPEG)
    return CameraSource("file", str(Path(text).expanduser()), cv2.CAP_FFMPEG)


def _index(i: int) -> CameraSource:
    if i < 0:
        raise CameraSourceError(f"camera device index must be >= 0, got {i}")
    return CameraSource("index", i, cv2.CAP_V4L2)


def _pipeline(text: str) -> CameraSource:
    if not text:
        raise CameraSourceError("GStreamer pipeline is empty")
    if "appsink" not in text:
        # OpenCV reads a pipeline through its appsink: add one that hands over BGR frames, newest only.
        text = f"{text} ! {_APPSINK}"
    return CameraSource("gstreamer", text, cv2.CAP_GSTREAMER)


def backend_available(api: int) -> bool:
    """Whether this OpenCV build can open captures through backend `api`."""
    try:
        return bool(cv2.videoio_registry.hasBackend(api))
    except AttributeError:  # very old OpenCV: try and see
        return True

"""Camera capture core: real video files written here, a real MJPEG-over-HTTP camera on 127.0.0.1."""

from __future__ import annotations

import socket
import threading
import time

import cv2
import numpy as np
import pytest

from tp_wam_bridge.camera.capture import Backoff, CameraCapture, CaptureConfig, to_rgb
from tp_wam_bridge.camera.rate import RateGate
from tp_wam_bridge.camera.source import CameraSourceError, backend_available, parse_source
from tp_wam_bridge.camera.stream import CameraStream

# BGR colours written into the test video, one per frame (cycled); OpenCV writes BGR.
COLOURS_BGR = [(0, 0, 255), (0, 255, 0), (255, 0, 0), (255, 255, 255), (0, 0, 0)]


def write_video(path, n_frames: int, size=(64, 48), fps: float = 30.0):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert writer.isOpened(), "OpenCV cannot write MJPG/AVI here"
    for i in range(n_frames):
        writer.write(np.full((size[1], size[0], 3), COLOURS_BGR[i % len(COLOURS_BGR)], np.uint8))
    writer.release()
    return path


def expected_rgb(i: int) -> np.ndarray:
    b, g, r = COLOURS_BGR[i % len(COLOURS_BGR)]
    return np.array([r, g, b], float)


# ------------------------------------------------------------------------------------------ sources
@pytest.mark.parametrize(
    "text, kind, live",
    [
        ("0", "index", True),
        ("3", "index", True),
        ("/dev/video2", "device", True),
        ("rtsp://10.0.0.5:8554/front", "url", True),
        ("http://127.0.0.1:8080/stream.mjpg", "url", True),
        ("file:/tmp/x.avi", "url", False),
        ("/data/demo.mp4", "file", False),
        ("v4l2src device=/dev/video0 ! videoconvert ! appsink", "gstreamer", True),
        ("gst: videotestsrc", "gstreamer", True),
    ],
)
def test_source_kinds(text, kind, live):
    src = parse_source(text)
    assert (src.kind, src.live) == (kind, live)


def test_pipeline_without_appsink_gets_one_and_bad_sources_are_named():
    src = parse_source("gst: videotestsrc pattern=ball")
    assert src.target.startswith("videotestsrc pattern=ball ! ") and src.target.endswith("sync=false")
    assert "appsink" in src.target
    with pytest.raises(CameraSourceError, match="empty"):
        parse_source("  ")
    with pytest.raises(CameraSourceError, match=">= 0"):
        parse_source(-1)


# ------------------------------------------------------------------------------------------ files
def test_video_file_frames_colours_and_resize(tmp_path):
    path = write_video(tmp_path / "demo.avi", 7)
    cap = CameraCapture(CaptureConfig(source=str(path), width=32, height=24, loop=False))
    frames = []
    for step in range(20):
        f = cap.poll(step * 0.01)
        if f is not None:
            frames.append(f)
        if cap.state == "ended":
            break
    assert cap.state == "ended" and len(frames) == 7
    assert [f.index for f in frames] == list(range(7))
    for i, f in enumerate(frames):
        assert f.rgb.shape == (24, 32, 3) and f.rgb.dtype == np.uint8
        # RGB order, not OpenCV's BGR (JPEG is lossy: compare means)
        assert np.abs(f.rgb.reshape(-1, 3).mean(axis=0) - expected_rgb(i)).max() < 12, i
    assert cap.stats.opens == 1 and cap.stats.drops == 0


def test_video_file_loops(tmp_path):
    path = write_video(tmp_path / "loop.avi", 3)
    cap = CameraCapture(CaptureConfig(source=str(path), loop=True))
    got = [f for f in (cap.poll(t * 0.01) for t in range(12)) if f is not None]
    assert cap.state == "streaming" and cap.stats.loops >= 2
    assert [f.source_index for f in got[:6]] == [0, 1, 2, 0, 1, 2]
    assert got[3].index == 3  # the overall count keeps going across loops
    assert np.abs(got[3].rgb.reshape(-1, 3).mean(axis=0) - expected_rgb(0)).max() < 12


def test_missing_file_backs_off_then_connects(tmp_path):
    path = tmp_path / "late.avi"
    cfg = CaptureConfig(source=str(path), backoff_initial_s=0.5, backoff_max_s=2.0, backoff_factor=2.0)
    cap = CameraCapture(cfg)
    attempts = []
    for k in range(120):  # 6 s in 50 ms steps
        t = k / 20
        before = cap.stats.failed_opens
        cap.poll(t)
        if cap.stats.failed_opens > before:
            attempts.append(t)
    # 0, +0.5, +1.0, +2.0 (capped), +2.0
    assert attempts == [0.0, 0.5, 1.5, 3.5, 5.5]
    assert cap.state == "waiting" and "cannot open file" in cap.stats.events[-1][1]
    write_video(path, 2)
    t = cap.next_attempt_s
    frame = cap.poll(t)
    assert frame is not None and cap.stats.opens == 1 and cap.backoff.attempt == 0


def test_backoff_validation():
    with pytest.raises(ValueError, match="backoff"):
        Backoff(0.0, 1.0, 2.0)
    b = Backoff(0.1, 0.3, 3.0)
    assert [b.next_delay_s() for _ in range(4)] == pytest.approx([0.1, 0.3, 0.3, 0.3])


def test_to_rgb_handles_grey_and_bgra():
    grey = np.full((4, 6), 77, np.uint8)
    assert to_rgb(grey, 0, 0).shape == (4, 6, 3) and (to_rgb(grey, 0, 0) == 77).all()
    bgra = np.zeros((4, 6, 4), np.uint8)
    bgra[..., 0] = 200  # blue
    assert tuple(to_rgb(bgra, 3, 2)[0, 0]) == (0, 0, 200)


# ------------------------------------------------------------------------------------------ live drop
class MjpegServer:
    """A network camera on 127.0.0.1: MJPEG over HTTP that hangs up after `frames_per_connection`."""

    def __init__(self, frames_per_connection: int, connections: int):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(4)
        self.url = f"http://127.0.0.1:{self.sock.getsockname()[1]}/stream.mjpg"
        self.frames = frames_per_connection
        self.connections = connections
        self.served = 0
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        for c in range(self.connections):
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            with conn, conn.makefile("rwb") as f:
                while f.readline() not in (b"", b"\r\n", b"\n"):
                    pass
                f.write(b"HTTP/1.0 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary=frame\r\n\r\n")
                for i in range(self.frames):
                    ok, buf = cv2.imencode(".jpg", np.full((48, 64, 3), COLOURS_BGR[(c + i) % 5], np.uint8))
                    data = buf.tobytes()
                    try:
                        f.write(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n" % len(data))
                        f.write(data + b"\r\n")
                        f.flush()
                    except OSError:
                        break
                    self.served += 1
                    time.sleep(0.005)
        self.sock.close()


def test_network_camera_drop_reconnects_with_backoff():
    server = MjpegServer(frames_per_connection=5, connections=2)
    cfg = CaptureConfig(source=server.url, backoff_initial_s=0.05, backoff_max_s=0.2, read_timeout_s=1.0)
    cap = CameraCapture(cfg)
    assert cap.live
    frames, t0 = [], time.monotonic()
    while len(frames) < 10 and time.monotonic() - t0 < 10.0:
        f = cap.poll(time.monotonic())
        if f is not None:
            frames.append(f)
        elif cap.state == "waiting":
            time.sleep(0.01)
    assert len(frames) == 10, cap.stats.events
    assert cap.stats.opens == 2 and cap.stats.drops == 1
    assert [f.source_index for f in frames] == [0, 1, 2, 3, 4, 0, 1, 2, 3, 4]
    assert any("lost url" in m and "retrying in 0.05 s" in m for _, m in cap.stats.events)
    cap.close()


def test_gstreamer_pipeline_opens_or_says_why():
    cap = CameraCapture(CaptureConfig(source="gst: videotestsrc num-buffers=3"))
    frame = cap.poll(0.0)
    if backend_available(cv2.CAP_GSTREAMER):
        assert frame is not None and frame.rgb.ndim == 3
    else:
        assert frame is None and cap.state == "waiting"
        assert "no GStreamer backend" in cap.stats.events[-1][1]


# ------------------------------------------------------------------------------------------ rate
def test_rate_gate_keeps_all_frames_of_a_jittery_30fps_camera_at_30hz():
    rng = np.random.default_rng(0)
    gate = RateGate(30.0)
    arrivals = np.arange(300) / 30.0 + rng.uniform(-0.002, 0.002, 300)
    assert sum(gate.admit(t) for t in arrivals) == 300


@pytest.mark.parametrize("rate, expected", [(10.0, 100), (12.0, 120), (15.0, 150)])
def test_rate_gate_long_run_rate_from_30fps(rate, expected):
    gate = RateGate(rate)
    n = sum(gate.admit(t) for t in np.arange(300) / 30.0)  # 10 s of a 30 FPS camera
    assert abs(n - expected) <= 1


def test_rate_gate_does_not_burst_after_a_stall():
    gate = RateGate(10.0)
    assert gate.admit(0.0)
    assert not gate.admit(0.05)
    assert gate.admit(5.0)  # after a 5 s stall: one frame, then the schedule restarts
    assert not gate.admit(5.01) and not gate.admit(5.05)
    assert gate.admit(5.1)


def test_stream_plays_a_file_at_the_requested_rate(tmp_path):
    path = write_video(tmp_path / "rate.avi", 12)
    stamps = []
    stream = CameraStream(
        CameraCapture(CaptureConfig(source=str(path), loop=False)),
        rate_hz=50.0,
        on_frame=lambda frame, stamp: stamps.append((frame.index, stamp)),
        log_fn=lambda m: None,
    )
    stream.start()
    t0 = time.monotonic()
    while stream.running and time.monotonic() - t0 < 5.0:
        time.sleep(0.01)
    stream.stop()
    assert [i for i, _ in stamps] == list(range(12))
    mean_interval = (stamps[-1][1] - stamps[0][1]) / 11
    assert 0.015 < mean_interval < 0.045  # 20 ms requested; loose: the CI machine is shared

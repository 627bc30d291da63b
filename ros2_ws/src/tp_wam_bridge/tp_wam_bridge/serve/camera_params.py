"""The camera node's parameters and what they resolve to against the cell spec.

With `camera_name` set, topic, native size, rate and intrinsics come from that camera of the cell spec
(`spec`), so `ros2 run tp_wam_bridge camera --ros-args -p camera_name:=front -p source:=/dev/video0` is
enough on the cell; every one of them can still be given explicitly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from tp_wam_bridge.camera.capture import CaptureConfig
from tp_wam_bridge.camera.info import CameraInfoData, info_from_intrinsics, load_calibration
from tp_wam_bridge.camera.source import CameraSourceError, parse_source
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.serve.params import param


@dataclass(frozen=True)
class CameraNodeParams:
    source: str = param("0", "device index, /dev/videoN, GStreamer pipeline ('gst: ...'), URL or video file")
    camera_name: str = param("", "camera of the cell spec whose topic/size/rate/intrinsics are the defaults")
    spec: str = param("cell_real", "cell spec: built-in name (cell_real, cell_sim) or YAML path")
    topic: str = param("", "raw image topic ('' = the spec camera's topic, else 'image_raw')")
    frame_id: str = param("", "header.frame_id ('' = <camera_name>_optical_frame)")
    rate_hz: float = param(0.0, "publish rate [Hz] (0 = the spec camera's fps, else every frame)", min=0.0, max=1000.0)
    width: int = param(0, "published width [px] (0 = spec size, else the source's)", min=0, max=16384)
    height: int = param(0, "published height [px] (0 = spec size, else the source's)", min=0, max=16384)
    encoding: Literal["rgb8", "bgr8", "mono8"] = param("rgb8", "sensor_msgs/Image encoding")
    publish_raw: bool = param(True, "publish sensor_msgs/Image")
    publish_compressed: bool = param(False, "also publish sensor_msgs/CompressedImage on <topic>/compressed")
    jpeg_quality: int = param(90, "JPEG quality of the compressed stream", min=1, max=100)
    camera_info_file: str = param("", "camera_calibration YAML ('' = the spec's nominal intrinsics)")
    loop: bool = param(True, "video files: start over at the end")
    fourcc: str = param("", "device pixel format to request, e.g. MJPG ('' = device default)")
    buffer_size: int = param(1, "device frame buffer (1 = lowest latency)", min=1, max=64)
    rtsp_transport: Literal["tcp", "udp"] = param("tcp", "RTSP transport")
    open_timeout_s: float = param(5.0, "timeout opening a stream [s]", min=0.1, max=120.0)
    read_timeout_s: float = param(2.0, "timeout reading a frame from a stream [s]", min=0.1, max=120.0)
    reconnect_initial_s: float = param(0.5, "first reconnect delay after a drop [s]", min=0.01, max=60.0)
    reconnect_max_s: float = param(10.0, "longest reconnect delay [s]", min=0.01, max=600.0)
    reconnect_factor: float = param(2.0, "reconnect delay growth per failed attempt", min=1.0, max=10.0)

    def validate(self) -> None:
        try:
            parse_source(self.source)
        except CameraSourceError as exc:
            raise ConfigError("source", str(exc)) from None
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ConfigError("reconnect_max_s", f"must be >= reconnect_initial_s ({self.reconnect_initial_s})")
        if (self.width == 0) != (self.height == 0):
            raise ConfigError("width", "give both width and height, or neither")
        if not (self.publish_raw or self.publish_compressed):
            raise ConfigError("publish_raw", "publish_raw and publish_compressed are both false: nothing to publish")


@dataclass(frozen=True)
class CameraPlan:
    """Everything the camera node does, resolved."""

    raw_topic: str
    compressed_topic: str
    info_topic: str
    frame_id: str
    rate_hz: float
    capture: CaptureConfig
    info: CameraInfoData | None  # None: uncalibrated, and the size is only known from the first frame
    publish_raw: bool
    publish_compressed: bool
    encoding: str
    jpeg_quality: int


def image_topic_base(topic: str) -> str:
    """'/cameras/front/image_raw/compressed' -> '/cameras/front/image_raw'."""
    return topic[: -len("/compressed")] if topic.endswith("/compressed") else topic


def info_topic_for(raw_topic: str) -> str:
    """image_transport convention: the CameraInfo sits beside the image, '<namespace>/camera_info'."""
    ns, _, _ = raw_topic.rpartition("/")
    return f"{ns}/camera_info" if ns else "camera_info"


def plan_camera(params: CameraNodeParams, spec: CellSpec | None) -> CameraPlan:
    cam = None
    if params.camera_name:
        if spec is None:
            raise ConfigError("spec", f"camera_name {params.camera_name!r} needs a cell spec")
        try:
            cam = spec.camera(params.camera_name)
        except KeyError as exc:
            raise ConfigError("camera_name", str(exc.args[0])) from None
    raw = image_topic_base(params.topic or (cam.topic if cam else "image_raw"))
    width = params.width or (cam.width if cam else 0)
    height = params.height or (cam.height if cam else 0)
    rate = params.rate_hz or (cam.fps if cam else 0.0)
    if params.camera_info_file:
        info: CameraInfoData | None = load_calibration(params.camera_info_file)
    elif cam is not None:
        info = info_from_intrinsics(cam.intrinsics, cam.width, cam.height, cam.name)
    else:
        info = None
    if info is not None and width and height:
        info = info.scaled_to(width, height)
    capture = CaptureConfig(
        source=params.source,
        width=width,
        height=height,
        fps=rate,
        fourcc=params.fourcc,
        buffer_size=params.buffer_size,
        loop=params.loop,
        open_timeout_s=params.open_timeout_s,
        read_timeout_s=params.read_timeout_s,
        rtsp_transport=params.rtsp_transport,
        backoff_initial_s=params.reconnect_initial_s,
        backoff_max_s=params.reconnect_max_s,
        backoff_factor=params.reconnect_factor,
    )
    name = params.camera_name or "camera"
    return CameraPlan(
        raw_topic=raw,
        compressed_topic=raw + "/compressed",
        info_topic=info_topic_for(raw),
        frame_id=params.frame_id or f"{name}_optical_frame",
        rate_hz=rate,
        capture=capture,
        info=info,
        publish_raw=params.publish_raw,
        # a spec camera recorded compressed is what the converter and the policy expect on its topic
        publish_compressed=params.publish_compressed or (cam is not None and cam.transport == "compressed"),
        encoding=params.encoding,
        jpeg_quality=params.jpeg_quality,
    )

"""sensor_msgs/CameraInfo for a camera: from the cell spec's intrinsics or a calibration file.

Calibration files are the YAML that ROS's camera_calibration writes (camera_calibration_parsers format:
image_width, image_height, camera_name, camera_matrix, distortion_model, distortion_coefficients,
rectification_matrix, projection_matrix, each matrix as {rows, cols, data}). Intrinsics are scaled when
the published image size differs from the calibrated size.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from tp_wam_bridge.cell_spec import Intrinsics
from tp_wam_bridge.config_io import ConfigError, read_mapping
from tp_wam_bridge.msgs.convert import MessageFactory, make_header


@dataclass(frozen=True)
class CameraInfoData:
    width: int
    height: int
    k: tuple[float, ...]  # 3x3 row-major
    d: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    r: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    p: tuple[float, ...] = ()  # 3x4 row-major; empty = [K | 0]
    distortion_model: str = "plumb_bob"
    camera_name: str = ""

    def __post_init__(self) -> None:
        if len(self.k) != 9 or len(self.r) != 9 or len(self.p) not in (0, 12):
            raise ValueError(
                f"CameraInfo needs 9 K, 9 R and 12 P values, got {len(self.k)}, {len(self.r)}, {len(self.p)}"
            )
        if not self.p:
            k = self.k
            object.__setattr__(self, "p", (k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0))

    def scaled_to(self, width: int, height: int) -> "CameraInfoData":
        """The same camera at another image size (intrinsics scale with the pixel grid)."""
        if (width, height) == (self.width, self.height):
            return self
        sx, sy = width / self.width, height / self.height
        k, p = list(self.k), list(self.p)
        for row, s in ((0, sx), (1, sy)):
            for col in range(3):
                k[row * 3 + col] *= s
            for col in range(4):
                p[row * 4 + col] *= s
        return replace(self, width=width, height=height, k=tuple(k), p=tuple(p))


def info_from_intrinsics(intrinsics: Intrinsics, width: int, height: int, name: str = "") -> CameraInfoData:
    """A distortion-free pinhole camera (the cell spec's nominal intrinsics)."""
    i = intrinsics
    return CameraInfoData(width, height, (i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0), camera_name=name)


def uncalibrated_info(width: int, height: int, name: str = "") -> CameraInfoData:
    """What ROS publishes for a camera without calibration: K (and P) all zero."""
    return CameraInfoData(width, height, (0.0,) * 9, d=(), distortion_model="", camera_name=name)


def load_calibration(path: str | Path) -> CameraInfoData:
    """Read a camera_calibration YAML file; every missing or malformed entry is a ConfigError naming it."""
    data = read_mapping(path)
    source = str(path)

    def matrix(key: str, size: int | None, required: bool = True) -> tuple[float, ...] | None:
        if key not in data:
            if required:
                raise ConfigError(key, "missing in calibration file", source)
            return None
        entry = data[key]
        values = entry.get("data") if isinstance(entry, dict) else entry
        try:
            arr = tuple(float(v) for v in values)
        except (TypeError, ValueError):
            expected = "expected a list of numbers (or {rows, cols, data})"
            raise ConfigError(key, f"{expected}, got {entry!r}", source) from None
        if size is not None and len(arr) != size:
            raise ConfigError(key, f"expected {size} values, got {len(arr)}", source)
        return arr

    for key in ("image_width", "image_height"):
        if not isinstance(data.get(key), int) or data[key] <= 0:
            raise ConfigError(key, f"expected a positive integer, got {data.get(key)!r}", source)
    return CameraInfoData(
        width=data["image_width"],
        height=data["image_height"],
        k=matrix("camera_matrix", 9),
        d=matrix("distortion_coefficients", None, required=False) or (0.0,) * 5,
        r=matrix("rectification_matrix", 9, required=False) or CameraInfoData.r,
        p=matrix("projection_matrix", 12, required=False) or (),
        distortion_model=str(data.get("distortion_model", "plumb_bob")),
        camera_name=str(data.get("camera_name", "")),
    )


def camera_info_to_msg(factory: MessageFactory, info: CameraInfoData, stamp_s: float, frame_id: str = "") -> Any:
    """sensor_msgs/CameraInfo (fixed-size K/R/P as float64 numpy arrays: what rclpy and rosbags both take)."""
    roi = factory.make(
        "sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return factory.make(
        "sensor_msgs/msg/CameraInfo",
        header=make_header(factory, stamp_s, frame_id),
        height=int(info.height),
        width=int(info.width),
        distortion_model=info.distortion_model,
        d=factory.float64_array(np.asarray(info.d, dtype=np.float64)),
        k=np.asarray(info.k, dtype=np.float64),
        r=np.asarray(info.r, dtype=np.float64),
        p=np.asarray(info.p, dtype=np.float64),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )

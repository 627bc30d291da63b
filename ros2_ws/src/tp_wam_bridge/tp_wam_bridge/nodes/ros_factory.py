"""MessageFactory for rclpy's generated message classes (the live nodes' side of msgs.convert).

rosidl_generator_py (Jazzy) stores unbounded sequences of numeric basic types (float64[], uint8[]) in
`array.array` with typecodes 'd' and 'B'; fixed-size numeric arrays (CameraInfo.k: float64[9]) in numpy
arrays. Its setters accept an `array.array` of the right typecode without looking at the elements; any
other sequence is checked element by element in Python (`isinstance(v, float)`, slow for an image) and
numpy arrays are not accepted at all for sequences. So the factory hands over `array.array` objects built
straight from the bytes of a contiguous numpy array (`array(typecode, bytes)` copies with memcpy).

This module imports no ROS at import time: message modules are imported on first use of a type, so the
type-name resolution below is testable on a machine without ROS.
"""

from __future__ import annotations

import array
import importlib
from typing import Any

import numpy as np

from tp_wam_bridge.msgs.convert import MessageError


def python_type_path(ros_type: str) -> tuple[str, tuple[str, ...]]:
    """'pkg/msg/Name' -> ('pkg.msg', ('Name',)); 'pkg/srv/Name_Request' -> ('pkg.srv', ('Name', 'Request')).

    Services are registered in the rosbags store as `<srv>_Request` / `_Response` / `_Event`; rclpy
    exposes them as attributes of the service class (`SetMode.Request`).
    """
    parts = ros_type.split("/")
    if len(parts) == 2:  # 'pkg/Name' (ROS 1 style names appear in some .msg files)
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts) or parts[1] not in ("msg", "srv", "action"):
        raise MessageError(f"cannot resolve ROS type name {ros_type!r} (expected 'package/msg/Name')")
    package, kind, name = parts
    module = f"{package}.{kind}"
    if kind == "srv":
        for suffix in ("_Request", "_Response", "_Event"):
            if name.endswith(suffix):
                return module, (name[: -len(suffix)], suffix[1:])
    return module, (name,)


def float64_sequence(values: Any) -> array.array:
    """A float64[] field value: array('d') copied from the contiguous float64 bytes."""
    arr = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
    return array.array("d", arr.tobytes())


def uint8_sequence(values: Any) -> array.array:
    """A uint8[] field value: array('B') copied from the bytes (images, compressed images)."""
    if isinstance(values, (bytes, bytearray, memoryview)):
        return array.array("B", bytes(values))
    arr = np.ascontiguousarray(values, dtype=np.uint8).reshape(-1)
    return array.array("B", arr.tobytes())


class RclpyFactory:
    """Builds rclpy messages for `tp_wam_bridge.msgs.convert` writers."""

    def __init__(self) -> None:
        self._classes: dict[str, type] = {}

    def message_class(self, ros_type: str) -> type:
        cls = self._classes.get(ros_type)
        if cls is None:
            module_name, attrs = python_type_path(ros_type)
            try:
                obj: Any = importlib.import_module(module_name)
            except ImportError as exc:
                raise MessageError(
                    f"cannot import {module_name} for {ros_type}: is the workspace sourced? ({exc})"
                ) from exc
            for attr in attrs:
                try:
                    obj = getattr(obj, attr)
                except AttributeError:
                    raise MessageError(f"{module_name} has no type {'.'.join(attrs)} (for {ros_type})") from None
            cls = self._classes[ros_type] = obj
        return cls

    def make(self, ros_type: str, **fields: Any) -> Any:
        return self.message_class(ros_type)(**fields)

    def float64_array(self, values: np.ndarray) -> Any:
        return float64_sequence(values)

    def uint8_array(self, values: np.ndarray) -> Any:
        return uint8_sequence(values)

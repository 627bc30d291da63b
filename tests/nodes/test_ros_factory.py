"""The rclpy message factory's ROS-free parts: type names -> Python modules, sequences as array.array."""

from __future__ import annotations

import array

import numpy as np
import pytest

from tp_wam_bridge.msgs.convert import MessageError
from tp_wam_bridge.nodes.ros_factory import RclpyFactory, float64_sequence, python_type_path, uint8_sequence


@pytest.mark.parametrize(
    "ros_type, expected",
    [
        ("sensor_msgs/msg/JointState", ("sensor_msgs.msg", ("JointState",))),
        ("tp_msgs/msg/ActionChunk", ("tp_msgs.msg", ("ActionChunk",))),
        ("tp_msgs/srv/SetMode_Request", ("tp_msgs.srv", ("SetMode", "Request"))),
        ("tp_msgs/srv/SetMode_Response", ("tp_msgs.srv", ("SetMode", "Response"))),
        ("builtin_interfaces/Time", ("builtin_interfaces.msg", ("Time",))),
    ],
)
def test_type_paths(ros_type, expected):
    assert python_type_path(ros_type) == expected


def test_bad_type_names_and_missing_modules():
    with pytest.raises(MessageError, match="cannot resolve ROS type name"):
        python_type_path("JointState")
    with pytest.raises(MessageError, match="is the workspace sourced"):
        RclpyFactory().make("no_such_pkg_xyz/msg/Thing")


def test_sequences_are_typed_arrays_with_the_same_values():
    pos = np.array([[0.1, -2.0, 3.5], [4.0, 5.0, 6.25]])
    seq = float64_sequence(pos)
    assert isinstance(seq, array.array) and seq.typecode == "d"
    assert list(seq) == pos.reshape(-1).tolist()
    strided = np.arange(10, dtype=np.float32)[::2]  # non-contiguous, other dtype
    assert list(float64_sequence(strided)) == [0.0, 2.0, 4.0, 6.0, 8.0]
    img = (np.arange(2 * 3 * 3) % 256).astype(np.uint8).reshape(2, 3, 3)
    data = uint8_sequence(img)
    assert data.typecode == "B" and bytes(data) == img.tobytes()
    assert bytes(uint8_sequence(b"\x01\x02\xff")) == b"\x01\x02\xff"

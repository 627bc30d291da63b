"""The camera node publishes a video file written here as Image, CompressedImage and CameraInfo at the rate."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="rclpy is not installed: these tests need a sourced ROS 2 Jazzy")


def write_video(path, n=40, size=(80, 60)):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, size)
    for i in range(n):
        writer.write(np.full((size[1], size[0], 3), (0, 0, 40 + 5 * i), np.uint8))  # BGR: growing red
    writer.release()
    return path


def test_camera_node_publishes_a_video_file(tmp_path, ros_context, spinner, waiter):
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image

    from tp_wam_bridge.msgs.convert import compressed_to_rgb, image_to_rgb
    from tp_wam_bridge.nodes.camera_node import CameraNode
    from tp_wam_bridge.nodes.ros_qos import sensor_data

    path = write_video(tmp_path / "cam.avi")
    probe = spinner.add(rclpy.create_node("probe", context=ros_context))
    got = {"image": [], "compressed": [], "info": []}
    probe.create_subscription(Image, "/test_cam/image_raw", lambda m: got["image"].append((time.monotonic(), m)),
                              sensor_data())
    probe.create_subscription(CompressedImage, "/test_cam/image_raw/compressed",
                              lambda m: got["compressed"].append(m), sensor_data())
    probe.create_subscription(CameraInfo, "/test_cam/camera_info", lambda m: got["info"].append(m), sensor_data())
    camera = spinner.add(CameraNode(context=ros_context, parameter_overrides=[
        Parameter("source", value=str(path)),
        Parameter("topic", value="/test_cam/image_raw"),
        Parameter("rate_hz", value=20.0),
        Parameter("publish_compressed", value=True),
        Parameter("frame_id", value="test_optical_frame"),
    ]))
    assert waiter(lambda: len(got["image"]) >= 30 and got["info"] and got["compressed"], timeout_s=15.0)
    first = got["image"][0][1]
    assert (first.width, first.height, first.encoding) == (80, 60, "rgb8")
    assert first.header.frame_id == "test_optical_frame"
    rgb = image_to_rgb(first)
    assert rgb[..., 0].mean() > rgb[..., 2].mean()  # red stays red: RGB order on the wire
    assert compressed_to_rgb(got["compressed"][0]).shape == (60, 80, 3)
    info = got["info"][-1]
    assert (info.width, info.height) == (80, 60) and not any(info.k)  # uncalibrated
    stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for _, m in got["image"]]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    # the rate on the node's own capture stamps (what a recording sees), with room for a busy machine
    rate = (29 - 5) / (stamps[29] - stamps[5])
    assert 10.0 < rate < 30.0, rate
    # every camera parameter is fixed while it runs
    result = camera.set_parameters([Parameter("rate_hz", value=5.0)])[0]
    assert not result.successful and "cannot change while the node runs" in result.reason


def test_bad_parameters_are_refused_with_their_name(ros_context):
    from rclpy.exceptions import ParameterException
    from rclpy.parameter import Parameter

    from tp_wam_bridge.config_io import ConfigError
    from tp_wam_bridge.nodes.camera_node import CameraNode

    # out of the declared range: refused by rclpy itself, from the descriptor
    with pytest.raises(ParameterException, match="jpeg_quality"):
        CameraNode(context=ros_context, parameter_overrides=[Parameter("jpeg_quality", value=0)])
    # in range but inconsistent: refused by the core, naming the parameter
    with pytest.raises(ConfigError, match="width: give both width and height"):
        CameraNode(context=ros_context, parameter_overrides=[Parameter("width", value=640)])


def test_camera_process_stops_cleanly_on_ctrl_c(tmp_path, ros_process, waiter):
    """`ros2 run tp_wam_bridge camera` on a video at a high rate, then Ctrl-C: the capture thread stops before
    the context goes (no "publisher's context is invalid"), exit code 0."""
    path = write_video(tmp_path / "cam.avi", n=20)
    for i in range(2):
        cam = ros_process(["ros2", "run", "tp_wam_bridge", "camera", "--ros-args", "-p", f"source:={path}",
                           "-p", "topic:=/ctrlc_cam/image_raw", "-p", "rate_hz:=200.0"], f"camera{i}")
        assert waiter(lambda cam=cam: "looping" in cam.output(), 60.0), cam.output()[-2000:]  # publishing
        assert cam.stop() == 0
        out = cam.output()
        assert "RCLError" not in out and "Failed to publish:" not in out and "Traceback" not in out, out[-3000:]


def test_a_node_prints_every_threads_stack_on_sigusr1_and_keeps_running(tmp_path, ros_process, waiter):
    """run_node's diagnostic (faulthandler on SIGUSR1): a node that will not stop can be asked where it waits;
    the node goes on running and Ctrl-C still ends it with 0."""
    import os
    import signal

    import psutil

    path = write_video(tmp_path / "cam.avi", n=20)
    cam = ros_process(["ros2", "run", "tp_wam_bridge", "camera", "--ros-args", "-p", f"source:={path}",
                       "-p", "topic:=/usr1_cam/image_raw", "-p", "rate_hz:=50.0"], "camera_usr1")
    assert waiter(lambda: "looping" in cam.output(), 60.0), cam.output()[-2000:]
    node_pids = [c.pid for c in psutil.Process(cam.pid).children(recursive=True)]
    assert node_pids, "ros2 run started no node process"
    for pid in node_pids:
        os.kill(pid, signal.SIGUSR1)
    assert waiter(lambda: "most recent call first" in cam.output(), 10.0), cam.output()[-2000:]
    # the main thread's stack names where it is: the executor's spin (the dump arrives in pieces under load)
    assert waiter(lambda: "in spin" in cam.output(), 10.0), cam.output()[-3000:]
    assert cam.alive()
    assert cam.stop() == 0

"""camera: an OpenCV camera (device, pipeline, URL or file) on ROS, at the requested rate.

    ros2 run tp_wam_bridge camera --ros-args -p camera_name:=front -p source:=/dev/video0
    ros2 run tp_wam_bridge camera --ros-args -p camera_name:=wrist -p source:=rtsp://10.0.0.7:8554/wrist

Publishes sensor_msgs/Image (and CompressedImage with publish_compressed) with sensor-data QoS and a
CameraInfo per frame beside it. Capture, reconnect-with-backoff and rate control live in
tp_wam_bridge.camera (tested without ROS); this adapter declares parameters and publishes.
"""

from __future__ import annotations

from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from tp_wam_bridge.camera.capture import CameraCapture, Frame
from tp_wam_bridge.camera.info import camera_info_to_msg, uncalibrated_info
from tp_wam_bridge.camera.stream import CameraStream
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.msgs.convert import rgb_to_compressed, rgb_to_image
from tp_wam_bridge.nodes.ros_factory import RclpyFactory
from tp_wam_bridge.nodes.ros_main import exit_with, publish_while_up, run_node
from tp_wam_bridge.nodes.ros_params import declare_params, on_set_validator
from tp_wam_bridge.nodes.ros_qos import sensor_data
from tp_wam_bridge.serve.camera_params import CameraNodeParams, plan_camera
from tp_wam_bridge.serve.params import apply_updates, params_from_values


class CameraNode(Node):
    def __init__(self, **kwargs):
        super().__init__("camera", **kwargs)
        self.params = params_from_values(CameraNodeParams, declare_params(self, CameraNodeParams))
        spec = load_cell_spec(self.params.spec) if self.params.camera_name else None
        self.plan = plan_camera(self.params, spec)
        self.factory = RclpyFactory()
        self._info = self.plan.info
        qos = sensor_data()
        self.image_pub = self.create_publisher(Image, self.plan.raw_topic, qos) if self.plan.publish_raw else None
        self.compressed_pub = (
            self.create_publisher(CompressedImage, self.plan.compressed_topic, qos)
            if self.plan.publish_compressed
            else None
        )
        self.info_pub = self.create_publisher(CameraInfo, self.plan.info_topic, qos)
        # Every camera parameter shapes the open device: changes need a restart.
        on_set_validator(self, lambda updates: apply_updates(self.params, updates, running=True), self.get_logger())
        self.stream = CameraStream(
            CameraCapture(self.plan.capture),
            self.plan.rate_hz,
            self._publish,
            stamp_fn=self._now_s,
            log_fn=self._log_while_up,
        )
        self.get_logger().info(
            f"camera {self.stream.capture.source.describe()} -> {self.plan.raw_topic} at "
            f"{self.plan.rate_hz or 'source'} Hz"
        )
        self.stream.start()
        self.context.on_shutdown(self.stream.stop)  # the capture thread ends with the context (Ctrl-C)

    def _log_while_up(self, text: str) -> None:
        if self.context.ok():  # the capture thread may report a last event while Ctrl-C tears ROS down
            self.get_logger().info(text)

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _publish(self, frame: Frame, stamp_s: float) -> None:
        p, frame_id = self.plan, self.plan.frame_id
        # The capture thread publishes; at Ctrl-C the context goes first: stop quietly (publish_while_up).
        if self.image_pub is not None:
            msg = rgb_to_image(self.factory, stamp_s, frame.rgb, p.encoding, frame_id)
            if not publish_while_up(self, self.image_pub, msg):
                return
        if self.compressed_pub is not None:
            msg = rgb_to_compressed(self.factory, stamp_s, frame.rgb, "jpeg", p.jpeg_quality, frame_id)
            if not publish_while_up(self, self.compressed_pub, msg):
                return
        h, w = frame.rgb.shape[:2]
        if self._info is None or (self._info.width, self._info.height) != (w, h):
            self._info = uncalibrated_info(w, h) if self._info is None else self._info.scaled_to(w, h)
        publish_while_up(self, self.info_pub, camera_info_to_msg(self.factory, self._info, stamp_s, frame_id))

    def destroy_node(self):
        self.stream.stop()
        return super().destroy_node()


def main(args=None) -> None:
    exit_with(run_node(CameraNode, args=args, name="camera"))


if __name__ == "__main__":
    main()

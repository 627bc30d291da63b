"""sim_cell: the simulated WAM cell on ROS, for the real bridge and policy nodes to run against unchanged.

    ros2 run tp_wam_bridge sim_cell                               # real time, cameras, no operator
    ros2 run tp_wam_bridge sim_cell --ros-args -p clock:=sim -p real_time_factor:=0.5 -p use_sim_time:=true
    ros2 run tp_wam_bridge sim_cell --ros-args -p operator:=ph    # the scripted teleoperator drives the leader

It serves the simulated arms over the bridge's datagram protocol on 127.0.0.1 (the bridge's `backend:=sim`),
publishes the two cameras (sensor-data QoS), the simulator's true scene state when the spec has a `scene`
stream (/sim/scene_state, sensor_msgs/JointState: the privileged observation of cell_sim_privileged), the task's
verdict by the scene's own test (/sim/task_status, tp_msgs/TaskStatus: phase, success, why it ended; 10 Hz and
on change) and, with clock:=sim, /clock. With leader:=recorded the leader
follows recorded joint states (replay.launch.py). The runtime is tp_wam_bridge.serve.sim_cell (no ROS).
"""

from __future__ import annotations

import time

from rclpy.clock import Clock as RclpyClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CompressedImage, Image, JointState
from tp_msgs.msg import HandCommand, TaskStatus

from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.msgs.convert import (
    MessageError,
    arrays_to_joint_state,
    hand_command_to_msg,
    joint_state_to_arrays,
    make_time,
    rgb_to_compressed,
    rgb_to_image,
    task_status_to_msg,
)
from tp_wam_bridge.nodes.ros_factory import RclpyFactory
from tp_wam_bridge.nodes.ros_main import exit_with, publish_while_up, run_node
from tp_wam_bridge.nodes.ros_params import declare_params, on_set_validator
from tp_wam_bridge.nodes.ros_qos import reliable, sensor_data
from tp_wam_bridge.serve.launch_plan import recorded
from tp_wam_bridge.serve.params import apply_updates, params_from_values
from tp_wam_bridge.serve.sim_cell import SimCellNodeParams, SimCellRuntime


class SimCellNode(Node):
    def __init__(self, **kwargs):
        super().__init__("sim_cell", **kwargs)
        self.params = p = params_from_values(SimCellNodeParams, declare_params(self, SimCellNodeParams))
        self.spec = spec = load_cell_spec(p.spec)
        self.factory = RclpyFactory()
        log = self.get_logger()
        on_set_validator(self, lambda updates: apply_updates(self.params, updates, running=True), log)
        self.clock_pub = self.create_publisher(Clock, "/clock", 10) if p.clock == "sim" else None
        self.hand_pub = self.create_publisher(HandCommand, spec.hand.command_topic, reliable(10))
        self.scene_pub = (self.create_publisher(JointState, spec.scene.topic, reliable(10))
                          if spec.scene is not None else None)
        self.task_pub = self.create_publisher(TaskStatus, spec.topics.task_status, reliable(10))
        self.image_pubs = {}
        if p.cameras:
            for cam in spec.cameras:
                msg_type = CompressedImage if cam.transport == "compressed" else Image
                self.image_pubs[cam.name] = (cam, self.create_publisher(msg_type, cam.topic, sensor_data()))
        self.runtime = SimCellRuntime(
            p, spec, ros_now=self._now_s,
            on_clock=self._publish_clock, on_hand_command=self._publish_hand_command, on_image=self._publish_image,
            on_scene_state=self._publish_scene_state if self.scene_pub is not None else None,
            on_task_status=self._publish_task_status,
        )
        if p.leader == "recorded":
            leader_topic = p.recorded_leader_topic or recorded(spec.leader.topic)
            follower_topic = p.recorded_follower_topic or recorded(spec.follower.topic)
            self.create_subscription(JointState, leader_topic, self._on_recorded_leader, reliable(100))
            self.create_subscription(JointState, follower_topic, self._on_recorded_follower, reliable(100))
            log.info(f"leader follows {leader_topic}")
        self.runtime.start()
        self._rtf_mark = (time.monotonic(), self.runtime.t_s)
        self.create_timer(1.0, self._watch, clock=RclpyClock(clock_type=ClockType.STEADY_TIME))  # wall: sees a stall
        host, port = self.runtime.address
        log.info(f"simulated cell {spec.name} (seed {p.seed}) serving the bridge on {host}:{port}, clock {p.clock}"
                 f"{', cameras ' + ', '.join(self.image_pubs) if self.image_pubs else ''}")

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # ------------------------------------------------------------------ outputs (simulation / camera threads)
    def _publish_clock(self, t_s: float) -> None:
        publish_while_up(self, self.clock_pub, Clock(clock=make_time(self.factory, t_s)))

    def _publish_hand_command(self, cmd) -> None:
        publish_while_up(self, self.hand_pub, hand_command_to_msg(self.factory, cmd))

    def _publish_scene_state(self, stamp_s: float, scene) -> None:
        msg = arrays_to_joint_state(self.factory, stamp_s, scene.names, scene.values)
        publish_while_up(self, self.scene_pub, msg)

    def _publish_task_status(self, status) -> None:
        publish_while_up(self, self.task_pub, task_status_to_msg(self.factory, status))

    def _publish_image(self, camera: str, stamp_s: float, rgb) -> None:
        cam, pub = self.image_pubs[camera]
        frame = f"{camera}_optical_frame"
        if cam.transport == "compressed":
            publish_while_up(self, pub, rgb_to_compressed(self.factory, stamp_s, rgb, "jpeg", 90, frame))
        else:
            publish_while_up(self, pub, rgb_to_image(self.factory, stamp_s, rgb, "rgb8", frame))

    # ------------------------------------------------------------------ recorded streams (replay)
    def _on_recorded_leader(self, msg) -> None:
        try:
            sample = joint_state_to_arrays(msg, self.spec.leader.joints)
        except MessageError as exc:
            self.get_logger().warning(f"recorded leader refused: {exc}", throttle_duration_sec=2.0)
            return
        self.runtime.leader_track.push(sample.stamp_s, sample.position)

    def _on_recorded_follower(self, msg) -> None:
        if self.runtime.follower_start is not None:
            return
        try:
            self.runtime.follower_start = joint_state_to_arrays(msg, self.spec.follower.joints).position
        except MessageError as exc:
            self.get_logger().warning(f"recorded follower refused: {exc}", throttle_duration_sec=2.0)

    # ------------------------------------------------------------------ supervision
    def _watch(self) -> None:
        log, rt = self.get_logger(), self.runtime
        if rt.error is not None:
            log.error(f"the simulated cell stopped: {rt.error}", throttle_duration_sec=10.0)
        if rt.behind_s > 0.05:
            log.warning(f"real time is not held: the simulation runs {rt.behind_s * 1000:.0f} ms behind its "
                        "schedule and the bridge sees late states; on a busy machine run the cell on sim time "
                        "(use_sim_time:=true) with a lower real_time_factor", throttle_duration_sec=10.0)
        wall0, sim0 = self._rtf_mark
        wall1, sim1 = time.monotonic(), rt.t_s
        if wall1 - wall0 >= 10.0:
            self._rtf_mark = (wall1, sim1)
            rt.real_time_factor = (sim1 - sim0) / (wall1 - wall0)
            if self.params.clock == "sim" and rt.real_time_factor < 0.8 * self.params.real_time_factor:
                log.info(f"sim time runs at {rt.real_time_factor:.2f} x real time (asked "
                         f"{self.params.real_time_factor:g}): the graph keeps up with the simulation only this "
                         f"fast (lockstep waits {rt.server.counters.lockstep_timeouts} timed out)")

    def destroy_node(self):
        self.runtime.stop()
        return super().destroy_node()


def main(args=None) -> None:
    exit_with(run_node(SimCellNode, args=args, name="sim_cell"))


if __name__ == "__main__":
    main()

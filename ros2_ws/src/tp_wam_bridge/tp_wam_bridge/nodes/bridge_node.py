"""bridge: the bridge core's 500 Hz loop on a backend (sim | udp | barrett_ros2), on ROS.

    ros2 run tp_wam_bridge bridge --ros-args -p backend:=udp -p udp.host:=192.168.1.20 -p spec:=cell_real

The loop runs on its own thread with absolute deadlines (control/loop.py), not on an rclpy timer; each cycle
hands what is due (serve/schedule.py) to a publisher thread: leader, follower and hand joint states, the
applied hand command, the ArbitrationState (transient local, on change and at 10 Hz). Action chunks, the policy
node's status (its liveness signal: POLICY holds when it stops) and hand commands are handed to the core as they
arrive; /tp/set_mode asks it for a mode. Every decision is in the
core (tp_wam_bridge.control) or in tp_wam_bridge.serve; this adapter converts and publishes.
"""

from __future__ import annotations

import threading
import time

from rclpy.node import Node
from sensor_msgs.msg import JointState
from tp_msgs.msg import ActionChunk, ArbitrationState, HandCommand, PolicyStatus
from tp_msgs.srv import SetMode

from tp_wam_bridge.backends.base import BackendError
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.control.bridge_core import BridgeCore
from tp_wam_bridge.control.loop import ControlLoop, real_time_report
from tp_wam_bridge.msgs.convert import (
    HandCommandData,
    MessageError,
    arbitration_to_msg,
    arrays_to_joint_state,
    hand_command_to_msg,
    msg_to_chunk,
    msg_to_hand_command,
    msg_to_set_mode_request,
)
from tp_wam_bridge.nodes.ros_factory import RclpyFactory
from tp_wam_bridge.nodes.ros_main import exit_with, publish_while_up, run_node
from tp_wam_bridge.nodes.ros_params import declare_params, on_set_validator
from tp_wam_bridge.nodes.ros_qos import reliable, transient_local
from tp_wam_bridge.serve.bridge_params import (
    BridgeNodeParams,
    arm_models,
    bridge_config_for,
    make_backend,
)
from tp_wam_bridge.serve.params import apply_updates, params_from_values
from tp_wam_bridge.serve.schedule import BridgeSchedule, PublishQueue

STATUS_PERIOD_S = 30.0


class BridgeNode(Node):
    def __init__(self, **kwargs):
        super().__init__("bridge", **kwargs)
        self.params = params_from_values(BridgeNodeParams, declare_params(self, BridgeNodeParams))
        self.spec = spec = load_cell_spec(self.params.spec)
        self.factory = RclpyFactory()
        log = self.get_logger()

        self.setup = self._make_backend()
        self.core = BridgeCore(bridge_config_for(self.params), spec, *arm_models(self.params, spec, self.setup.cell))

        joint_qos = reliable(100)
        self.pubs = {
            "follower": self.create_publisher(JointState, spec.follower.topic, joint_qos),
            "leader": self.create_publisher(JointState, spec.leader.topic, joint_qos),
            "hand": self.create_publisher(JointState, spec.hand.state.topic, reliable(10)),
            "applied": self.create_publisher(HandCommand, spec.hand.applied_topic, reliable(10)),
            "arbitration": self.create_publisher(ArbitrationState, spec.topics.arbitration, transient_local()),
        }
        self.create_subscription(ActionChunk, spec.topics.action_chunk, self._on_chunk, reliable(10))
        self.create_subscription(PolicyStatus, spec.topics.policy_status, self._on_policy_status, reliable(10))
        self.create_subscription(HandCommand, spec.hand.command_topic, self._on_hand_command, reliable(10))
        self.create_service(SetMode, spec.topics.set_mode, self._on_set_mode)
        on_set_validator(self, lambda updates: apply_updates(self.params, updates, running=True), log)

        self.schedule = BridgeSchedule(spec)
        self.queue = PublishQueue(self._publish, capacity=self.params.publish_queue,
                                  on_error=lambda exc: log.error(f"publishing failed: {exc}"))
        config = self.core.config
        # On sim time (use_sim_time:=true, /clock from sim_cell) the bridge runs one cycle per simulated period
        # however slow the machine, and the whole graph slows together: toward the sim_cell node it is stepped by
        # the simulated cell's states (lockstep: each state answered, none skipped, stamped with its simulated
        # time); on another backend its deadlines are on the ROS clock.
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        pacing = {}
        if self.sim_time and self.setup.stepped:
            pacing = {"wait_for_state": self.setup.backend.wait_for_state}
        elif self.sim_time:
            pacing = {"clock_ns": lambda: self.get_clock().now().nanoseconds, "phase_s": 0.5 * self.core.period_s}
        self.loop = ControlLoop.from_config(self.setup.backend, self.core, config.loop, self.core.period_s,
                                            on_cycle=self._on_cycle, **pacing)
        if self.sim_time:
            self.loop.spin_s = 0.0  # sleep, never busy-wait, on a clock that may stand still
        self._rate_mark = (time.monotonic(), 0, 0)
        self._closing = threading.Event()
        self.queue.start()
        self._connector = threading.Thread(target=self._connect_and_run, name="bridge-connect", daemon=True)
        self._connector.start()
        self._last_status = time.monotonic()
        self.create_timer(1.0, self._watch)
        log.info(f"bridge on backend {self.params.backend} ({spec.name}); topics: {spec.follower.topic}, "
                 f"{spec.leader.topic}, {spec.topics.arbitration}; service {spec.topics.set_mode}")

    # ------------------------------------------------------------------ backend
    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _make_backend(self):
        if self.params.backend == "barrett_ros2":
            try:
                from tp_wam_bridge.nodes.barrett_ros2_backend import make_barrett_ros2_backend
            except ImportError as exc:
                raise ConfigError("backend", f"the barrett_ros2 backend is not available: {exc}") from None
            return make_barrett_ros2_backend(self, self.params, self.spec, clock=self._now_s)
        return make_backend(self.params, self.spec, clock=self._now_s,
                            on_hand_command=lambda cmd: self.core.on_hand_command(cmd),
                            sim_time=bool(self.get_parameter("use_sim_time").value))

    def _connect_and_run(self) -> None:
        """Open the backend (retrying with a growing delay: the server may start later), then run the loop."""
        log = self.get_logger()
        delay = 0.5
        while not self._closing.is_set():
            try:
                self.setup.backend.open()
                break
            except BackendError as exc:
                log.warning(f"backend {self.params.backend}: {exc}; retrying in {delay:.1f} s")
                self._closing.wait(delay)
                delay = min(delay * 2, 2.0)  # a replay's simulated cell starts with the bag: do not miss much
        else:
            return
        if self.sim_time:
            # Until the first /clock arrives the ROS clock reads 0: a cycle then would stamp the joint states
            # 0 s, and a recording of them would span from 1970 to the demo.
            waited = False
            while self.get_clock().now().nanoseconds == 0:
                if not waited:
                    log.info("waiting for /clock (use_sim_time:=true)")
                    waited = True
                if self._closing.wait(0.05):
                    return
        if self.setup.hand is not None:
            self.setup.hand.start()
        self.loop.start()
        log.info(f"500 Hz loop running on backend {self.params.backend}")

    # ------------------------------------------------------------------ the control thread's hand-over
    def _on_cycle(self, state, command) -> None:
        arb = self.core.arbitration_state()
        due = self.schedule.due(state, arb)
        put = self.queue.put
        if due.follower:
            put(("follower", state.follower))
        if due.leader:
            put(("leader", state.leader))
        if due.hand:
            put(("hand", state.hand))
        if due.applied:
            applied = self.core.applied_hand_command()
            put(("applied", HandCommandData(state.t_s, applied.spread_velocity_rad_s, applied.grasp_velocity_rad_s)))
        if due.arbitration:
            put(("arbitration", arb))

    def _publish(self, item) -> None:
        kind, data = item
        f, spec = self.factory, self.spec
        if kind in ("follower", "leader"):
            group = spec.follower if kind == "follower" else spec.leader
            msg = arrays_to_joint_state(f, data.stamp_s, group.joints, data.q_rad, data.dq_rad_s, data.tau_nm)
        elif kind == "hand":
            msg = arrays_to_joint_state(f, data.stamp_s, spec.hand.state.joints, data.q_rad, data.dq_rad_s)
        elif kind == "applied":
            msg = hand_command_to_msg(f, data)
        else:
            msg = arbitration_to_msg(f, data)
        publish_while_up(self, self.pubs[kind], msg)  # the publisher thread may outlive the context by a cycle

    # ------------------------------------------------------------------ inputs
    def _on_chunk(self, msg) -> None:
        try:
            chunk = msg_to_chunk(msg)
        except MessageError as exc:
            self.get_logger().warning(f"action chunk refused: {exc}", throttle_duration_sec=2.0)
            return
        self.core.on_chunk(chunk)  # the core checks, counts and logs rejections

    def _on_policy_status(self, msg) -> None:
        self.core.on_policy_status(self._now_s())  # arrival on this bridge's clock: the sender's may differ

    def _on_hand_command(self, msg) -> None:
        try:
            self.core.on_hand_command(msg_to_hand_command(msg))
        except MessageError as exc:
            self.get_logger().warning(f"hand command refused: {exc}", throttle_duration_sec=2.0)

    def _on_set_mode(self, request, response):
        try:
            result = self.core.request_mode(msg_to_set_mode_request(request))
        except MessageError as exc:
            response.accepted, response.mode, response.message = False, int(self.core.mode), str(exc)
            return response
        response.accepted = bool(result.accepted)
        response.mode = int(result.mode)
        response.message = result.message
        return response

    # ------------------------------------------------------------------ supervision
    def _watch(self) -> None:
        log = self.get_logger()
        if self.loop.error is not None:
            log.error(f"the 500 Hz loop stopped: {self.loop.error!r}", throttle_duration_sec=10.0)
        if self.queue.dropped:
            log.warning(f"publisher fell behind: {self.queue.dropped} messages dropped so far",
                        throttle_duration_sec=10.0)
        now = time.monotonic()
        problem = self._real_time_problem(now)
        if problem is not None:
            log.warning(problem, throttle_duration_sec=10.0)
        if now - self._last_status >= STATUS_PERIOD_S and self.loop.running:
            self._last_status = now
            log.info(f"loop: {self.loop.timing().describe()}")

    def _real_time_problem(self, now: float) -> str | None:
        """Wall clock only: the loop's cycles in the last watch period against its rate; None when held."""
        wall0, cycles0, missed0 = self._rate_mark
        cycles, missed = self.loop.cycles, self.loop.missed_deadlines
        self._rate_mark = (now, cycles, missed)
        return real_time_report(now - wall0, cycles - cycles0, missed - missed0, 1.0 / self.core.period_s,
                                self.sim_time or not self.loop.running)

    def destroy_node(self):
        self._closing.set()
        self.loop.stop()
        self.queue.stop()
        self.setup.close()
        return super().destroy_node()


def main(args=None) -> None:
    exit_with(run_node(BridgeNode, args=args, name="bridge"))


if __name__ == "__main__":
    main()

"""rclpy transport of the `barrett_ros2` backend: Barrett's WAM driver topics for the bridge node.

Subscribes to the driver's /joint_states (and /wam/jointVelocity), publishes wam_msgs/msg/RTJointPositions on
/wam/RTJointPositionCMD once per control cycle. Everything else is in backends/barrett_ros2.py (ROS-free).
The message package is ros2_ws/src/wam_msgs (or Barrett's own, when its workspace is sourced).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from tp_wam_bridge.backends.barrett_ros2 import BarrettRos2Config, BarrettRos2Core
from tp_wam_bridge.backends.base import BackendError
from tp_wam_bridge.cell_io import CellCommand, CellState
from tp_wam_bridge.nodes.ros_factory import RclpyFactory


class BarrettRos2Backend:
    name = "barrett_ros2"

    def __init__(self, node, config: BarrettRos2Config, n_hand: int = 4, clock: Callable[[], float] = time.time,
                 hand=None, connect_timeout_s: float = 5.0):
        from wam_msgs.msg import RTJointPositions  # noqa: F401  (fail early if wam_msgs is not built)

        self.node = node
        self.core = BarrettRos2Core(config, n_hand)
        self.clock = clock
        self.hand = hand
        self.connect_timeout_s = connect_timeout_s
        self.factory = RclpyFactory()
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(JointState, config.joint_states_topic,
                                 lambda msg: self.core.on_joint_states(msg, self.clock()), qos)
        if config.joint_velocity_topic:
            node.create_subscription(JointState, config.joint_velocity_topic,
                                     lambda msg: self.core.on_joint_velocity(msg, self.clock()), qos)
        self.publisher = node.create_publisher(RTJointPositions, config.command_topic, qos)
        self._last_state: CellState | None = None

    def open(self) -> None:
        deadline = time.monotonic() + self.connect_timeout_s
        while self.core.state(self.clock()) is None:
            if time.monotonic() > deadline:
                raise BackendError(f"no {self.core.config.joint_states_topic} from Barrett's driver within "
                                   f"{self.connect_timeout_s:.1f} s")
            time.sleep(0.01)

    def read(self) -> CellState:
        state = self.core.state(self.clock())
        if state is None:
            raise BackendError("barrett_ros2 backend read before the first joint state (open() first)")
        if self.hand is not None:
            hand = self.hand.state()
            if hand is not None:
                state = CellState(state.t_s, state.follower, state.leader, hand)
        self._last_state = state
        return state

    def write(self, command: CellCommand) -> None:
        if self.hand is not None and command.hand is not None:
            self.hand.command_velocity(command.hand)
        msg = self.core.command_message(self.factory, command, self._last_state, self.clock())
        self.publisher.publish(msg)

    def close(self) -> None:
        pass


def make_barrett_ros2_backend(node, params, spec, clock: Callable[[], float] = time.time):
    """The bridge node's BackendSetup for `backend:=barrett_ros2` (params: serve.bridge_params.BridgeNodeParams)."""
    from tp_wam_bridge.serve.bridge_params import BackendSetup

    hand = None
    if params.hand.port:
        from tp_wam_bridge.hand.bh8_client import BH8Client
        from tp_wam_bridge.hand.bh8_driver import BH8HandDriver

        port, baud = params.hand.port, params.hand.baudrate
        hand = BH8HandDriver(lambda: BH8Client(port, baud), max_velocity_rad_s=spec.hand.max_velocity_rad_s,
                             clock=clock)
    p = params.barrett_ros2
    config = BarrettRos2Config(joint_states_topic=p.joint_states_topic, command_topic=p.command_topic,
                               rate_limit_rad_s=p.rate_limit_rad_s)
    backend = BarrettRos2Backend(node, config, len(spec.hand.state.joints), clock=clock, hand=hand)
    return BackendSetup(backend, hand=hand)

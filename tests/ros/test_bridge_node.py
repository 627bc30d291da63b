"""The bridge node on ROS: streams at the spec's rates, modes through /tp/set_mode, holds on a stale chunk."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="rclpy is not installed: these tests need a sourced ROS 2 Jazzy")


class Probe:
    """A test node that records the bridge's outputs and talks to it."""

    def __init__(self, ctx, spinner):
        from sensor_msgs.msg import Image, JointState
        from tp_msgs.msg import ArbitrationState
        from tp_msgs.srv import SetMode

        from tp_wam_bridge.nodes.ros_qos import reliable, sensor_data, transient_local

        self.node = spinner.add(rclpy.create_node("bridge_probe", context=ctx))
        self.lock = threading.Lock()
        self.follower, self.arbitration, self.images = [], [], []
        self.node.create_subscription(JointState, "/follower/joint_states", self._keep(self.follower), reliable(100))
        self.node.create_subscription(Image, "/cameras/front/image_raw", self._keep(self.images), sensor_data())
        self.arb_qos = transient_local()
        self.node.create_subscription(ArbitrationState, "/tp/arbitration", self._keep(self.arbitration), self.arb_qos)
        self.set_mode = self.node.create_client(SetMode, "/tp/set_mode")

    def _keep(self, store):
        def callback(msg):
            with self.lock:
                store.append((time.monotonic(), msg))
        return callback

    def mode(self):
        with self.lock:
            return self.arbitration[-1][1] if self.arbitration else None

    def request(self, mode: int, reason: str = "test"):
        from tp_msgs.srv import SetMode

        assert self.set_mode.wait_for_service(timeout_sec=10.0)
        future = self.set_mode.call_async(SetMode.Request(mode=mode, reset_estop=False, reason=reason))
        deadline = time.monotonic() + 10.0
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        return future.result()


def make_bridge(ctx, **params):
    from rclpy.parameter import Parameter

    from tp_wam_bridge.nodes.bridge_node import BridgeNode

    return BridgeNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def test_bridge_switches_modes_and_holds_on_a_stale_chunk(ros_context, spinner, waiter):
    from tp_msgs.msg import ActionChunk

    from tp_wam_bridge.msgs.convert import ChunkData, chunk_to_msg, stamp_to_s
    from tp_wam_bridge.nodes.ros_factory import RclpyFactory
    from tp_wam_bridge.nodes.ros_qos import reliable

    probe = Probe(ros_context, spinner)
    spinner.add(make_bridge(ros_context, **{"sim.link": "local"}))
    assert waiter(lambda: probe.mode() is not None and probe.mode().mode == 0, 10.0), "no TELEOP"
    assert probe.mode().leader_linked
    with probe.lock:
        n = len(probe.follower)
    time.sleep(1.0)
    with probe.lock:
        rate = len(probe.follower) - n
    assert rate > 300, f"follower joint states at {rate} Hz"  # 500 Hz nominal, on a busy test machine

    resp = probe.request(1, "test: policy")
    assert resp.accepted and "chunk" in resp.message  # holds until a fresh chunk arrives
    assert waiter(lambda: probe.mode().mode == 2, 3.0)  # HOLD

    chunk_pub = probe.node.create_publisher(ActionChunk, "/tp/action_chunk", reliable(10))
    with probe.lock:
        last = probe.follower[-1][1]
    q = np.asarray(last.position)
    names = tuple(last.name) + ("bhand_spread_vel", "bhand_grasp_vel")
    chunk = ChunkData(stamp_to_s(last.header.stamp), names, np.tile(np.r_[q, 0.0, 0.0], (16, 1)), 0.1, 2, 8)
    chunk_pub.publish(chunk_to_msg(RclpyFactory(), chunk))
    assert waiter(lambda: probe.mode().mode == 1, 3.0), probe.mode().reason  # POLICY
    # no more chunks: the newest one goes stale and the bridge holds, saying why
    assert waiter(lambda: probe.mode().mode == 2, 3.0)
    assert "stale" in probe.mode().reason
    # a late joiner gets the current state at once (transient local)
    from tp_msgs.msg import ArbitrationState

    late = []
    probe.node.create_subscription(ArbitrationState, "/tp/arbitration", late.append, probe.arb_qos)
    assert waiter(lambda: bool(late), 3.0) and late[0].mode == 2


def test_bridge_runs_against_the_sim_cell_node(ros_context, spinner, waiter):
    from rclpy.parameter import Parameter

    from tp_wam_bridge.nodes.sim_cell_node import SimCellNode

    probe = Probe(ros_context, spinner)
    spinner.add(SimCellNode(context=ros_context, parameter_overrides=[Parameter("port", value=15642)]))
    spinner.add(make_bridge(ros_context, **{"backend": "sim", "sim.port": 15642}))
    assert waiter(lambda: probe.mode() is not None and probe.mode().mode == 0, 15.0)
    assert waiter(lambda: len(probe.images) >= 10, 5.0)
    first = probe.images[0][1]
    assert (first.width, first.height, first.encoding) == (320, 240, "rgb8")


def test_bad_bridge_parameters_are_refused(ros_context):
    from rclpy.exceptions import ParameterException

    from tp_wam_bridge.config_io import ConfigError

    with pytest.raises(ConfigError, match="backend"):
        make_bridge(ros_context, backend="ethercat")
    with pytest.raises(ParameterException):
        make_bridge(ros_context, **{"udp.port": 0})  # below the declared range

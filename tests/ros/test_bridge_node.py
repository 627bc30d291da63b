"""The bridge node on ROS: streams at the spec's rates, modes through /tp/set_mode, holds on a stale chunk."""

from __future__ import annotations

import os
import signal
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


def test_bridge_switches_modes_and_holds_on_a_used_up_chunk(ros_context, spinner, waiter):
    from tp_msgs.msg import ActionChunk, PolicyStatus

    from tp_wam_bridge.control.loop import real_time_report
    from tp_wam_bridge.msgs.convert import ChunkData, PolicyStatusData, chunk_to_msg, policy_status_to_msg, stamp_to_s
    from tp_wam_bridge.nodes.ros_factory import RclpyFactory
    from tp_wam_bridge.nodes.ros_qos import reliable

    probe = Probe(ros_context, spinner)
    spinner.add(make_bridge(ros_context, **{"sim.link": "local"}))
    assert waiter(lambda: probe.mode() is not None and probe.mode().mode == 0, 10.0), "no TELEOP"
    assert probe.mode().leader_linked
    # Wall clock: on a busy machine the 500 Hz loop runs what it can; every cycle it runs is published, and
    # a loop that misses its rate says so (real_time_report) instead of pretending.
    bridge = next(n for n in spinner.nodes if n.get_name() == "bridge")
    with probe.lock:
        n0, c0, t0 = len(probe.follower), bridge.loop.cycles, time.monotonic()
    time.sleep(1.0)
    with probe.lock:
        n1, c1, t1 = len(probe.follower), bridge.loop.cycles, time.monotonic()
    rate, cycles = (n1 - n0) / (t1 - t0), c1 - c0
    assert rate > 50, f"follower joint states at {rate:.0f} Hz"
    # One state per cycle, none dropped: consecutive states are one control period apart on the cell's clock.
    # (Read from the stamps, not from how many arrived within the second: delivery lags on a busy machine.)
    with probe.lock:
        stamps = np.array([stamp_to_s(m.header.stamp) for _, m in probe.follower[n0:n1]])
    gaps = np.round(np.diff(stamps) / bridge.loop.period_s)
    assert np.mean(gaps == 1) >= 0.9, np.unique(gaps, return_counts=True)
    rate_hz = 1.0 / bridge.loop.period_s
    report = real_time_report(t1 - t0, cycles, 0, rate_hz)
    assert (report is None) == (cycles / (t1 - t0) >= 0.9 * rate_hz) and (report is None or "not held" in report)

    resp = probe.request(1, "test: policy")
    assert resp.accepted and "waiting for a chunk planned after this request" in resp.message  # holds until one
    assert waiter(lambda: probe.mode().mode == 2, 3.0)  # HOLD

    chunk_pub = probe.node.create_publisher(ActionChunk, "/tp/action_chunk", reliable(10))
    with probe.lock:
        last = probe.follower[-1][1]
    q = np.asarray(last.position)
    names = tuple(last.name) + ("bhand_spread_vel", "bhand_grasp_vel")
    chunk = ChunkData(stamp_to_s(last.header.stamp), names, np.tile(np.r_[q, 0.0, 0.0], (16, 1)), 0.1, 2, 8)
    chunk_pub.publish(chunk_to_msg(RclpyFactory(), chunk))
    # a chunk alone is not enough: the bridge runs chunks of a policy node that is alive (its status at 10 Hz)
    time.sleep(0.3)
    assert probe.mode().mode == 2
    status_pub = probe.node.create_publisher(PolicyStatus, "/tp/policy_status", reliable(10))
    status = PolicyStatusData(0.0, 0, False, 0, "execute", 0.5, 0.15, 0.05)
    probe.node.create_timer(0.1, lambda: status_pub.publish(policy_status_to_msg(RclpyFactory(), status)))
    assert waiter(lambda: probe.mode().mode == 1, 3.0), probe.mode().reason  # POLICY
    # the policy lives on but sends no more chunks: once its 8 executed rows are used up the bridge holds, saying why
    assert waiter(lambda: probe.mode().mode == 2, 3.0)
    assert probe.mode().reason.startswith("chunk used up"), probe.mode().reason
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


def test_sim_time_graph_policy_mode_and_a_killed_policy_holds(tmp_path, ros_context, spinner, waiter, ros_process,
                                                             tiny_checkpoint):
    """sim_cell, bridge and policy as `ros2 run` processes on sim time (/clock from sim_cell, lockstep): the
    follower at 500 Hz of simulated time with the leader linked throughout, however busy the machine; POLICY
    through /tp/set_mode and the follower moves; the policy killed -> HOLD within 0.5 s, saying why."""
    from rosgraph_msgs.msg import Clock
    from tp_msgs.msg import ActionChunk

    from tp_wam_bridge.cell_spec import load_cell_spec
    from tp_wam_bridge.msgs.convert import stamp_to_s
    from tp_wam_bridge.nodes.ros_qos import reliable

    ckpt = tiny_checkpoint(tmp_path / "ckpt", load_cell_spec("cell_sim"))
    probe = Probe(ros_context, spinner)
    clock, chunks = [0.0], []
    probe.node.create_subscription(Clock, "/clock", lambda m: clock.__setitem__(0, stamp_to_s(m.clock)), 10)
    probe.node.create_subscription(ActionChunk, "/tp/action_chunk", chunks.append, reliable(10))
    port = 15700 + os.getpid() % 200
    ros_process(["ros2", "run", "tp_wam_bridge", "sim_cell", "--ros-args", "-p", "clock:=sim", "-p",
                 "use_sim_time:=true", "-p", f"port:={port}", "-p", "real_time_factor:=0.5"], "sim_cell")
    bridge = ros_process(["ros2", "run", "tp_wam_bridge", "bridge", "--ros-args", "-p", "backend:=sim", "-p",
                          f"sim.port:={port}", "-p", "use_sim_time:=true"], "bridge")
    policy = ros_process(["ros2", "run", "tp_policy_node", "policy", "--ros-args", "-p", f"ckpt:={ckpt}",
                          "-p", "nfe:=2", "-p", "use_sim_time:=true"], "policy")
    assert waiter(lambda: probe.mode() is not None and probe.mode().mode == 0 and probe.mode().leader_linked,
                  90.0), bridge.output()[-3000:]

    # 2 s of simulated time in TELEOP: 500 Hz on the simulated clock, the link never lost
    def stamps():
        with probe.lock:
            return [stamp_to_s(m.header.stamp) for _, m in probe.follower]

    start = stamps()[-1]
    assert waiter(lambda: stamps()[-1] >= start + 2.0, 60.0)
    window = [t for t in stamps() if start < t <= start + 2.0]
    # 1000 nominal; a lockstep wait that times out (0.1 s of wall time) lets the arms step without a cycle
    assert len(window) >= 0.8 * 1000, f"{len(window)} follower states in 2 s of sim time"
    with probe.lock:
        teleop = [m for _, m in probe.arbitration if start <= stamp_to_s(m.header.stamp) <= start + 2.0]
    changes = [m.reason for m in teleop if m.mode != 0 or not m.leader_linked]
    assert len(teleop) >= 10 and not changes, changes

    # POLICY once chunks flow; the follower moves under the policy's chunks
    assert waiter(lambda: len(chunks) >= 3, 90.0), policy.output()[-3000:]
    resp = probe.request(1, "test: policy run")
    assert resp.accepted, resp.message
    assert waiter(lambda: probe.mode().mode == 1, 10.0), probe.mode().reason
    with probe.lock:
        q0 = np.asarray(probe.follower[-1][1].position)
    t_policy = clock[0]
    assert waiter(lambda: clock[0] >= t_policy + 1.0, 30.0)
    assert probe.mode().mode == 1, probe.mode().reason
    with probe.lock:
        moved = max(float(np.max(np.abs(np.asarray(m.position) - q0))) for _, m in probe.follower[-500:])
    assert moved > 1e-3, f"the follower moved {moved:.2e} rad in POLICY"

    # the policy dies while its chunk has executed rows left (receding horizon: up to 0.8 s): its status stops
    # and the bridge holds within 0.5 s, saying why
    policy.signal(signal.SIGKILL)
    t_kill = clock[0]
    assert waiter(lambda: probe.mode().mode == 2, 30.0)
    hold = probe.mode()
    assert hold.reason.startswith("policy node silent"), hold.reason
    held_after_s = stamp_to_s(hold.last_change) - t_kill
    print(f"sim-time graph: follower moved {moved:.3f} rad in POLICY; HOLD {held_after_s:.3f} s after the kill")
    assert 0.0 <= held_after_s <= 0.5, f"HOLD {held_after_s:.3f} s after the kill ({hold.reason})"
    assert policy.proc.wait(10) == -signal.SIGKILL

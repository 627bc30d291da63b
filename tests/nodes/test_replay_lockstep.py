"""tools/replay.py: a demo teleoperated in the simulator, written as a real bag, replayed through the bridge core."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from tp_wam_bridge.config_io import save_yaml
from tp_wam_bridge.control.bridge_core import BridgeCore
from tp_wam_bridge.control.config import BridgeConfig
from tp_wam_bridge.msgs import convert as cv
from tp_wam_bridge.msgs.bags import BagWriter
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import SimCellConfig
from tp_wam_bridge.sim.lockstep import LockstepRunner, RunnerConfig, RunObserver
from tp_wam_bridge.sim.teleoperator import ScriptedTeleoperator, TeleoperatorConfig

TOOL = Path(__file__).resolve().parents[2] / "tools" / "replay.py"
T0 = 1000.0


class _BagObserver(RunObserver):
    """Writes what the cell publishes during teleoperation, like `ros2 bag record` on the cell."""

    def __init__(self, bag: BagWriter, spec, factory):
        self.bag, self.spec, self.f = bag, spec, factory

    def _write(self, topic, t, msg):
        self.bag.write(topic, int(round(t * 1e9)) + 200_000, msg)  # received 0.2 ms after the stamp

    def on_joint_states(self, state):
        s = self.spec
        self._write(s.leader.topic, state.t_s, cv.arrays_to_joint_state(
            self.f, state.t_s, s.leader.joints, state.leader.q_rad, state.leader.dq_rad_s))
        self._write(s.follower.topic, state.t_s, cv.arrays_to_joint_state(
            self.f, state.t_s, s.follower.joints, state.follower.q_rad, state.follower.dq_rad_s))

    def on_hand_command_applied(self, command):
        self._write(self.spec.hand.applied_topic, command.stamp_s, cv.hand_command_to_msg(self.f, command))


@pytest.fixture(scope="module")
def demo_bag(tmp_path_factory, sim_spec, typestore):
    """2.5 s of the scripted operator reaching for the mug, recorded as an MCAP bag."""
    path = tmp_path_factory.mktemp("replay") / "teleop_demo"
    cfg = SimCellConfig(start_time_s=T0)
    cell = SimCell(cfg, sim_spec, seed=2)
    core = BridgeCore(BridgeConfig(), sim_spec, cell.follower_model, cell.leader_model)
    operator = ScriptedTeleoperator(TeleoperatorConfig(), cfg, cell.follower_model, cell.leader_model,
                                    cell.layout, 2, cell.follower.q)
    with BagWriter(path, typestore=typestore) as bag:
        for topic in (sim_spec.leader.topic, sim_spec.follower.topic):
            bag.add_topic(topic, "sensor_msgs/msg/JointState")
        bag.add_topic(sim_spec.hand.applied_topic, "tp_msgs/msg/HandCommand")
        observer = _BagObserver(bag, sim_spec, cv.RosbagsFactory(typestore))
        LockstepRunner(cell, core, operator, [observer], RunnerConfig(max_duration_s=2.5, render_images=False)).run()
    moved = np.abs(cell.follower.q - np.array(cfg.dynamics.follower.initial_q_rad)).max()
    assert moved > 0.05, "the operator hardly moved: the replay test would be trivial"
    return path


def load_tool():
    spec = importlib.util.spec_from_file_location("replay_tool", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_replay_reproduces_the_recorded_follower(demo_bag, tmp_path, capsys):
    tool = load_tool()
    out = tmp_path / "replay.json"
    assert tool.main([str(demo_bag), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "TELEOP" in text and "wam_j7" in text
    report = json.loads(out.read_text())
    tracking = report["tracking"]
    # Same bridge, same simulated arm, the leader replayed: the follower does what it did when recorded.
    assert tracking["total_rms_rad"] < 1e-3 and tracking["samples"] > 900
    assert report["modes"][0]["mode"] == "TELEOP"


def test_replay_exposes_a_changed_bridge(demo_bag, tmp_path, capsys):
    """Softer follower gains than during the recording: the replay shows the follower lagging."""
    base = BridgeConfig()
    soft = dataclasses.replace(base, teleop=dataclasses.replace(
        base.teleop, follower_kp=tuple(0.2 * k for k in base.teleop.follower_kp)))
    path = tmp_path / "soft_bridge.yaml"
    save_yaml(soft, path)
    out = tmp_path / "soft.json"
    assert load_tool().main([str(demo_bag), "--bridge-config", str(path), "--json", str(out)]) == 0
    soft_rms = json.loads(out.read_text())["tracking"]["total_rms_rad"]
    assert soft_rms > 5e-3, soft_rms


def test_replay_names_missing_streams(tmp_path, sim_spec, typestore, capsys):
    path = tmp_path / "no_leader"
    f = cv.RosbagsFactory(typestore)
    with BagWriter(path, typestore=typestore) as bag:
        bag.add_topic(sim_spec.follower.topic, "sensor_msgs/msg/JointState")
        for i in range(10):
            t = T0 + i * 0.002
            bag.write(sim_spec.follower.topic, int(t * 1e9),
                      cv.arrays_to_joint_state(f, t, sim_spec.follower.joints, np.zeros(7)))
    assert load_tool().main([str(path)]) == 2
    assert "no leader topic /leader/joint_states" in capsys.readouterr().err


def test_replay_leaves_out_a_sample_far_from_the_demo(demo_bag, tmp_path, sim_spec, typestore, capsys):
    """A leader and follower sample stamped 0 s (what a node on sim time publishes before the first /clock):
    the replay covers the demo's own stretch, says what it left out, and still reproduces the follower."""
    from tp_policy_node.data.bag_reader import BagSource

    path = tmp_path / "with_outlier"
    f = cv.RosbagsFactory(typestore)
    with BagSource(demo_bag) as src, BagWriter(path, typestore=typestore) as bag:
        for topic in sorted(src.topics):
            bag.add_topic(topic, src.topics[topic].msgtype)
        for topic, joints in ((sim_spec.leader.topic, sim_spec.leader.joints),
                              (sim_spec.follower.topic, sim_spec.follower.joints)):
            bag.write(topic, int(T0 * 1e9) - 1000, cv.arrays_to_joint_state(f, 0.0, joints, np.zeros(len(joints))))
        for raw in src.messages():
            bag.write(raw.topic, raw.log_time_ns, typestore.deserialize_cdr(bytes(raw.data), raw.msgtype))
    out = tmp_path / "replay.json"
    assert load_tool().main([str(path), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "left out 1 leader sample(s) at 0.000..0.000 s" in text, text[:2000]
    tracking = json.loads(out.read_text())["tracking"]
    assert tracking["total_rms_rad"] < 1e-3 and tracking["samples"] > 900

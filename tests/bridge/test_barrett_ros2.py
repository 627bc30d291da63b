"""The barrett_ros2 backend core: Barrett driver messages (rosbags objects, as rclpy's mirror them) <-> cell I/O."""

from __future__ import annotations

import numpy as np
import pytest

from tp_wam_bridge.backends.barrett_ros2 import (
    COMMAND_TYPE,
    BarrettRos2Config,
    BarrettRos2Core,
    command_from_message,
    wam_msgs_typestore,
)
from tp_wam_bridge.cell_io import ArmCommand, CellCommand
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import ChunkData, RosbagsFactory, SetModeRequest, arrays_to_joint_state
from tp_wam_bridge.serve.bridge_params import BridgeNodeParams, bridge_config_for

READY_Q = np.array([0.0, 0.75, 0.0, 1.95, 0.0, 0.44, 0.0])
HAND_NAMES = ("bhand_j11_joint", "bhand_j21_joint", "bhand_j12_joint", "bhand_j22_joint", "bhand_j32_joint",
              "bhand_j13_joint", "bhand_j23_joint", "bhand_j33_joint")


@pytest.fixture(scope="module")
def factory():
    return RosbagsFactory(wam_msgs_typestore())


def driver_joint_states(factory, t, q, hand=(0.3, -0.3, 1.0, 1.1, 1.2, 0.4, 0.4, 0.4), velocity=False):
    names = [f"q{i}" for i in range(1, 8)] + list(HAND_NAMES)
    pos = np.concatenate([q, hand])
    # The driver publishes positions and efforts only; shuffle the order to prove joints are matched by name.
    order = np.random.default_rng(int(t * 1000)).permutation(len(names))
    return arrays_to_joint_state(factory, t, [names[i] for i in order], pos[order],
                                 np.zeros(len(names))[order] if velocity else None, np.arange(15.0)[order])


def test_joint_states_become_a_cell_state(factory):
    core = BarrettRos2Core()
    core.on_joint_states(driver_joint_states(factory, 1.0, READY_Q), receive_t_s=100.0)
    core.on_joint_states(driver_joint_states(factory, 1.002, READY_Q + 0.002), receive_t_s=100.002)
    st = core.state(100.003)
    np.testing.assert_allclose(st.follower.q_rad, READY_Q + 0.002)
    np.testing.assert_allclose(st.follower.tau_nm, np.arange(7.0))
    assert st.follower.stamp_s == 100.002
    assert np.all(st.follower.dq_rad_s > 0)  # differentiated (no velocity in /joint_states)
    np.testing.assert_allclose(st.hand.q_rad, [0.3, 1.0, 1.1, 1.2])  # spread, f1, f2, f3 (suffix '_joint' ok)
    assert st.leader.stamp_s == -np.inf  # no leader on this driver: never fresh
    # /wam/jointVelocity, when it comes, is used instead.
    vel = arrays_to_joint_state(factory, 1.003, [f"q{i}" for i in range(1, 8)], np.zeros(7), np.full(7, 0.5))
    core.on_joint_velocity(vel, 100.003)
    core.on_joint_states(driver_joint_states(factory, 1.004, READY_Q + 0.004), receive_t_s=100.004)
    np.testing.assert_allclose(core.state(100.004).follower.dq_rad_s, 0.5)


def test_bad_joint_states_are_refused(factory):
    core = BarrettRos2Core()
    msg = arrays_to_joint_state(factory, 1.0, ["q1", "q2"], np.zeros(2))
    core.on_joint_states(msg, 1.0)
    assert core.state(1.0) is None and core.refused == 1 and "lacks arm joint 'q3'" in core.last_error


def test_commands_become_rt_joint_positions(factory):
    store = wam_msgs_typestore()
    core = BarrettRos2Core(BarrettRos2Config(rate_limit_rad_s=0.7))
    core.on_joint_states(driver_joint_states(factory, 1.0, READY_Q), receive_t_s=5.0)
    state = core.state(5.0)
    target = READY_Q + 0.01
    msg = core.command_message(factory, CellCommand(ArmCommand(q_ref_rad=target), ArmCommand()), state, 5.002)
    assert msg.__msgtype__ == COMMAND_TYPE
    raw = store.serialize_cdr(msg, COMMAND_TYPE)  # the definition is a valid ROS 2 message
    stamp, joints, rates = command_from_message(store.deserialize_cdr(raw, COMMAND_TYPE))
    assert stamp == pytest.approx(5.002)
    np.testing.assert_array_equal(joints, target)
    np.testing.assert_array_equal(rates, np.full(7, 0.7))
    # No (or a non-finite) target holds the measured position.
    hold = core.command_message(factory, CellCommand(ArmCommand(q_ref_rad=np.full(7, np.nan)), ArmCommand()),
                                state, 5.004)
    np.testing.assert_array_equal(np.asarray(hold.joint_states), READY_Q)


def test_bridge_runs_policy_on_the_driver_interface(factory, make_core):
    """The bridge core on this backend: no leader (no TELEOP), POLICY streams targets, a used-up chunk holds."""
    core_io = BarrettRos2Core()
    bridge = make_core(bridge_config_for(BridgeNodeParams(backend="barrett_ros2")))
    assert not any(bridge.config.executor.ki) and not bridge.config.executor.inertia_feedforward  # position-only
    q = READY_Q.copy()
    t = 0.0
    targets = []
    for k in range(600):
        t = k * 0.002
        core_io.on_joint_states(driver_joint_states(factory, t, q), receive_t_s=t)
        state = core_io.state(t)
        if k % 50 == 0:
            bridge.on_policy_status(t)  # the policy node lives on; it sends one chunk only
        if k == 10:
            bridge.request_mode(SetModeRequest(Mode.POLICY, reason="test"))
            rows = np.tile(READY_Q + np.array([0.05, 0, 0, 0, 0, 0, 0]), (16, 1))
            bridge.on_chunk(ChunkData(t, tuple(f"wam_j{i}" for i in range(1, 8)), rows, 0.1, 2, 8, 1, 0.02))
        cmd = bridge.control(state)
        joints, _ = core_io.command_fields(cmd, state)
        targets.append(joints)
        q = joints  # the driver reaches its targets (rate-limited in reality)
    assert not bridge.arbitration_state().leader_linked
    modes = [c.mode for c in bridge.mode_history()]
    assert modes == [Mode.POLICY, Mode.HOLD]  # ran the chunk, then held when its executed rows were used up
    assert bridge.mode_history()[-1].reason.startswith("chunk used up")
    targets = np.array(targets)
    assert targets[:, 0].max() == pytest.approx(0.05, abs=1e-3)
    assert np.max(np.abs(np.diff(targets, axis=0))) < 0.01

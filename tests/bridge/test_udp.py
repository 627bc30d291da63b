"""The UDP backend and its reference server, over real sockets on 127.0.0.1."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from tp_wam_bridge.backends import udp_protocol as proto
from tp_wam_bridge.backends.base import BackendError
from tp_wam_bridge.backends.udp import UdpBackend, UdpBackendConfig
from tp_wam_bridge.backends.udp_server import UdpReferenceServer
from tp_wam_bridge.cell_io import ArmCommand, ArmState, CellCommand, HandState
from tp_wam_bridge.control.bridge_core import BridgeCore
from tp_wam_bridge.control.config import BridgeConfig
from tp_wam_bridge.control.loop import ControlLoop
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import HandCommandData
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import SimCellConfig

LOOPBACK = "127.0.0.1"


@pytest.fixture()
def cell(sim_spec):
    return SimCell(SimCellConfig(), sim_spec, seed=0)


def test_datagrams_round_trip():
    rng = np.random.default_rng(0)
    f = ArmState(1.0, rng.normal(size=7), rng.normal(size=7), rng.normal(size=7))
    ld = ArmState(1.0, rng.normal(size=7), rng.normal(size=7), rng.normal(size=7))
    h = HandState(1.0, rng.normal(size=4), rng.normal(size=4))
    msg = proto.decode_state(proto.encode_state(42, 123456789, 41, f, ld, h))
    assert (msg.header.sequence, msg.header.stamp_ns, msg.header.ack) == (42, 123456789, 41)
    assert msg.flags == proto.FOLLOWER_VALID | proto.LEADER_VALID | proto.HAND_VALID
    for a, b in ((msg.follower_q, f.q_rad), (msg.leader_tau, ld.tau_nm), (msg.hand_dq, h.dq_rad_s)):
        np.testing.assert_array_equal(a, b)
    cmd = CellCommand(ArmCommand(tau_nm=np.ones(7), q_ref_rad=np.arange(7.0), kp=np.full(7, 3.0)),
                      ArmCommand(tau_nm=np.zeros(7), gravity_comp=False), HandCommandData(0.0, 0.25, -0.5))
    back = proto.decode_command(proto.encode_command(7, 99, 42, cmd)).command
    np.testing.assert_array_equal(back.follower.q_ref_rad, np.arange(7.0))
    assert back.follower.dq_ref_rad_s is None and back.follower.kd is None and back.follower.gravity_comp
    assert back.leader.q_ref_rad is None and not back.leader.gravity_comp
    assert (back.hand.spread_velocity_rad_s, back.hand.grasp_velocity_rad_s) == (0.25, -0.5)


def test_corrupt_and_foreign_datagrams_are_refused():
    good = bytearray(proto.encode_hello(1, 0))
    bad = bytearray(good)
    bad[10] ^= 0xFF
    with pytest.raises(proto.ProtocolError, match="CRC"):
        proto.decode_header(bytes(bad))
    other = proto.HEADER.pack(b"TPWB", 2, proto.KIND_STATE, 1, 0, 0)
    with pytest.raises(proto.ProtocolError, match="version 2"):
        proto.decode_header(proto._seal(other))
    with pytest.raises(proto.ProtocolError, match="shorter"):
        proto.decode_header(b"TPWB")
    with pytest.raises(proto.ProtocolError, match="expected a STATE"):
        proto.decode_state(bytes(good))


def test_newest_command_wins_at_the_server(cell):
    server = UdpReferenceServer(cell, LOOPBACK, 0, command_timeout_s=1.0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind((LOOPBACK, 0))
    try:
        q = cell.state().follower.q_rad
        newer = CellCommand(ArmCommand(q_ref_rad=q + 0.05), ArmCommand(), None)
        older = CellCommand(ArmCommand(q_ref_rad=q - 0.05), ArmCommand(), None)
        tx.sendto(proto.encode_command(10, 0, 0, newer), server.address)
        tx.sendto(proto.encode_command(5, 0, 0, older), server.address)  # arrives later, is older
        tx.sendto(b"garbage", server.address)
        time.sleep(0.05)
        for _ in range(200):
            server.serve_cycle()
        assert server.counters.dropped_old == 1 and server.counters.dropped_bad == 1
        assert np.all(cell.follower.q - q > 0.03)  # it went to the newer command's target
        # The server streams its state to the sender of the newest command.
        tx.settimeout(1.0)
        msg = proto.decode_state(tx.recvfrom(proto.MAX_DATAGRAM)[0])
        assert msg.header.ack == 10
    finally:
        tx.close()
        server.close()


def test_server_holds_when_commands_stop(cell):
    server = UdpReferenceServer(cell, LOOPBACK, 0, command_timeout_s=0.02,
                                external_torque=lambda t: np.array([0, 0, 0, 0, 0, 0, 0.0]))
    backend = UdpBackend(UdpBackendConfig(server_port=server.address[1], connect_timeout_s=1.0))
    server.start()
    try:
        backend.open()
        q0 = backend.read().follower.q_rad.copy()
        time.sleep(0.2)  # no commands at all: the server holds
        state = backend.read()
        assert backend.last_flags & proto.COMMAND_TIMEOUT and backend.counters.server_holding > 10
        assert np.max(np.abs(state.follower.q_rad - q0)) < 0.01
    finally:
        backend.close()
        server.close()


def test_no_server_no_backend():
    with pytest.raises(BackendError, match="no STATE"):
        UdpBackend(UdpBackendConfig(server_port=9, connect_timeout_s=0.2)).open()


def test_client_keeps_the_newest_state():
    rx = UdpBackend(UdpBackendConfig(server_port=9))
    fake_server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fake_server.bind((LOOPBACK, 0))
    rx.server = fake_server.getsockname()
    rx.config = UdpBackendConfig(server_port=rx.server[1], connect_timeout_s=1.0)
    try:
        arm = ArmState(0.0, np.full(7, 3.0), np.zeros(7), np.zeros(7))
        hand = HandState(0.0, np.zeros(4), np.zeros(4))
        import threading

        def serve():
            data, addr = fake_server.recvfrom(proto.MAX_DATAGRAM)  # the HELLO
            assert proto.decode_header(data).kind == proto.KIND_HELLO
            fake_server.sendto(proto.encode_state(3, 0, 0, arm, arm, hand), addr)
            old = ArmState(0.0, np.full(7, 2.0), np.zeros(7), np.zeros(7))
            fake_server.sendto(proto.encode_state(2, 0, 0, old, old, hand), addr)

        th = threading.Thread(target=serve)
        th.start()
        rx.open()
        th.join(2.0)
        time.sleep(0.05)
        state = rx.read()
        np.testing.assert_array_equal(state.follower.q_rad, np.full(7, 3.0))
        assert rx.counters.dropped_old == 1 and rx.counters.accepted == 1
        stamp = state.follower.stamp_s
        time.sleep(0.01)
        assert rx.read().follower.stamp_s == stamp  # nothing new: the stamp does not advance
    finally:
        rx.close()
        fake_server.close()


def test_bridge_over_udp_teleop_and_server_loss(cell, sim_spec, wait_until):
    """Real time, real sockets: the operator's push on the leader moves the follower through the UDP path;
    when the server dies the bridge sees a stale follower and holds."""
    push = np.zeros(7)
    server = UdpReferenceServer(cell, LOOPBACK, 0, command_timeout_s=0.05, external_torque=lambda t: push)
    backend = UdpBackend(UdpBackendConfig(server_port=server.address[1], connect_timeout_s=1.0))
    core = BridgeCore(BridgeConfig(), sim_spec, cell.follower_model, cell.leader_model)
    loop = ControlLoop(backend, core, 0.002)
    server.start()
    try:
        backend.open()
        loop.start()
        assert wait_until(lambda: core.mode == Mode.TELEOP, 5.0), core.arbitration_state().reason
        q_start = cell.follower.q.copy()
        push[0] = 4.0
        wait_until(lambda: cell.follower.q[0] - q_start[0] > 0.06, 5.0)  # ~0.6 s on an idle machine
        push[0] = 0.0
        wait_until(lambda: abs(cell.follower.q[0] - cell.leader.q[0]) < 0.01, 3.0)
        assert loop.error is None
        moved = cell.follower.q[0] - q_start[0]
        assert moved > 0.05, f"the follower did not follow the leader over UDP (moved {moved:.3f} rad)"
        assert abs(cell.follower.q[0] - cell.leader.q[0]) < 0.03
        assert wait_until(lambda: backend.counters.accepted > 300, 5.0), backend.counters
        assert backend.counters.dropped_bad == 0
        server.stop()  # the real-time server goes away
        wait_until(lambda: core.status().mode == Mode.HOLD and not core.status().follower_fresh, 3.0)
        status = core.status()
        assert status.mode == Mode.HOLD and not status.leader_linked and not status.follower_fresh
    finally:
        loop.stop()
        backend.close()
        server.close()

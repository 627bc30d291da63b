"""BarrettHand: the serial client against the simulated hand on a real pseudo-terminal, and the driver thread."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tp_wam_bridge.hand.bh8_client import BH8Client
from tp_wam_bridge.hand.bh8_driver import BH8HandDriver
from tp_wam_bridge.hand.bh8_protocol import (
    BH8Disconnected,
    BH8Error,
    BH8Timeout,
    HandCalibration,
    RealTimeFormat,
    format_command,
    parse_reply,
)
from tp_wam_bridge.hand.sim_hand import ERR_ARGUMENT, ERR_NOT_INITIALIZED, ERR_UNKNOWN, SimulatedBH8
from tp_wam_bridge.msgs.convert import HandCommandData


@pytest.fixture()
def hand():
    sim = SimulatedBH8()
    yield sim
    sim.disconnect()


@pytest.fixture()
def client(hand):
    c = BH8Client(hand.port, timeout_s=0.3)
    c.open()
    yield c
    c.close()


def test_supervisory_round_trips(hand, client):
    client.initialize()
    assert hand.commands[-1] == "HI"
    assert client.get_property("P") == [0, 0, 0, 0]
    client.move("2", 4000)
    client.step_close("S", 300)
    assert client.get_property("P") == [0, 4000, 0, 300]
    client.close_grasp()
    assert client.get_property("P", prefix="G") == [17800, 17800, 17800]
    client.open_grasp()
    client.set_property("MV", 50, prefix="13")
    assert client.get_property("MV") == [50, 100, 50, 100]
    client.set_global("TEMP", 41)
    assert client.get_global("TEMP") == 41
    assert hand.commands[-2:] == ["PSET TEMP 41", "PGET TEMP"]


def test_err_replies_are_raised_with_their_code(hand, client):
    with pytest.raises(BH8Error) as exc:
        client.close_grasp()  # before HI
    assert exc.value.code == ERR_NOT_INITIALIZED and exc.value.command == "GC"
    client.initialize()
    with pytest.raises(BH8Error) as exc:
        client.command("SPIN")
    assert exc.value.code == ERR_UNKNOWN
    with pytest.raises(BH8Error) as exc:
        client.command("1M far")
    assert exc.value.code == ERR_ARGUMENT
    hand.fail_next = 7
    with pytest.raises(BH8Error, match="ERR 7"):
        client.get_property("P")
    assert client.get_property("P") == [0, 0, 0, 0]  # the line is usable after an error


def test_silent_hand_times_out(hand, client):
    client.initialize()
    hand.silent = True
    t0 = time.monotonic()
    with pytest.raises(BH8Timeout, match="within 0.30 s"):
        client.get_property("P")
    assert 0.28 < time.monotonic() - t0 < 1.0


def test_disconnected_port(hand, client):
    client.initialize()
    hand.disconnect()
    with pytest.raises(BH8Disconnected):
        client.get_property("P")
    with pytest.raises(BH8Disconnected, match="cannot open"):
        BH8Client("/dev/does-not-exist-bh8").open()


def test_realtime_velocity_moves_the_fingers(hand, client):
    client.initialize()
    client.enter_realtime()
    assert hand.realtime and hand.properties["1"]["LCV"] == 1 and hand.properties["S"]["LFAP"] == 1
    t_end = time.monotonic() + 0.3
    pos = None
    while time.monotonic() < t_end:
        pos = client.exchange(np.array([3000.0, 3000.0, 3000.0, 1000.0]))
        time.sleep(0.005)
    assert np.all(pos[:3] > 500) and 100 < pos[3] < pos[0]  # moved, the spread slower
    client.exit_realtime()
    assert not hand.realtime
    assert client.get_property("P")[0] > 500


def test_protocol_helpers():
    assert format_command("FGET", "123S", "P") == b"123SFGET P\r"
    with pytest.raises(ValueError):
        format_command("M\r", "1")
    assert parse_reply("1FGET P", b"1FGET P\r\n1234\r\n=> ") == "1234"
    with pytest.raises(BH8Error) as exc:
        parse_reply("HI", b"HI\r\nERR 12\r\n=> ")
    assert exc.value.code == 12
    fmt = RealTimeFormat()
    np.testing.assert_allclose(fmt.decode_control(fmt.encode_control(np.array([2000.0, -3000.0, 0.0, 12700.0]))),
                               [2000.0, -3000.0, 0.0, 12700.0])
    np.testing.assert_array_equal(fmt.decode_feedback(fmt.encode_feedback(np.array([1.0, 17800.0, 0.0, 3150.0]))),
                                  [1.0, 17800.0, 0.0, 3150.0])


def test_driver_never_blocks_the_loop_and_tracks_the_hand():
    sim = SimulatedBH8(emulate_baud=True)  # 9600 baud: one RealTime exchange takes ~15 ms on the line
    driver = BH8HandDriver(lambda: BH8Client(sim.port, timeout_s=0.5))
    driver.start()
    try:
        deadline = time.monotonic() + 5.0
        while not driver.status().connected and time.monotonic() < deadline:
            time.sleep(0.01)
        assert driver.status().connected
        waits = []
        t_end = time.monotonic() + 0.6
        while time.monotonic() < t_end:  # a 500 Hz loop
            t0 = time.perf_counter()
            driver.command_velocity(HandCommandData(0.0, 0.3, 1.0))
            driver.state()
            waits.append(time.perf_counter() - t0)
            time.sleep(0.002)
        # One exchange takes ~15 ms on the line; a loop that waited for it would wait on most calls. A shared,
        # busy machine still preempts a call now and then, so the test reads the typical wait, not the worst.
        p90 = float(np.percentile(waits, 90))
        assert p90 < 0.005 and len(waits) >= 10, f"the loop waited {p90 * 1e3:.2f} ms (90th percentile) on the hand"
        st = driver.state()
        assert st is not None and driver.status().exchanges > 10
        assert time.time() - st.stamp_s < 0.1
        assert st.q_rad[1] > 0.1 and st.q_rad[0] > 0.02  # fingers closing, spread opening
        assert st.dq_rad_s[1] > 0.3
        np.testing.assert_allclose(st.q_rad[1:], st.q_rad[1], atol=0.02)  # grasp drives all three fingers
        # The line goes away: the driver says so, its state goes stale, the loop still does not block.
        sim.disconnect()
        time.sleep(0.3)
        status = driver.status()
        assert not status.connected and status.errors >= 1 and "Disconnected" in status.last_error
        stale = driver.state().stamp_s
        t0 = time.perf_counter()
        driver.command_velocity(HandCommandData(0.0, 0.0, 0.0))
        assert time.perf_counter() - t0 < 0.05  # a call that waited on the reconnect would take its 0.5 s timeout
        time.sleep(0.1)
        assert driver.state().stamp_s == stale
    finally:
        driver.stop()


def test_calibration_round_numbers():
    cal = HandCalibration()
    np.testing.assert_allclose(cal.max_counts() / cal.counts_per_rad(), [2.443, 2.443, 2.443, 3.14159])

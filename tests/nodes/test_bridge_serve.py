"""Bridge node cores: what is published each cycle, the publisher hand-over, parameters and backends."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from tp_wam_bridge.cell_io import ArmState, CellState, HandState
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.control.bridge_core import BridgeCore
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import ArbitrationData, SetModeRequest
from tp_wam_bridge.serve.bridge_params import (
    BridgeNodeParams,
    arm_models,
    bridge_config_for,
    make_backend,
    wrist_axes,
)
from tp_wam_bridge.serve.params import params_from_values
from tp_wam_bridge.serve.schedule import BridgeSchedule, PublishQueue, RateSchedule


def state(t, follower_stamp=None, leader_stamp=None, hand_stamp=None):
    z = np.zeros(7)
    return CellState(t, ArmState(t if follower_stamp is None else follower_stamp, z, z),
                     ArmState(t if leader_stamp is None else leader_stamp, z, z),
                     HandState(t if hand_stamp is None else hand_stamp, np.zeros(4), np.zeros(4)))


def arb(t, mode=Mode.TELEOP, reason="teleop"):
    return ArbitrationData(t, mode, mode, reason, 0.0, leader_linked=True)


def test_rate_schedule_keeps_phase_and_skips():
    r = RateSchedule(10.0)
    hits = [t for t in np.arange(0, 0.999, 0.002) if r.due(float(t))]
    assert len(hits) == 10 and hits[1] == pytest.approx(0.1)
    r2 = RateSchedule(10.0)
    assert r2.due(0.0) and not r2.due(0.05) and r2.due(0.35) and not r2.due(0.38) and r2.due(0.4)


def test_schedule_publishes_at_the_spec_rates(sim_spec):
    sched = BridgeSchedule(sim_spec)
    counts = dict.fromkeys(("follower", "leader", "hand", "applied", "arbitration"), 0)
    for k in range(500):  # one second at 500 Hz
        t = 1000.0 + k * 0.002
        due = sched.due(state(t), arb(t))
        for name in counts:
            counts[name] += getattr(due, name)
    assert counts["follower"] == counts["leader"] == 500
    assert counts["hand"] == 50 and counts["applied"] == 50  # cell_sim: 50 Hz
    assert counts["arbitration"] == 10


def test_schedule_skips_stale_states_and_reports_mode_changes_at_once(sim_spec):
    sched = BridgeSchedule(sim_spec)
    assert sched.due(state(1.0), arb(1.0)).follower
    # the backend delivered nothing new: the same stamps are not published again
    again = sched.due(state(1.002, follower_stamp=1.0, leader_stamp=1.0), arb(1.002))
    assert not again.follower and not again.leader
    assert not sched.due(state(1.004), arb(1.004)).arbitration
    changed = sched.due(state(1.006), arb(1.006, Mode.HOLD, "chunk stale"))
    assert changed.arbitration


def test_publish_queue_hands_over_in_order_and_drops_oldest_when_full():
    got, gate, publishing = [], threading.Event(), threading.Event()

    def publish(item):
        publishing.set()
        gate.wait(5.0)
        got.append(item)

    q = PublishQueue(publish, capacity=100)
    q.start()
    # The publisher thread takes whatever is queued as one batch: wait until it holds item 0 alone, so that
    # the drop count does not depend on when the scheduler switches threads.
    q.put(0)
    assert publishing.wait(5.0)
    for i in range(1, 250):
        q.put(i)
    gate.set()
    q.stop()
    assert q.dropped == 249 - 100 and got == [0, *range(150, 250)]
    assert q.published == len(got) == 250 - q.dropped


def test_publish_queue_survives_a_failing_publish():
    errors = []
    q = PublishQueue(lambda item: 1 / item, on_error=errors.append)
    q.start()
    for item in (1, 0, 2):
        q.put(item)
    q.stop()
    assert q.published == 2 and q.errors == 1 and isinstance(errors[0], ZeroDivisionError)


def test_bridge_parameters(sim_spec):
    p = params_from_values(BridgeNodeParams, {})
    assert (p.backend, p.sim.link, p.sim.host, p.udp.host, p.udp.local_host) == (
        "sim", "udp", "127.0.0.1", "127.0.0.1", "127.0.0.1")
    assert bridge_config_for(params_from_values(BridgeNodeParams, {"initial_mode": "HOLD"})).arbitration.initial_mode \
        == "HOLD"
    with pytest.raises(ConfigError, match="backend"):
        params_from_values(BridgeNodeParams, {"backend": "ethercat"})
    with pytest.raises(ConfigError, match="udp.port: 70000 is above the maximum 65535"):
        params_from_values(BridgeNodeParams, {"udp.port": 70000})
    assert wrist_axes(params_from_values(BridgeNodeParams, {"leader_wrist_axes": "z, -y, x"})) == ("z", "-y", "x")
    with pytest.raises(ConfigError, match="leader_wrist_axes"):
        wrist_axes(params_from_values(BridgeNodeParams, {"leader_wrist_axes": "z,q"}))
    with pytest.raises(ConfigError, match="hand.port: the local simulated cell has its own"):
        make_backend(params_from_values(BridgeNodeParams, {"sim.link": "local", "hand.port": "/dev/ttyUSB0"}),
                     sim_spec)
    with pytest.raises(ConfigError, match="config: .*cannot read file"):
        bridge_config_for(params_from_values(BridgeNodeParams, {"config": "/nonexistent/bridge.yaml"}))


def test_local_sim_backend_runs_the_bridge_core(sim_spec):
    from tp_wam_bridge.control.loop import ControlLoop

    p = params_from_values(BridgeNodeParams, {"sim.link": "local"})
    setup = make_backend(p, sim_spec)
    core = BridgeCore(bridge_config_for(p), sim_spec, *arm_models(p, sim_spec, setup.cell))
    setup.backend.open()
    loop = ControlLoop(setup.backend, core, core.period_s)
    t0 = setup.cell.t_s
    assert abs(t0 - time.time()) < 5.0  # simulated time starts at the wall clock
    loop.run_lockstep(250)
    assert setup.cell.t_s == pytest.approx(t0 + 0.5)
    assert core.mode == Mode.TELEOP and core.arbitration_state().leader_linked
    # POLICY without any chunk: the bridge holds until a fresh chunk arrives, and says so
    resp = core.request_mode(SetModeRequest(Mode.POLICY, reason="test"))
    loop.run_lockstep(50)
    assert resp.message and core.mode == Mode.HOLD
    assert "chunk" in core.arbitration_state().reason
    setup.close()

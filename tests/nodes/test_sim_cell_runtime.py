"""The sim_cell node's runtime: the real bridge core over UDP on 127.0.0.1, cameras, the three clocks."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.control.bridge_core import BridgeCore
from tp_wam_bridge.control.loop import ControlLoop
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.serve.bridge_params import BridgeNodeParams, arm_models, bridge_config_for, make_backend
from tp_wam_bridge.serve.params import params_from_values
from tp_wam_bridge.serve.sim_cell import LeaderTrack, SimCellNodeParams, SimCellRuntime


def test_the_bridge_runs_against_the_simulated_cell_over_udp(sim_spec, wait_until):
    frames = []
    runtime = SimCellRuntime(params_from_values(SimCellNodeParams, {"port": 0}), sim_spec,
                             on_image=lambda cam, stamp, rgb: frames.append((cam, stamp, rgb.shape)))
    assert runtime.address[0] == "127.0.0.1"
    runtime.start()
    bridge = params_from_values(BridgeNodeParams, {"backend": "sim", "sim.port": runtime.address[1]})
    setup = make_backend(bridge, sim_spec)  # the bridge node's own backend choice
    core = BridgeCore(bridge_config_for(bridge), sim_spec, *arm_models(bridge, sim_spec))
    try:
        setup.backend.open()
        loop = ControlLoop(setup.backend, core, core.period_s)
        loop.start()
        linked = wait_until(lambda: core.mode == Mode.TELEOP, 3.0)
        # wait for the work, not for a fixed time: a busy 2-core CI machine ran 89 cycles in 0.5 s once
        ran = wait_until(lambda: loop.cycles > 100 and runtime.server.counters.commands > 100
                         and min(sum(f[0] == cam for f in frames) for cam in ("front", "wrist")) >= 10, 20.0)
        loop.stop()
    finally:
        runtime.stop()
        setup.close()
    assert linked and core.arbitration_state().leader_linked
    assert ran, (loop.cycles, runtime.server.counters.commands, len(frames))
    for cam in ("front", "wrist"):
        mine = [f for f in frames if f[0] == cam]
        assert len(mine) >= 10 and mine[0][2] == (240, 320, 3)
        stamps = [f[1] for f in mine]
        assert all(b > a for a, b in zip(stamps, stamps[1:])) and abs(stamps[-1] - time.time()) < 2.0


def test_sim_clock_runs_at_the_real_time_factor_and_ticks_clock(sim_spec):
    ticks = []
    p = params_from_values(SimCellNodeParams, {"port": 0, "clock": "sim", "real_time_factor": 2.0,
                                               "cameras": False, "clock_rate_hz": 100.0})
    runtime = SimCellRuntime(p, sim_spec, on_clock=ticks.append)
    t0 = runtime.t_s
    runtime.start()
    time.sleep(0.5)
    runtime.stop()
    advanced = runtime.t_s - t0
    assert 0.5 < advanced <= 1.05, advanced  # 2x real time, less if the shared machine is busy
    assert ticks and abs(len(ticks) - advanced * 100) <= 2
    assert all(b - a == pytest.approx(0.01, abs=0.0025) for a, b in zip(ticks, ticks[1:]))


def test_follow_clock_with_a_recorded_leader(sim_spec, wait_until):
    T0 = 5000.0
    clock = {"now": 0.0}
    p = params_from_values(SimCellNodeParams, {"port": 0, "clock": "follow", "leader": "recorded",
                                               "cameras": False})
    runtime = SimCellRuntime(p, sim_spec, ros_now=lambda: clock["now"])
    ready = np.array([0.0, 0.75, 0.0, 1.95, 0.0, 0.44, 0.0])
    ts = T0 + np.arange(0, 1.0, 0.002)
    for t in ts:
        runtime.leader_track.push(t, ready + 0.2 * np.sin(2 * (t - T0)) * (np.arange(7) < 4))
    runtime.follower_start = ready + 0.01
    runtime.start()
    try:
        time.sleep(0.1)
        assert runtime.started_s is None  # no clock yet: nothing moves
        clock["now"] = T0 + 0.3
        assert wait_until(lambda: runtime.t_s >= T0 + 0.298, 5.0)
        time.sleep(0.05)
        assert runtime.t_s <= T0 + 0.3 + 1e-9  # it never runs ahead of the followed clock
        expect = ready + 0.2 * np.sin(2 * (runtime.t_s - T0)) * (np.arange(7) < 4)
        np.testing.assert_allclose(runtime.cell.leader.q, expect, atol=1e-6)
        # no bridge connected: the server holds the follower where the recording starts
        np.testing.assert_allclose(runtime.cell.follower.q, ready + 0.01, atol=0.01)
    finally:
        runtime.stop()


def test_leader_track_interpolates_and_refuses_bad_samples():
    track = LeaderTrack(2)
    assert track.at(0.0) is None
    assert track.push(1.0, [0.0, 1.0]) and track.push(2.0, [1.0, 3.0])
    q, dq = track.at(1.5)
    np.testing.assert_allclose(q, [0.5, 2.0])
    np.testing.assert_allclose(dq, [1.0, 2.0])
    np.testing.assert_allclose(track.at(5.0)[0], [1.0, 3.0])  # held after the newest sample
    assert not track.push(1.5, [0.0, 0.0]) and not track.push(3.0, [np.nan, 0.0]) and track.refused == 2


def test_sim_cell_parameters():
    with pytest.raises(ConfigError, match="operator: a recorded leader and a scripted operator"):
        params_from_values(SimCellNodeParams, {"leader": "recorded", "operator": "ph"})
    with pytest.raises(ConfigError, match="clock"):
        params_from_values(SimCellNodeParams, {"clock": "gps"})
    p = params_from_values(SimCellNodeParams, {})
    assert (p.host, p.clock, p.real_time_factor, p.cameras) == ("127.0.0.1", "wall", 1.0, True)


def test_sim_cell_publishes_the_true_scene_state_at_the_spec_rate(sim_spec):
    """The sim_cell node's /sim/scene_state (privileged): 50 Hz on the sim clock, the spec's names, the scene's
    values (no operator: the mug stands where the seed put it)."""
    scenes = []
    p = params_from_values(SimCellNodeParams, {"port": 0, "clock": "sim", "real_time_factor": 2.0,
                                               "cameras": False, "seed": 3})
    runtime = SimCellRuntime(p, sim_spec, on_scene_state=lambda stamp, scene: scenes.append((stamp, scene)))
    t0 = runtime.t_s
    runtime.start()
    time.sleep(0.5)
    runtime.stop()
    advanced = runtime.t_s - t0
    assert sim_spec.scene is not None and abs(len(scenes) - advanced * sim_spec.scene.rate_hz) <= 2
    stamps = [s for s, _ in scenes]
    assert all(b - a == pytest.approx(0.02, abs=0.0025) for a, b in zip(stamps, stamps[1:]))
    names, values = scenes[-1][1].names, scenes[-1][1].values
    assert names == sim_spec.scene.joints
    layout = runtime.cell.layout
    np.testing.assert_allclose([values[names.index("mug_x")], values[names.index("mug_y")]], layout.mug_xy_m)
    assert values[names.index("mug_up_z")] == pytest.approx(1.0)


def test_on_sim_time_the_bridge_is_stepped_by_the_cells_states_in_lockstep(sim_spec, wait_until):
    """clock sim + the bridge's sim-time backend (the launch's use_sim_time:=true): every state of the simulated
    cell is answered before the next step (no lockstep wait times out, none skipped), and the bridge sees each
    state at its simulated time, 2 ms apart, however slow the loop is in wall time."""
    p = params_from_values(SimCellNodeParams, {"port": 0, "clock": "sim", "cameras": False, "lockstep_timeout_s": 1.0})
    runtime = SimCellRuntime(p, sim_spec)
    runtime.start()
    bridge = params_from_values(BridgeNodeParams, {"backend": "sim", "sim.port": runtime.address[1]})
    setup = make_backend(bridge, sim_spec, sim_time=True)
    assert setup.stepped and setup.backend.config.stamp_from_server
    core = BridgeCore(bridge_config_for(bridge), sim_spec, *arm_models(bridge, sim_spec))
    stamps = []
    slow = {"s": 0.0}

    def on_cycle(state, command):
        stamps.append(state.t_s)
        time.sleep(slow["s"])  # a loaded machine: the cell waits for the answer instead of stepping on

    try:
        setup.backend.open()
        loop = ControlLoop(setup.backend, core, core.period_s, on_cycle=on_cycle,
                           wait_for_state=setup.backend.wait_for_state)
        loop.start()
        assert wait_until(lambda: len(stamps) > 200, 20.0)
        slow["s"] = 0.004  # twice the control period in wall time
        n = len(stamps)
        assert wait_until(lambda: len(stamps) > n + 100, 20.0)
        timeouts = runtime.server.counters.lockstep_timeouts  # before the loop stops answering
        loop.stop()
    finally:
        runtime.stop()
        setup.close()
    gaps = np.diff(stamps[5:])
    np.testing.assert_allclose(gaps, 0.002, atol=1e-6)  # every simulated state, in order, at its own time
    assert timeouts == 0
    assert core.mode == Mode.TELEOP and core.arbitration_state().leader_linked
    assert abs(stamps[-1] - runtime.t_s) < 0.01  # the simulated clock, not the wall clock or the loop's


def test_the_cell_publishes_the_task_verdict_of_the_evaluations_judge(sim_spec):
    """/sim/task_status: the task judge (sim/task_judge.py, the evaluation's) at 10 Hz of simulated time and on
    every change; nobody acts, so the mug stays on the table and the episode does not end."""
    statuses = []
    p = params_from_values(SimCellNodeParams, {"port": 0, "clock": "sim", "real_time_factor": 2.0, "cameras": False,
                                               "seed": 4, "task": "place"})
    runtime = SimCellRuntime(p, sim_spec, on_task_status=statuses.append)
    runtime.start()
    time.sleep(0.5)
    runtime.stop()
    assert len(statuses) >= 3
    stamps = [s.stamp_s for s in statuses]
    assert all(b - a == pytest.approx(0.1, abs=0.003) for a, b in zip(stamps, stamps[1:]))
    last = statuses[-1]
    assert (last.task, last.seed, last.phase, last.mug_state) == ("place", 4, "none", "on_table")
    assert not last.done and not last.success and last.end_reason == ""
    assert last.elapsed_s == pytest.approx(runtime.t_s - runtime.judge.start_s, abs=0.11)

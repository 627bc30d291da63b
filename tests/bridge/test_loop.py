"""The control loop: the same cycle in lockstep and in real time, absolute deadlines, overruns; the config."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tp_wam_bridge.backends.sim import SimBackend
from tp_wam_bridge.config_io import ConfigError, from_dict, to_dict
from tp_wam_bridge.control.bridge_core import BridgeCore
from tp_wam_bridge.control.config import BridgeConfig, load_bridge_config
from tp_wam_bridge.control.loop import ControlLoop
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import SimCellConfig


class Recorder:
    def __init__(self):
        self.q = []

    def __call__(self, state, command):
        self.q.append(state.follower.q_rad.copy())


def _run(sim_spec, realtime: bool, cycles: int):
    cell = SimCell(SimCellConfig(), sim_spec, seed=0)
    core = BridgeCore(BridgeConfig(), sim_spec, cell.follower_model, cell.leader_model)

    class Push:  # the operator pushes J1 and J2 of the leader, so the arms move
        def act(self, state):
            from tp_wam_bridge.cell_io import OperatorAction

            return OperatorAction(np.array([3.0, -2.0, 0, 0, 0, 0, 0]))

    rec = Recorder()
    loop = ControlLoop(SimBackend(cell, Push()), core, 0.002, on_cycle=rec)
    if realtime:
        loop.run_realtime(duration_s=cycles * 0.002)
    else:
        loop.run_lockstep(cycles)
    return np.array(rec.q), loop


def test_lockstep_and_real_time_step_the_same_way(sim_spec):
    q_lock, _ = _run(sim_spec, False, 150)
    q_rt, loop = _run(sim_spec, True, 150)
    # On a busy machine a cycle may overrun and skip a deadline; every deadline is run or counted skipped. How many
    # keep their deadline is the machine's load (96 of 150 measured beside two trainings), not the loop's
    # correctness: speed is benchmarked (docs/benchmarks.md), here only that the loop runs at all.
    assert loop.cycles + loop.missed_deadlines == 150 and loop.cycles >= 30
    # The cycle depends on the cell's clock only: real time reproduces lockstep exactly.
    np.testing.assert_array_equal(q_rt, q_lock[: len(q_rt)])
    assert np.max(np.abs(q_lock[-1] - q_lock[0])) > 0.005


class _Nothing:
    def read(self):
        return None

    def write(self, command):
        pass


class _Slow:
    """A controller that overruns once, by 5 ms, at cycle 50."""

    def __init__(self):
        self.n = 0

    def control(self, state):
        self.n += 1
        if self.n == 50:
            time.sleep(0.005)
        return None


def test_absolute_deadlines_and_overruns():
    loop = ControlLoop(_Nothing(), _Slow(), 0.002, spin_s=0.0005)
    t0 = time.monotonic()
    loop.run_realtime(duration_s=0.4)
    elapsed = time.monotonic() - t0
    timing = loop.timing()
    # The 5 ms cycle overran and skipped 2 deadlines (a busy machine may add an overrun of its own).
    assert timing.overruns >= 1 and timing.missed_deadlines >= 2
    assert loop.cycles + timing.missed_deadlines == 200
    deadlines = loop.record.column("deadline_s")
    # Every cycle starts on the grid t0 + k * period (no drift), the missed ones are skipped, not replayed.
    np.testing.assert_allclose(deadlines / 0.002, np.round(deadlines / 0.002), atol=1e-6)
    skipped_between = int(np.sum(np.round(np.diff(deadlines) / 0.002) - 1))
    assert skipped_between <= timing.missed_deadlines and skipped_between >= 2
    # It ends at its last deadline, not before; how late after it depends on the machine's load (the grid
    # check above is what shows there is no drift), so the upper bound only catches a loop that replays.
    assert 0.4 <= elapsed < 2.0
    assert f"{timing.overruns} overruns ({timing.missed_deadlines} deadlines skipped)" in timing.describe()


def test_default_yaml_matches_the_dataclass():
    assert load_bridge_config() == BridgeConfig()
    assert to_dict(load_bridge_config()) == to_dict(BridgeConfig())


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match=r"teleop\.follower_kp: expected 7 items, got 4"):
        from_dict(BridgeConfig, {"teleop": {"follower_kp": [1, 2, 3, 4]}})
    with pytest.raises(ConfigError, match=r"executor\.chunk_timeout: unknown key"):
        from_dict(BridgeConfig, {"executor": {"chunk_timeout": 0.5}})
    with pytest.raises(ConfigError, match=r"arbitration\.takeover_authority: must lie in \(0, 1\)"):
        from_dict(BridgeConfig, {"arbitration": {"takeover_authority": 1.5}})
    path = tmp_path / "bridge.yaml"
    path.write_text("teleop:\n  link_timeout_s: -1\n")
    with pytest.raises(ConfigError, match=r"bridge\.yaml: teleop\.link_timeout_s: must be > 0"):
        load_bridge_config(path)
    path.write_text("executor:\n  chunk_timeout_s: 0.3\n")
    assert load_bridge_config(path).executor.chunk_timeout_s == 0.3


def test_the_loop_runs_the_garbage_collector_in_its_slack_and_hands_it_back():
    import gc
    import weakref

    freed = []

    class Litter:
        """A controller that leaves one reference cycle per cycle (what callbacks and closures do)."""

        def __init__(self):
            self.gc_on = []

        def control(self, state):
            self.gc_on.append(gc.isenabled())
            a, b = [], []
            a.append(b)
            b.append(a)
            holder = type("Cycle", (), {})()
            holder.ref = a
            a.append(holder)
            weakref.finalize(holder, freed.append, 1)

    controller = Litter()
    loop = ControlLoop(_Nothing(), controller, 0.002, spin_s=0.0005)
    assert gc.isenabled()
    loop.run_realtime(duration_s=0.3)
    # While it ran, Python's automatic collection was off, and the loop collected the cycles itself.
    assert controller.gc_on and not any(controller.gc_on)
    assert loop.gc_collections >= 3 and len(freed) > loop.cycles // 2
    # Afterwards the collector is Python's again, with nothing left frozen.
    assert gc.isenabled() and gc.get_freeze_count() == 0
    uncontrolled = ControlLoop(_Nothing(), Litter(), 0.002, gc_control=False)
    uncontrolled.run_realtime(duration_s=0.05)
    assert uncontrolled.gc_collections == 0 and all(uncontrolled.controller.gc_on)

"""The receding-horizon schedule the policy node and the evaluation share (serve/replan.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tp_policy_node.serve.replan import ReplanSchedule
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import ChunkData

NAMES = tuple(f"wam_j{i}" for i in range(1, 8))


def chunk(stamp_s, sequence=0, execute=8):
    return ChunkData(stamp_s, NAMES, np.zeros((16, 7)), 0.1, 2, execute, sequence, 0.0)


def test_execute_replans_as_the_executed_rows_run_out():
    s = ReplanSchedule("execute", 0.1)
    assert s.due(0.102)  # nothing delivered yet
    s.delivered(chunk(0.1), 0.132)  # 32 ms from observation to delivery
    assert s.end_of_execute_s == pytest.approx(0.9)  # row o + K - 1 = 9: stamp + 8 * 0.1
    assert s.lead_s() == pytest.approx(0.032 + 0.1)
    due = [t for t in np.arange(0.102, 1.0, 0.1) if s.due(t)]
    # The first tick at which waiting one more tick could let the rows run out: 0.9 - t < 0.132.
    assert due[0] == pytest.approx(0.802)
    assert s.state(0.5).time_left_s == pytest.approx(0.4) and s.state(0.5).last_sequence == 0


def test_no_tick_while_a_chunk_is_in_flight():
    s = ReplanSchedule("tick", 0.1)
    s.delivered(chunk(1.0), 1.25)  # the harness delivers after its latency model; the node at once
    assert not s.due(1.1) and not s.due(1.2)
    assert s.due(1.3)


def test_the_bridge_not_running_our_chunk_replans_at_once():
    s = ReplanSchedule("execute", 0.1)
    s.delivered(chunk(1.0), 1.03)
    assert not s.due(1.2)
    s.on_arbitration(Mode.POLICY, Mode.POLICY, rejected_chunks=0)
    assert not s.due(1.2)
    s.on_arbitration(Mode.POLICY, Mode.POLICY, rejected_chunks=1)  # the bridge refused a chunk
    assert s.due(1.2)
    s.delivered(chunk(1.2, 1), 1.23)
    assert not s.due(1.3)
    s.on_arbitration(Mode.HOLD, Mode.POLICY, rejected_chunks=1)  # it waits for a chunk it can run
    assert s.due(1.3)
    s.delivered(chunk(1.3, 2), 1.33)
    s.on_arbitration(Mode.TELEOP, Mode.TELEOP, rejected_chunks=1)  # the operator drives: no hurry
    assert not s.due(1.4)


def test_a_fixed_lead_and_bad_settings():
    s = ReplanSchedule("execute", 0.1, lead_s=0.35)
    s.delivered(chunk(0.0), 0.5)  # a slow delivery does not move a fixed lead
    assert s.lead_s() == 0.35
    assert not s.due(0.4) and s.due(0.5)
    st = ReplanSchedule("tick", 0.1).state(0.0)
    assert math.isnan(st.time_left_s) and math.isnan(st.expected_delay_s) and st.last_sequence == -1
    with pytest.raises(ConfigError, match="replan: must be one of"):
        ReplanSchedule("sometimes", 0.1)
    with pytest.raises(ConfigError, match="replan_lead_s: must be >= 0"):
        ReplanSchedule("execute", 0.1, lead_s=-1.0)


def test_the_node_ticks_when_a_new_observation_is_complete_or_an_input_stalls():
    from tp_policy_node.serve.ticker import TickTrigger

    trigger = TickTrigger(0.1)
    assert trigger.due(10.001, None)  # nothing complete yet: a tick (it says why no chunk), then 1.5 periods
    assert not trigger.due(10.140, None)
    assert trigger.due(10.142, 10.1)  # grid tick 10.1 complete: at once
    assert not trigger.due(10.150, 10.1) and not trigger.due(10.240, 10.1)
    assert trigger.due(10.243, 10.2)  # the next one, 3 ms after its grid tick
    assert not trigger.due(10.392, 10.2)
    assert trigger.due(10.394, 10.2)  # an input stalled: a tick all the same (warning, status)
    assert not trigger.due(10.420, 10.2) and trigger.due(10.430, 10.3)

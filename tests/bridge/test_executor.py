"""Chunk execution: timing of late chunks, the first POLICY setpoint, validation, clamping."""

from __future__ import annotations

import numpy as np
import pytest

from tp_wam_bridge.control.config import BridgeConfig, ExecutorConfig
from tp_wam_bridge.control.executor import ChunkExecutor, ChunkRejected
from tp_wam_bridge.model.wam import FOLLOWER_JOINTS
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import ChunkData, SetModeRequest

READY_Q = np.array([0.0, 0.75, 0.0, 1.95, 0.0, 0.44, 0.0])
HAND = ("bhand_spread_vel", "bhand_grasp_vel")
VEL = np.array([0.2, -0.1, 0.1, 0.15, -0.2, 0.1, 0.3])  # rad/s of the ramp the chunks describe


def ramp_chunk(stamp_s, q_at_stamp, velocity=VEL, horizon=16, ffi=2, execute=8, sequence=0, hand=(0.0, 0.5),
               names=FOLLOWER_JOINTS + HAND, period_s=0.1):
    """A chunk whose rows lie on the line q(t) = q_at_stamp + velocity (t - stamp)."""
    steps = np.arange(horizon) - ffi + 1
    arm = q_at_stamp[None, :] + steps[:, None] * period_s * velocity[None, :]
    rows = np.hstack([arm, np.tile(np.asarray(hand, dtype=float), (horizon, 1))])
    order = [list(FOLLOWER_JOINTS + HAND).index(n) for n in names]
    return ChunkData(stamp_s, tuple(names), rows[:, order], period_s, ffi, execute, sequence, 0.02)


@pytest.fixture()
def executor(models):
    f, _ = models
    return ChunkExecutor(ExecutorConfig(), FOLLOWER_JOINTS, f.lower_rad, f.upper_rad, 0.002, 2.0, f)


def play(ex, t0, q0, duration_s, period=0.002):
    """Run the executor against a plant that follows its setpoints exactly; returns times, setpoints, rows."""
    ex.activate(t0, q0, np.zeros(7))
    q, dq = q0.copy(), np.zeros(7)
    times, qs, rows = [], [], []
    t = t0
    for _ in range(int(round(duration_s / period))):
        t = round(t + period, 9)
        ref = ex.step(t, q, dq)
        q, dq = ref.q_rad, ref.dq_rad_s
        times.append(t)
        qs.append(q.copy())
        rows.append(ex.status(t).target_row)
    return np.array(times), np.array(qs), np.array(rows)


def test_a_chunk_150_ms_late_starts_at_the_row_due_next(executor):
    t_obs = 10.0
    chunk = ramp_chunk(t_obs, READY_Q)
    arrival = t_obs + 0.150
    executor.offer(executor.check_structure(chunk), arrival)
    st = executor.status(arrival)
    # Rows 0-1 re-predict the past, row 2 was due at +0.1 s: row 3 (+0.2 s) is the first one played.
    assert st.dropped_rows == 1
    times, qs, rows = play(executor, arrival, READY_Q + VEL * 0.150, 0.5)
    assert rows[0] == 3 and rows.min() == 3
    # The arm starts at rest on the chunk's line; within a row it has caught up and from then on every row
    # is passed at its own time.
    for row, tol in ((3, 0.02), (4, 1e-6), (5, 1e-6), (6, 1e-6)):
        t_row = t_obs + (row - 1) * 0.1
        k = int(np.argmin(np.abs(times - t_row)))
        assert abs(times[k] - t_row) < 1e-6
        np.testing.assert_allclose(qs[k], chunk.positions[row, :7], atol=tol)
    # Time left in the chunk: until its last execute row (row 9, at t_obs + 0.8 s).
    assert executor.status(t_obs + 0.5).time_left_s == pytest.approx(0.3)


def test_a_late_chunk_does_not_replay_the_past_in_the_bridge(make_core, kinematic_cell):
    """Same in the whole bridge: in POLICY, a new chunk 150 ms late picks up at the row due next."""
    core = make_core()
    cell = kinematic_cell(READY_Q)
    cell.run(core, 0.1, READY_Q)
    core.request_mode(SetModeRequest(Mode.POLICY, reason="test"))
    core.on_chunk(ramp_chunk(cell.t, READY_Q, velocity=np.zeros(7), sequence=1))
    cell.run(core, 0.3, lambda t: cell.qf)
    assert core.mode == Mode.POLICY
    q_now = cell.qf.copy()
    t_obs = cell.t - 0.150
    late = ramp_chunk(t_obs, q_now - VEL * 0.150, sequence=2)  # on a line through the current position
    core.on_chunk(late)
    cell.step(core, cell.qf)
    st = core.status()
    assert st.executor.sequence == 2 and st.executor.target_row == 3 and st.executor.dropped_rows == 1


def test_first_policy_setpoint_is_the_measured_state(make_core, sim_spec):
    """Switch TELEOP -> POLICY while the arm moves: the first POLICY setpoint is where the arm is."""
    from tp_wam_bridge.sim.cell import SimCell
    from tp_wam_bridge.sim.config import SimCellConfig

    cell = SimCell(SimCellConfig(), sim_spec, seed=0)
    core = make_core()
    # the operator pushes the leader, below the takeover threshold (5.9, 4.5, 2.6, 1.9 N m): both arms move
    push = np.array([4.5, 3.0, 0.0, 1.2, 0.0, 0.0, 0.0])
    for _ in range(300):
        cell.step(core.control(cell.state()), push)
    assert core.mode == Mode.TELEOP
    state = cell.state()
    assert np.max(np.abs(state.follower.dq_rad_s)) > 0.05, "the arm should be moving"
    # a chunk planned while the operator drove the arm is not run: POLICY waits (HOLD) for one planned after
    core.on_chunk(ramp_chunk(state.t_s, state.follower.q_rad + 0.03, velocity=np.zeros(7)))
    core.on_policy_status(state.t_s)
    core.request_mode(SetModeRequest(Mode.POLICY, reason="test"))
    cmd = core.control(state)
    assert core.mode == Mode.HOLD and "planned after the request" in core.arbitration_state().reason
    cell.step(cmd, push)
    state = cell.state()
    assert np.max(np.abs(state.follower.dq_rad_s)) > 0.05, "the arm should still be moving"
    core.on_chunk(ramp_chunk(state.t_s, state.follower.q_rad + 0.03, velocity=np.zeros(7), sequence=1))
    cmd = core.control(state)
    assert core.mode == Mode.POLICY
    np.testing.assert_array_equal(cmd.follower.q_ref_rad, state.follower.q_rad)
    np.testing.assert_allclose(cmd.follower.dq_ref_rad_s, state.follower.dq_rad_s)
    cell.step(cmd, push)
    # The next setpoints move on smoothly from there (ruckig from the measured state, 2 ms later).
    prev = cmd.follower.q_ref_rad
    for _ in range(20):
        cmd = core.control(cell.state())
        assert np.max(np.abs(cmd.follower.q_ref_rad - prev)) < 0.01
        prev = cmd.follower.q_ref_rad
        cell.step(cmd, push)


@pytest.mark.parametrize(
    "mutate, kind",
    [
        (lambda c: ChunkData(c.stamp_s, c.joint_names, np.where(np.arange(c.positions.size).reshape(
            c.positions.shape) == 40, np.nan, c.positions), c.step_period_s, c.first_future_index, c.execute_steps),
         "non_finite"),
        (lambda c: ramp_chunk(c.stamp_s, READY_Q, names=("wam_j2", "wam_j1") + FOLLOWER_JOINTS[2:] + HAND),
         "joint_order"),
        (lambda c: ramp_chunk(c.stamp_s, READY_Q + np.array([0, 1.4, 0, 0, 0, 0, 0])), "out_of_limits"),
        (lambda c: ramp_chunk(c.stamp_s, READY_Q, names=FOLLOWER_JOINTS[:6] + HAND), "malformed"),
        (lambda c: ChunkData(c.stamp_s, FOLLOWER_JOINTS + ("bhand_spread_vel", "gripper"), c.positions,
                             c.step_period_s, c.first_future_index, c.execute_steps), "malformed"),
        (lambda c: ramp_chunk(c.stamp_s - 1.6, READY_Q), "stale"),
        (lambda c: ramp_chunk(c.stamp_s + 0.3, READY_Q), "from_future"),
        (lambda c: ramp_chunk(c.stamp_s - 0.45, READY_Q, horizon=4, ffi=2, execute=2), "too_short"),
    ],
    ids=["nan", "wrong_joint_order", "beyond_limits", "missing_joint", "unknown_column", "stale", "future",
         "too_short"],
)
def test_bad_chunks_are_rejected_and_the_arm_holds(make_core, kinematic_cell, mutate, kind):
    core = make_core()
    cell = kinematic_cell(READY_Q)
    cell.run(core, 0.05, READY_Q)
    core.request_mode(SetModeRequest(Mode.POLICY, reason="test"))
    cell.run(core, 0.05, READY_Q)
    held = cell.qf.copy()
    bad = mutate(ramp_chunk(cell.t, READY_Q))
    core.on_chunk(bad)
    cell.run(core, 0.3, READY_Q)
    st = core.status()
    assert st.chunks_rejected == 1 and st.rejected_by_kind == {kind: 1}, st.rejected_by_kind
    assert kind in st.last_reject_reason or kind.replace("_", " ") in st.last_reject_reason
    assert core.arbitration_state().rejected_chunks == 1
    assert core.mode == Mode.HOLD and "waiting for a first valid chunk" in core.arbitration_state().reason
    np.testing.assert_allclose(cell.qf, held, atol=1e-9)


def test_reasons_name_the_problem(executor):
    bad = ramp_chunk(0.0, READY_Q, names=("wam_j2", "wam_j1") + FOLLOWER_JOINTS[2:] + HAND)
    with pytest.raises(ChunkRejected, match=r"order \['wam_j2', 'wam_j1'"):
        executor.check_structure(bad)
    over = ramp_chunk(0.0, READY_Q + np.array([0, 1.4, 0, 0, 0, 0, 0]))
    with pytest.raises(ChunkRejected, match=r"row \d+ wam_j2 = 2\.\d+ rad beyond its limit 2\.000"):
        executor.check_structure(over)


def test_targets_slightly_beyond_a_limit_are_clamped(make_core, kinematic_cell, models):
    f, _ = models
    core = make_core()
    # J2 runs at 0.5 rad/s up to 0.03 rad beyond its upper stop (2.0 rad): within the tolerance, so clamped.
    start = READY_Q.copy()
    start[1] = f.upper_rad[1] - 0.2
    cell = kinematic_cell(start)
    # The kinematic plant stops dead at the clamp, which no physical leader could follow: leave the leader out.
    cell.leader_frozen = True
    cell.run(core, 0.05, start)
    core.request_mode(SetModeRequest(Mode.POLICY, reason="test"))
    for k in range(6):
        t = cell.t
        q_obs = start + np.array([0, 0.5, 0, 0, 0, 0, 0]) * min(k * 0.1, 0.4)
        chunk = ramp_chunk(t, q_obs, velocity=np.array([0, 0.5, 0, 0, 0, 0, 0]), sequence=k)
        chunk.positions[:, 1] = np.minimum(chunk.positions[:, 1], f.upper_rad[1] + 0.03)
        core.on_chunk(chunk)
        cell.run(core, 0.1, lambda t: cell.qf)
    st = core.status()
    assert st.chunks_rejected == 0 and core.mode == Mode.POLICY
    q_refs = np.array([c.follower.q_ref_rad[1] for c in cell.commands])
    margin = BridgeConfig().executor.limit_margin_rad
    assert q_refs.max() <= f.upper_rad[1] - margin + 1e-12
    assert q_refs.max() > f.upper_rad[1] - margin - 1e-3  # it did go up to the margin


def test_setpoints_stay_near_the_measured_state(executor):
    """A plant that does not move: the setpoints never run further than max_deviation from it."""
    executor.offer(executor.check_structure(ramp_chunk(0.0, READY_Q, velocity=VEL * 4)), 0.0)
    executor.activate(0.0, READY_Q, np.zeros(7))
    dev = []
    for k in range(1, 200):
        ref = executor.step(k * 0.002, READY_Q, np.zeros(7))
        dev.append(np.max(np.abs(ref.q_rad - READY_Q)))
    assert max(dev) <= ExecutorConfig().max_deviation_rad + 1e-12
    assert max(dev) > 0.9 * ExecutorConfig().max_deviation_rad
    assert executor.status(0.4).clamp_cycles > 0


def test_hand_columns_reach_the_hand(make_core, kinematic_cell):
    core = make_core()
    cell = kinematic_cell(READY_Q)
    cell.run(core, 0.05, READY_Q)
    core.request_mode(SetModeRequest(Mode.POLICY, reason="test"))
    core.on_chunk(ramp_chunk(cell.t, READY_Q, velocity=np.zeros(7), hand=(-0.3, 0.7)))
    cell.run(core, 0.05, lambda t: cell.qf)
    assert core.mode == Mode.POLICY
    applied = core.applied_hand_command()
    assert (applied.spread_velocity_rad_s, applied.grasp_velocity_rad_s) == pytest.approx((-0.3, 0.7))
    assert cell.commands[-1].hand.grasp_velocity_rad_s == pytest.approx(0.7)

"""Arbitration and safety: stale chunk -> HOLD, operator takeover -> TELEOP, e-stop latch, link loss."""

from __future__ import annotations

import re

import numpy as np
import pytest

from tp_wam_bridge.cell_io import OperatorAction
from tp_wam_bridge.control.arbitration import ArbitrationInputs, decide_mode
from tp_wam_bridge.control.authority import authority, push_at_authority
from tp_wam_bridge.control.config import BridgeConfig
from tp_wam_bridge.model.wam import FOLLOWER_JOINTS
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import ChunkData, SetModeRequest
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import SimCellConfig
from tp_wam_bridge.sim.lockstep import LockstepRunner, RunnerConfig, RunObserver

READY_Q = np.array([0.0, 0.75, 0.0, 1.95, 0.0, 0.44, 0.0])
CFG = BridgeConfig()


def hold_chunk(t_s, q, sequence=0):
    """A chunk that keeps the arm where it is (rows all at q)."""
    rows = np.tile(np.asarray(q, dtype=float), (16, 1))
    return ChunkData(t_s, FOLLOWER_JOINTS, rows, 0.1, 2, 8, sequence, 0.02)


def _drift_policy(core, cell, seconds):
    """10 Hz chunks of a slow drift on J1 for `seconds`, the bridge in POLICY; returns the last chunk's stamp."""
    core.request_mode(SetModeRequest(Mode.POLICY, reason="test"))
    last_chunk_t = None
    for k in range(int(round(seconds * 10))):
        last_chunk_t = cell.t
        q = READY_Q + np.array([0.05, 0, 0, 0, 0, 0, 0]) * k * 0.1
        chunk = ChunkData(cell.t, FOLLOWER_JOINTS, q + np.outer(np.arange(16) - 1, [0.005, 0, 0, 0, 0, 0, 0]),
                          0.1, 2, 8, k, 0.02)
        core.on_chunk(chunk)
        cell.run(core, 0.1, lambda t: cell.qf)
    assert core.mode == Mode.POLICY
    return last_chunk_t


def _run_until_hold(core, cell, cycles):
    modes, refs, times = [], [], []
    for _ in range(cycles):
        st, cmd = cell.step(core, cell.qf)
        modes.append(core.mode)
        refs.append(cmd.follower.q_ref_rad.copy())
        times.append(st.t_s)
    modes, refs, times = np.array(modes), np.array(refs), np.array(times)
    assert (modes == Mode.HOLD).any(), core.arbitration_state().reason
    return times[np.argmax(modes == Mode.HOLD)], refs


def test_a_used_up_chunk_holds_without_a_jump(make_core, kinematic_cell):
    """The policy node lives on but stops sending chunks: the bridge plays the last chunk's 8 executed rows (and
    its further rows for the grace), then holds at the next 10 Hz step, with the reason published."""
    core = make_core()
    cell = kinematic_cell(READY_Q)
    cell.run(core, 0.1, READY_Q)
    last_chunk_t = _drift_policy(core, cell, 1.0)
    hold_at, refs = _run_until_hold(core, cell, 700)
    used_up = last_chunk_t + 8 * 0.1 + CFG.executor.used_up_grace_s  # the 8th executed row, then the grace
    assert used_up < hold_at <= used_up + 0.1 + 1e-9
    arb = core.arbitration_state()
    assert arb.mode == Mode.HOLD and arb.requested_mode == Mode.POLICY
    assert re.fullmatch(r"chunk used up: its executed rows ended 0\.[23]\d s ago with no successor \(grace 0\.20 s\)",
                        arb.reason), arb.reason
    # No setpoint jump, and the arm comes to rest.
    assert np.max(np.abs(np.diff(refs, axis=0))) < 0.005
    assert np.max(np.abs(refs[-1] - refs[-20])) < 1e-9
    # A fresh chunk resumes the policy.
    core.on_chunk(hold_chunk(cell.t, cell.qf, sequence=99))
    cell.step(core, cell.qf)
    assert core.mode == Mode.POLICY


def test_a_silent_policy_node_holds_within_half_a_second(make_core, kinematic_cell):
    """The policy node dies right after a chunk whose executed rows last 0.8 s: its status stops, and the bridge
    holds within policy_timeout_s of the last status (checked every cycle), before the rows run out."""
    core = make_core()
    cell = kinematic_cell(READY_Q)
    cell.run(core, 0.1, READY_Q)
    last_chunk_t = _drift_policy(core, cell, 1.0)
    cell.policy_alive = False
    last_status_t = max(s.t_s for s in cell.states if abs(s.t_s * 10 - round(s.t_s * 10)) < 1e-6)
    hold_at, refs = _run_until_hold(core, cell, 400)
    timeout = CFG.arbitration.policy_timeout_s
    assert last_status_t + timeout < hold_at <= last_status_t + timeout + cell.period_s + 1e-9
    assert hold_at - last_status_t <= 0.5 and hold_at < last_chunk_t + 0.8  # rows were left: liveness held it
    arb = core.arbitration_state()
    assert re.fullmatch(r"policy node silent: no policy status for 0\.4\d s \(limit 0\.40 s\)", arb.reason), arb.reason
    assert np.max(np.abs(np.diff(refs, axis=0))) < 0.005
    # Chunks alone do not bring POLICY back: the node must be alive.
    core.on_chunk(hold_chunk(cell.t, cell.qf, sequence=99))
    cell.run(core, 0.2, lambda t: cell.qf)
    assert core.mode == Mode.HOLD
    cell.policy_alive = True
    cell.run(core, 0.2, lambda t: cell.qf)
    assert core.mode == Mode.POLICY


def test_policy_starts_from_a_chunk_planned_after_the_request(make_core, kinematic_cell):
    """Chunks that came while the operator drove the arm are dropped when POLICY is asked for: they planned
    motion from states the arm left long ago. The bridge holds until the next chunk, then runs it."""
    core = make_core()
    cell = kinematic_cell(READY_Q)
    cell.run(core, 0.1, READY_Q)
    assert core.mode == Mode.TELEOP
    core.on_chunk(hold_chunk(cell.t, READY_Q + 0.02, sequence=1))
    cell.run(core, 0.3, READY_Q)  # adopted while in TELEOP (the executor keeps the newest)
    assert core.status().executor.sequence == 1
    resp = core.request_mode(SetModeRequest(Mode.POLICY, reason="test"))
    assert resp.accepted and "planned after this request" in resp.message
    cell.run(core, 0.2, lambda t: cell.qf)
    arb = core.arbitration_state()
    assert arb.mode == Mode.HOLD and "one planned after the request" in arb.reason and arb.chunk_age_s < 0
    core.on_chunk(hold_chunk(cell.t, READY_Q, sequence=2))
    cell.step(core, cell.qf)
    assert core.mode == Mode.POLICY and core.status().executor.sequence == 2


class PushOperator:
    """A person who starts pushing the leader's J1 at t_start, harder and harder (N m per s)."""

    def __init__(self, t_start_s, rate_nm_s):
        self.t_start_s, self.rate = t_start_s, rate_nm_s

    def act(self, state):
        push = np.zeros(7)
        push[0] = max(0.0, state.t_s - self.t_start_s) * self.rate
        return OperatorAction(leader_external_tau_nm=push)


class Arbitrations(RunObserver):
    def __init__(self):
        self.items = []

    def on_arbitration(self, arbitration):
        self.items.append(arbitration)


def test_operator_takeover_hands_the_arm_to_teleop(make_core, sim_spec):
    cell = SimCell(SimCellConfig(), sim_spec, seed=0)
    core = make_core()
    obs = Arbitrations()
    runner = LockstepRunner(cell, core, PushOperator(1.0, 4.0), [obs],
                            RunnerConfig(max_duration_s=3.0, render_images=False))
    seq = iter(range(1000))

    def policy(run, t):  # a policy that wants the arm to stay put, with 20 ms of inference latency
        chunk = hold_chunk(t, READY_Q, next(seq))
        core.on_policy_status(t)
        run.schedule(t + 0.02, lambda: core.on_chunk(chunk))

    runner.add_periodic(0.1, policy)
    runner.schedule(0.3, lambda: core.request_mode(SetModeRequest(Mode.POLICY, reason="test")))
    result = runner.run()
    assert result.fault is None
    policy_states = [a for a in obs.items if a.mode == Mode.POLICY]
    assert policy_states, "the bridge never ran the policy"
    assert min(a.policy_authority for a in policy_states) < 0.9  # the push lowered the authority first
    taken = next(a for a in obs.items if a.mode == Mode.TELEOP and a.stamp_s > 1.0)
    assert taken.reason.startswith("operator takeover: J1 authority")
    assert taken.requested_mode == Mode.TELEOP
    # Taken over at the lab law's threshold: the friction dead band + |push| at authority 0.25 on J1
    # (tau_max 7 N m), give or take the leader's dynamics and one 10 Hz step.
    threshold = CFG.arbitration.push_deadband_nm[0] + push_at_authority(CFG.arbitration.takeover_authority,
                                                                        np.array([7.0]))[0]
    assert core.takeover.threshold_nm[0] == pytest.approx(threshold)
    push_at_switch = (taken.stamp_s - 1.0) * 4.0
    assert threshold - 0.5 < push_at_switch < threshold + 2.5
    assert core.mode == Mode.TELEOP  # and it stays with the operator


def test_authority_law():
    tau_max = np.array([7.0, 5.0, 3.0, 2.0])
    raw = authority(np.zeros(4), tau_max, normalized=False)
    np.testing.assert_allclose(raw, 1.0 / (1.0 + np.exp(-3.0)))
    np.testing.assert_allclose(authority(tau_max / 2, tau_max, normalized=False), 0.5)
    np.testing.assert_allclose(authority(np.zeros(4), tau_max), 1.0)
    a = authority(np.linspace(0, 10, 50)[:, None] * np.ones(4), tau_max)
    assert np.all(np.diff(a, axis=0) <= 0)
    np.testing.assert_allclose(authority(push_at_authority(0.25, tau_max), tau_max), 0.25)


def test_estop_latches_until_reset(make_core, kinematic_cell):
    core = make_core()
    cell = kinematic_cell(READY_Q)
    cell.run(core, 0.1, READY_Q)
    assert core.mode == Mode.TELEOP
    core.estop("test button")
    st, cmd = cell.step(core, READY_Q)
    assert core.mode == Mode.ESTOP
    assert cmd.leader.q_ref_rad is None and not np.any(cmd.leader.tau_nm)  # leader: gravity compensation only
    assert cmd.hand.spread_velocity_rad_s == 0 and cmd.hand.grasp_velocity_rad_s == 0
    for mode in (Mode.TELEOP, Mode.POLICY, Mode.HOLD):
        resp = core.request_mode(SetModeRequest(mode, reason="try"))
        assert not resp.accepted and resp.mode == Mode.ESTOP and "reset_estop" in resp.message
    cell.run(core, 1.0, READY_Q)
    assert core.mode == Mode.ESTOP and core.arbitration_state().reason.startswith("e-stop latched")
    resp = core.request_mode(SetModeRequest(Mode.TELEOP, reset_estop=True, reason="operator"))
    assert resp.accepted
    cell.step(core, READY_Q)
    assert core.mode == Mode.TELEOP
    assert "e-stop reset (operator)" in core.arbitration_state().reason
    assert [c.mode for c in core.mode_history()] == [Mode.TELEOP, Mode.ESTOP, Mode.TELEOP]


def test_estop_request_through_set_mode(make_core, kinematic_cell):
    core = make_core()
    cell = kinematic_cell(READY_Q)
    cell.run(core, 0.05, READY_Q)
    assert core.request_mode(SetModeRequest(Mode.ESTOP, reason="tool")).accepted
    cell.step(core, READY_Q)
    assert core.mode == Mode.ESTOP


@pytest.mark.parametrize("moving", [False, True])
def test_link_loss_holds_within_one_cycle_of_the_timeout(make_core, kinematic_cell, moving):
    core = make_core()
    cell = kinematic_cell(READY_Q)
    v = np.array([0.3, 0.2, 0, 0.1, 0.2, 0, 0.2]) if moving else np.zeros(7)
    cell.run(core, 0.5, lambda t: READY_Q + v * t)
    assert core.mode == Mode.TELEOP and core.status().coupling_phase == "coupled"
    t_last = cell.t - cell.period_s  # the last fresh leader sample
    cell.leader_frozen = True  # from now on the leader's state never changes: no fresh samples
    timeout = CFG.teleop.link_timeout_s
    held_at = None
    refs = []
    for _ in range(150):  # 0.3 s: long enough to brake from 0.3 rad/s
        st, cmd = cell.step(core, None)
        refs.append(cmd.follower.q_ref_rad.copy())
        if core.mode == Mode.HOLD and held_at is None:
            held_at = st.t_s
            assert cmd.leader.q_ref_rad is None and not np.any(cmd.leader.tau_nm)  # zero coupling torque
            assert not core.arbitration_state().leader_linked
            assert core.arbitration_state().reason == "TELEOP requested but the leader link is down"
    assert held_at is not None
    assert t_last + timeout - 1e-9 <= held_at <= t_last + timeout + cell.period_s + 1e-9
    refs = np.array(refs)
    assert np.max(np.abs(np.diff(refs, axis=0))) < 0.01  # no jump into HOLD
    np.testing.assert_allclose(refs[-1], refs[-2], atol=1e-9)  # held still
    # The leader comes back: after relink_after_s of fresh state the coupling re-engages (re-synced).
    cell.leader_frozen = False
    cell.run(core, 0.6, lambda t: cell.ql)
    assert core.mode == Mode.TELEOP and core.status().link_losses == 1


def test_decide_mode_priorities():
    base = dict(t_s=1.0, leader_linked=True, follower_ok=True, follower_reason="", chunk_age_s=0.1,
                chunk_timeout_s=0.5, taken_over=False)
    assert decide_mode(Mode.POLICY, True, ArbitrationInputs(**base))[0] == Mode.ESTOP
    assert decide_mode(Mode.POLICY, False, ArbitrationInputs(**{**base, "follower_ok": False}))[0] == Mode.HOLD
    assert decide_mode(Mode.POLICY, False, ArbitrationInputs(**base))[0] == Mode.POLICY
    assert decide_mode(Mode.POLICY, False, ArbitrationInputs(**{**base, "chunk_age_s": -1.0}))[0] == Mode.HOLD
    mode, _, req = decide_mode(Mode.POLICY, False, ArbitrationInputs(**{**base, "taken_over": True}))
    assert (mode, req) == (Mode.TELEOP, Mode.TELEOP)
    assert decide_mode(Mode.TELEOP, False, ArbitrationInputs(**{**base, "leader_linked": False}))[0] == Mode.HOLD
    assert decide_mode(Mode.HOLD, False, ArbitrationInputs(**base))[0] == Mode.HOLD
    # Receding horizon: the chunk's executed rows, the policy node's liveness, the age bound.
    live = {**base, "chunk_time_left_s": 0.3, "used_up_grace_s": 0.2, "policy_silent_s": 0.1, "policy_timeout_s": 0.4}
    assert decide_mode(Mode.POLICY, False, ArbitrationInputs(**live))[0] == Mode.POLICY
    assert decide_mode(Mode.POLICY, False, ArbitrationInputs(**{**live, "chunk_time_left_s": -0.15}))[0] == Mode.POLICY
    mode, reason, _ = decide_mode(Mode.POLICY, False, ArbitrationInputs(**{**live, "chunk_time_left_s": -0.25}))
    assert mode == Mode.HOLD and reason.startswith("chunk used up")
    mode, reason, _ = decide_mode(Mode.POLICY, False, ArbitrationInputs(**{**live, "policy_silent_s": 0.45}))
    assert mode == Mode.HOLD and reason.startswith("policy node silent")
    mode, reason, _ = decide_mode(Mode.POLICY, False, ArbitrationInputs(**{**live, "policy_silent_s": float("inf")}))
    assert mode == Mode.HOLD and "no policy status received yet" in reason
    off = {**live, "policy_silent_s": float("inf"), "policy_timeout_s": 0.0}  # liveness check off
    assert decide_mode(Mode.POLICY, False, ArbitrationInputs(**off))[0] == Mode.POLICY
    mode, reason, _ = decide_mode(Mode.POLICY, False, ArbitrationInputs(**{**live, "chunk_age_s": 0.6}))
    assert mode == Mode.HOLD and reason == "chunk stale: age 0.60 s > 0.50 s"
    # An operator takeover wins over every chunk problem.
    assert decide_mode(Mode.POLICY, False, ArbitrationInputs(**{**live, "policy_silent_s": 9.0,
                                                                  "taken_over": True}))[0] == Mode.TELEOP


def _swing_policy(core, st, k, names, q0, amp):
    """Every 0.1 s from step 100 a chunk that swings the arm around q0 (0.25 Hz, amplitude amp); POLICY at 110."""
    if k % 50 == 0:
        core.on_policy_status(st.t_s)
    if k % 50 == 0 and k >= 100:
        rows_t = st.t_s + (np.arange(16) - 1) * 0.1
        rows = q0 + amp * np.sin(2 * np.pi * 0.25 * (rows_t[:, None] - 0.2))
        core.on_chunk(ChunkData(st.t_s, names, rows, 0.1, 2, 8, k, 0.02))
    if k == 110:
        core.request_mode(SetModeRequest(Mode.POLICY, reason="test"))


def test_a_moving_policy_is_not_mistaken_for_a_takeover(make_core, sim_spec):
    """Nobody touches the leader while the policy swings the arm: the leader's own inertia and friction,
    dragged along by the coupling, must not read as an operator push."""
    cell = SimCell(SimCellConfig(), sim_spec, seed=0)
    core = make_core()
    names = sim_spec.follower.joints
    amp = np.array([0.15, 0.1, 0.1, 0.1, 0.3, 0.2, 0.3])
    q0 = cell.follower.q.copy()
    min_authority = 1.0
    leader_travel = 0.0
    for k in range(2000):  # 4 s
        st = cell.state()
        _swing_policy(core, st, k, names, q0, amp)
        cell.step(core.control(st))
        if core.mode == Mode.POLICY:
            min_authority = min(min_authority, core.arbitration_state().policy_authority)
        leader_travel = max(leader_travel, abs(cell.leader.q[0] - q0[0]))
    assert core.mode == Mode.POLICY, core.arbitration_state().reason
    assert leader_travel > 0.1  # the leader was dragged along by the policy's motion (the operator feels it)
    assert abs(cell.leader.q[0] - cell.follower.q[0]) < 0.02
    assert min_authority > 0.5


def test_non_finite_measurements_never_reach_a_command(make_core, kinematic_cell):
    from tp_wam_bridge.cell_io import ArmState, CellState

    core = make_core()
    cell = kinematic_cell(READY_Q)
    cell.run(core, 0.3, lambda t: READY_Q + 0.1 * t)
    assert core.mode == Mode.TELEOP
    good = cell.state()
    nan7 = np.full(7, np.nan)
    for k in range(30):  # 60 ms of a leader sending NaN, and one NaN follower sample
        t = good.t_s + (k + 1) * 0.002
        follower = ArmState(t, nan7, nan7) if k == 3 else ArmState(t, good.follower.q_rad, np.zeros(7))
        cmd = core.control(CellState(t, follower, ArmState(t, nan7, nan7), good.hand))
        for arm in (cmd.follower, cmd.leader):
            for v in (arm.tau_nm, arm.q_ref_rad, arm.dq_ref_rad_s, arm.kp, arm.kd):
                assert v is None or np.all(np.isfinite(v))
    # NaN samples are not fresh: the leader link dropped and the arm holds.
    assert core.mode == Mode.HOLD and not core.arbitration_state().leader_linked


def test_the_push_is_read_against_the_law_the_leader_was_under(models):
    """A late cycle (busy machine): the follower moved on since the last command, the idle leader never felt
    the newer reference. The push is the residual of the law in force, so that motion is no push; a real
    push (leader held off the follower) reads kp * offset, as before."""
    from tp_wam_bridge.cell_io import ArmState
    from tp_wam_bridge.control.coupling import ARM, TeleopCoupling

    cfg = CFG.teleop
    coupling = TeleopCoupling(cfg, *models, period_s=0.002)
    q = READY_Q.copy()
    t = 0.0
    for _ in range(200):  # engaged and ramped in (0.25 s), both arms at rest together
        out = coupling.leader_output(t, ArmState(t, q, np.zeros(7)), ArmState(t, q, np.zeros(7)), active=True)
        t += 0.002
    assert out.engaged and out.scale == 1.0 and np.abs(out.push_nm).max() < 1e-6
    moved = q.copy()
    moved[3] += 0.01  # the follower's J4 moved 10 mrad during a 20 ms late cycle; the leader is idle
    late = coupling.leader_output(t + 0.02, ArmState(t, q, np.zeros(7)), ArmState(t, moved, np.zeros(7)), True)
    assert np.abs(late.push_nm).max() < 1e-6, late.push_nm  # before the fix: kp * 0.01 = 2 N m on J4
    # a real push: the operator holds the leader 10 mrad off the follower, quasi-statically
    held = moved.copy()
    held[3] -= 0.01 + 0.01
    for k in range(5):
        out = coupling.leader_output(t + 0.022 + 0.002 * k, ArmState(t, held, np.zeros(7)),
                                     ArmState(t, moved, np.zeros(7)), True)
    assert out.push_nm[3] == pytest.approx(np.asarray(cfg.leader_kp)[3] * (held[3] - moved[3]), rel=1e-6)
    assert ARM == slice(0, 4)


def test_a_lagging_follower_with_an_idle_leader_never_takes_over(make_core, sim_spec):
    """The bridge's cycles come late (one per 10 simulated steps: 50 Hz on a busy machine) while the policy
    swings the arm: nobody touches the leader, so the push estimate stays well below the takeover threshold
    and the arm stays in POLICY."""
    cell = SimCell(SimCellConfig(), sim_spec, seed=0)
    core = make_core()
    names = sim_spec.follower.joints
    amp = np.array([0.3, 0.3, 0.2, 0.4, 0.3, 0.2, 0.3])
    q0 = cell.follower.q.copy()
    max_takeover, command = 0.0, None
    for k in range(3000):  # 6 s
        st = cell.state()
        _swing_policy(core, st, k, names, q0, amp)
        if k % 10 == 0:
            command = core.control(st)
        cell.step(command)
        if core.mode == Mode.POLICY:
            max_takeover = max(max_takeover, core.takeover.takeover)
    assert core.mode == Mode.POLICY, core.arbitration_state().reason
    # 1.0 is the takeover threshold. Measured 0.46 with the executor's tracking law (0.33 with the plain PD: the
    # follower now tracks the swing closely, so the leader trailing it reads more); read against the newest
    # follower state instead of the leader's last command: 0.49 with the plain PD.
    assert max_takeover < 0.6, max_takeover

"""Lockstep runner hooks and determinism; the scripted teleoperator through the real bridge core."""

from __future__ import annotations

import dataclasses

import numpy as np

from tp_wam_bridge.cell_io import ArmCommand, CellCommand
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import SceneConfig
from tp_wam_bridge.sim.demo_writer import run_episode
from tp_wam_bridge.sim.lockstep import LockstepRunner, RunnerConfig, RunObserver
from tp_wam_bridge.sim.teleoperator import ScriptedTeleoperator, TeleoperatorConfig


class Hold:
    """A controller that holds the follower with a PD at its start pose and lets the leader float."""

    def __init__(self, q):
        self.q = q

    def control(self, state):
        return CellCommand(ArmCommand(q_ref_rad=self.q), ArmCommand(tau_nm=np.zeros(7)))


class Log(RunObserver):
    def __init__(self):
        self.joints, self.hands, self.images, self.applied, self.arb = [], [], [], [], []

    def on_joint_states(self, state):
        self.joints.append((state.t_s, state.follower.q_rad.copy(), state.leader.q_rad.copy()))

    def on_hand_state(self, hand):
        self.hands.append(hand.stamp_s)

    def on_image(self, camera, t_s, rgb):
        self.images.append((camera, t_s, int(rgb.sum())))

    def on_hand_command_applied(self, command):
        self.applied.append(command.stamp_s)

    def on_arbitration(self, arbitration):
        self.arb.append(arbitration)


def test_runner_rates_periodic_callbacks_and_delayed_events(cell, sim_spec):
    log = Log()
    runner = LockstepRunner(cell, Hold(cell.follower.q.copy()), None, [log], RunnerConfig(max_duration_s=1.0))
    ticks, delivered = [], []

    def policy_tick(r, t):
        ticks.append(t)
        r.schedule(t + 0.037, lambda t_obs=t: delivered.append((t_obs, r.cell.t_s)))

    runner.add_periodic(0.1, policy_tick)
    result = runner.run()
    assert result.steps == 500 and abs(result.sim_duration_s - 1.0) < 1e-9
    assert len(log.joints) == 500 and len(log.hands) == 50 and len(log.applied) == 50
    assert {c for c, _, _ in log.images} == {"front", "wrist"} and len(log.images) == 60
    np.testing.assert_allclose(ticks, np.arange(10) * 0.1, atol=1e-9)
    # Each chunk arrives at the first cycle at or after its simulated latency.
    for t_obs, t_arrive in delivered:
        assert t_obs + 0.037 <= t_arrive + 1e-9 < t_obs + 0.037 + cell.dt_s + 1e-9
    frames = [t for c, t, _ in log.images if c == "front"]
    due = np.arange(len(frames)) / 30.0  # frame k at the first cycle at or after k / fps
    assert np.all(frames >= due - 1e-9) and np.all(np.asarray(frames) < due + cell.dt_s)
    # (how fast it runs is tools/bench_sim.py's business, not a test's: a loaded CI machine ran it at 0.6x)


def test_two_runs_with_one_seed_are_identical(sim_config, sim_spec):
    logs = []
    for _ in range(2):
        cell = SimCell(sim_config, sim_spec, seed=5)
        op = ScriptedTeleoperator(TeleoperatorConfig(style="mh"), sim_config, cell.follower_model, cell.leader_model,
                                  cell.layout, 5, cell.follower.q)
        log = Log()
        LockstepRunner(cell, Hold(cell.follower.q.copy()), op, [log], RunnerConfig(max_duration_s=0.6)).run()
        logs.append(log)
    a, b = logs
    assert len(a.joints) == len(b.joints) == 300
    for (ta, fa, la), (tb, fb, lb) in zip(a.joints, b.joints):
        assert ta == tb and np.array_equal(fa, fb) and np.array_equal(la, lb)
    assert a.images == b.images
    # The operator really moved the leader.
    assert np.abs(a.joints[-1][2] - a.joints[0][2]).max() > 1e-3


def test_ph_operator_succeeds_through_the_bridge(sim_spec, sim_config):
    # Seed 1 with an exoskeleton whose wrist axes differ from the follower's (x-y-z instead of z-y-z): the
    # operator plans the leader's wrist through the leader model, the bridge maps it by orientation.
    xyz = dataclasses.replace(sim_config, dynamics=dataclasses.replace(sim_config.dynamics,
                                                                        leader_wrist_axes=("x", "y", "z")))
    for seed, config in ((0, sim_config), (1, xyz)):
        res = run_episode(seed, sim_spec, config, TeleoperatorConfig(style="ph"), bag_path=None)
        assert res.success, f"seed {seed}: {res.reason} {res.events} {res.operator_log}"
        assert res.phase == "hung" and list(res.reached) == ["grasped", "carried", "aligned", "hung"]
        assert 8.0 < res.sim_duration_s < 30.0


def test_mh_operator_uses_distinct_strategies_and_succeeds(sim_spec, sim_config):
    strategies = set()
    for seed in range(12):
        cell = SimCell(sim_config, sim_spec, seed=seed)
        op = ScriptedTeleoperator(TeleoperatorConfig(style="mh"), sim_config, cell.follower_model,
                                  cell.leader_model, cell.layout, seed, cell.follower.q)
        strategies.add(op.strategy.name)
    assert len(strategies) >= 3  # arc/direct x near/flip
    res = run_episode(1, sim_spec, sim_config, TeleoperatorConfig(style="mh"), bag_path=None)
    assert res.success, f"{res.reason} {res.events} {res.operator_log}"


def test_ph_operator_off_the_peg_axis_lines_up_and_hangs(sim_spec, sim_config):
    """hang_approach_offset_m: the ph operator arrives off the peg's axis (within the bounds, both sides) and
    still hangs the mug; 0 draws the ph strategy of before, the episode's other choices are the same."""
    def strategy(seed, offset_m):
        cell = SimCell(sim_config, sim_spec, seed=seed)
        return ScriptedTeleoperator(TeleoperatorConfig(hang_approach_offset_m=offset_m), sim_config,
                                    cell.follower_model, cell.leader_model, cell.layout, seed, cell.follower.q).strategy

    off = {seed: strategy(seed, 0.03) for seed in range(8)}
    for seed, st in off.items():
        plain = strategy(seed, 0.0)
        assert plain.approach_offset_m == plain.approach_rise_m == 0.0 and plain.name == "ph"
        assert st.speed_scale == plain.speed_scale and st.name == "ph"
        assert abs(st.approach_offset_m) <= 0.03 and abs(st.approach_rise_m) <= 0.015
    across = [st.approach_offset_m for st in off.values()]
    assert min(across) < -0.005 and max(across) > 0.005
    for seed in (int(np.argmin(across)), int(np.argmax(across))):
        res = run_episode(seed, sim_spec, sim_config, TeleoperatorConfig(hang_approach_offset_m=0.03), bag_path=None)
        assert res.success, f"seed {seed}: {res.reason} {res.events} {res.operator_log}"


def test_unreachable_plan_fails_the_episode_with_a_reason(sim_spec, sim_config):
    far = dataclasses.replace(sim_config, scene=dataclasses.replace(SceneConfig(), mug_x_m=(1.6, 1.7)))
    res = run_episode(0, sim_spec, far, TeleoperatorConfig(), bag_path=None)
    assert not res.written and not res.success
    assert res.reason.startswith("unreachable: approach") and "no solution" in res.reason


def test_bridge_stays_in_teleop_during_a_demo(sim_spec, sim_config, bridge_for):
    cell = SimCell(sim_config, sim_spec, seed=2)
    op = ScriptedTeleoperator(TeleoperatorConfig(), sim_config, cell.follower_model, cell.leader_model, cell.layout,
                              2, cell.follower.q)
    log = Log()
    bridge = bridge_for(cell)
    LockstepRunner(cell, bridge, op, [log], RunnerConfig(max_duration_s=2.0, render_images=False)).run()
    # The bridge starts holding and engages TELEOP within its first arbitration steps, then stays there.
    assert log.arb[0].mode in (Mode.HOLD, Mode.TELEOP)
    later = [a for a in log.arb if a.stamp_s >= 0.1]
    assert later and all(a.mode == Mode.TELEOP for a in later) and later[-1].leader_linked
    assert not log.images
    # The follower followed the leader the operator pushed.
    _, qf, ql = log.joints[-1]
    assert np.abs(qf[:4] - ql[:4]).max() < 0.05 and np.abs(ql - log.joints[0][2]).max() > 0.02


def test_operator_dwells_still_after_settling_before_the_hand_acts(sim_spec, sim_config, bridge_for):
    # A person looks before pressing the button: between "settled over the handle" and the first closing
    # command the follower is held for at least the configured dwell, so a policy replaying the demo through
    # the chunk executor (which lags the recorded follower) arrives before its hand closes.
    teleop = TeleoperatorConfig(settle_dwell_s=(0.4, 0.45))
    cell = SimCell(sim_config, sim_spec, seed=3)
    op = ScriptedTeleoperator(teleop, sim_config, cell.follower_model, cell.leader_model, cell.layout, 3,
                              cell.follower.q)
    log = Log()
    closing = []

    class Closing(RunObserver):
        def on_hand_command_applied(self, command):
            if command.grasp_velocity_rad_s > 0 and not closing:
                closing.append(command.stamp_s)

    LockstepRunner(cell, bridge_for(cell), op, [log, Closing()],
                   RunnerConfig(max_duration_s=6.0, render_images=False)).run()
    settled = [float(line.split("s ")[0][2:]) for line in op.log if "settle over the handle" in line]
    assert settled and closing, (op.log, closing)
    assert closing[0] - settled[0] >= 0.4 - 0.02 - 1e-9  # one hand-command period of slack
    # And the follower's grasp point stayed put over the dwell (the wrist creeps, the hand does not move).
    points = np.array([op.grasp_point_of(qf) for t, qf, _ in log.joints if settled[0] <= t <= closing[0]])
    assert len(points) > 100 and np.linalg.norm(points - points[0], axis=1).max() < 0.003  # m

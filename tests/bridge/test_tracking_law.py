"""The executor's tracking law on the simulated cell: precise at the soft gains, and still safe.

Precise: friction + inertia feed-forward and the bounded integral track a moving chunk far closer than the plain
PD at the same gains, and remove its static error. Safe: the integral never winds up while something holds the
arm (a push on the follower, the arm pressed against a joint limit, the operator sharing the arm through the
leader), it is dropped at every mode change and every rejected chunk, and every command stays within the torque
cap and the per-sample deviation clip.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tp_wam_bridge.config_io import ConfigError, from_dict
from tp_wam_bridge.control.config import BridgeConfig, ExecutorConfig
from tp_wam_bridge.model.wam import FOLLOWER_JOINTS
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import ChunkData
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import SimCellConfig

READY_Q = np.array([0.0, 0.75, 0.0, 1.95, 0.0, 0.44, 0.0])
SHIPPED = BridgeConfig()
PD_ONLY = dataclasses.replace(  # today's law before issue 14: the PD alone at the same gains
    SHIPPED.executor, ki=(0.0,) * 7, friction_coulomb_nm=(0.0,) * 7, friction_viscous_nm_s=(0.0,) * 7,
    inertia_feedforward=False)


def policy_config(executor: ExecutorConfig = SHIPPED.executor) -> BridgeConfig:
    return dataclasses.replace(SHIPPED, executor=executor,
                               arbitration=dataclasses.replace(SHIPPED.arbitration, initial_mode="POLICY"))


def chunk_of(target, stamp_s: float, sequence: int) -> ChunkData:
    """The chunk a perfect policy sends at stamp_s: rows on target(t) at their own times (16 rows, 8 executed)."""
    times = stamp_s + (np.arange(16) - 2 + 1) * 0.1
    return ChunkData(stamp_s, FOLLOWER_JOINTS, np.array([target(t) for t in times]), 0.1, 2, 8, sequence, 0.02)


def smooth_motion(t_s: float) -> np.ndarray:
    """Every joint out and back once over 4 s (from t = 0.5 s), then at rest."""
    amplitude = np.array([0.3, 0.25, 0.3, 0.3, 0.5, 0.5, 0.6])
    s = np.clip((t_s - 0.5) / 4.0, 0.0, 1.0)
    return READY_Q + amplitude * 0.5 * (1.0 - np.cos(2.0 * np.pi * s))


class Run:
    """The bridge core on the simulated cell, stepped by hand: chunks at 10 Hz (20 ms latency) and pushes."""

    def __init__(self, make_core, sim_spec, executor: ExecutorConfig = SHIPPED.executor, seed: int = 0):
        self.cell = SimCell(SimCellConfig(), sim_spec, seed=seed)
        self.core = make_core(policy_config(executor))
        self.records: list[dict] = []
        self._pending: list[tuple[float, ChunkData]] = []
        self._sequence = 0
        self._next_chunk_s = self.cell.t_s

    def run(self, duration_s: float, target=lambda t: READY_Q, follower_push=None, leader_push=None,
            chunks: bool = True) -> None:
        for _ in range(int(round(duration_s / self.cell.dt_s))):
            t = self.cell.t_s
            if chunks and t >= self._next_chunk_s - 1e-9:
                self.core.on_policy_status(t)  # the policy node's tick: its liveness signal
                self._pending.append((t + 0.02, chunk_of(target, t, self._sequence)))
                self._sequence += 1
                self._next_chunk_s += 0.1
            for item in [p for p in self._pending if p[0] <= t + 1e-9]:
                self._pending.remove(item)
                self.core.on_chunk(item[1])
            state = self.cell.state()
            cmd = self.core.control(state)
            fp = None if follower_push is None else follower_push(t)
            lp = None if leader_push is None else leader_push(t)
            self.records.append({"t": t, "q": state.follower.q_rad, "dq": state.follower.dq_rad_s,
                                 "cmd": cmd.follower, "target": target(t), "mode": self.core.mode,
                                 "integral": self.core.executor.integral_nm,
                                 "authority": self.core.takeover.authority.copy()})
            self.cell.step(cmd, leader_external_tau_nm=lp, follower_external_tau_nm=fp)

    def arrays(self, key: str, since_s: float = -np.inf, until_s: float = np.inf) -> np.ndarray:
        return np.array([r[key] for r in self.records if since_s <= r["t"] < until_s])


def assert_commands_within_the_clamps(run: Run, since_s: float = -np.inf) -> None:
    """Every POLICY command: the PD + feed-forward torque at the measured state within the cap, q_ref within the
    per-sample deviation clip of the measured position."""
    cap = np.asarray(SHIPPED.executor.torque_cap_nm)
    for r in run.records:
        if r["t"] < since_s or r["mode"] != Mode.POLICY:
            continue
        c = r["cmd"]
        tau = c.tau_nm + c.kp * (c.q_ref_rad - r["q"]) + c.kd * (c.dq_ref_rad_s - r["dq"])
        assert np.all(np.abs(tau) <= cap + 1e-9), (r["t"], tau)
        assert np.all(np.abs(c.q_ref_rad - r["q"]) <= SHIPPED.executor.max_deviation_rad + 1e-9), r["t"]


def test_the_shipped_law_tracks_a_moving_chunk_far_closer_than_the_pd(make_core, sim_spec):
    errors = {}
    for name, law in (("pd", PD_ONLY), ("shipped", SHIPPED.executor)):
        run = Run(make_core, sim_spec, law)
        run.run(6.0, smooth_motion)
        assert all(m == Mode.POLICY for m in run.arrays("mode", 0.3))
        err = np.abs(run.arrays("q", 0.6) - run.arrays("target", 0.6))
        errors[name] = (np.sqrt(np.mean(err[: int(4.0 / 0.002)] ** 2, axis=0)), err[-1])
        if name == "shipped":
            assert_commands_within_the_clamps(run)
    (rms_pd, end_pd), (rms_new, end_new) = errors["pd"], errors["shipped"]
    # While moving: under half the PD's error on every joint, under a fifth on the wrist. (What is left on
    # J1-J4 is mostly the teleop share toward the lagging leader: the push estimate reads the coupling's lag
    # as a light push, issue 16.)
    assert np.all(rms_new < 0.45 * rms_pd), (rms_new, rms_pd)
    assert np.all(rms_new[4:] < 0.2 * rms_pd[4:]), (rms_new, rms_pd)
    # At rest, 1.5 s after the motion: the PD keeps its friction error (wrist: Coulomb / kp = 0.1 / 5 rad at
    # most), the integral removes it.
    assert np.max(end_pd[4:]) > 0.01
    assert np.all(end_new < 3e-3), end_new


def held_and_released(make_core, sim_spec, law: ExecutorConfig, joint: int, push_nm: float) -> Run:
    """Policy holding the ready pose; a push on one follower joint from 1 s to 6 s (ramped in over 0.2 s)."""
    run = Run(make_core, sim_spec, law)

    def push(t):
        tau = np.zeros(7)
        if 1.0 <= t < 6.0:
            tau[joint] = push_nm * min(1.0, (t - 1.0) / 0.2)
        return tau

    run.run(8.0, follower_push=push)
    return run


def overshoot_after_release(run: Run, joint: int, push_nm: float) -> float:
    after = run.arrays("q", 6.0)[:, joint] - READY_Q[joint]
    return max(0.0, float(-(np.sign(push_nm) * after).min()))


@pytest.mark.parametrize("joint, push_nm, pressed_to_limit", [
    (0, 4.0, False),  # J1 held off by a push the PD alone resists (cap 8 N m)
    (5, 0.5, False),  # J6 (wrist, kp 5) held off by a push within its 0.9 N m cap
    (4, 1.5, True),  # J5 pushed beyond its 0.9 N m cap: pressed against its joint limit for 5 s
])
def test_a_5_s_push_does_not_wind_up_the_integral(make_core, sim_spec, joint, push_nm, pressed_to_limit):
    cfg = SHIPPED.executor
    run = held_and_released(make_core, sim_spec, cfg, joint, push_nm)
    assert all(m == Mode.POLICY for m in run.arrays("mode", 0.3))
    integral = run.arrays("integral")
    assert np.all(np.abs(integral) <= np.asarray(cfg.integral_limit_nm) + 1e-12)
    held = run.arrays("integral", 2.0, 6.0)[:, joint]
    q_held = run.arrays("q", 2.0, 6.0)[:, joint]
    if pressed_to_limit:
        assert q_held.min() >= run.core.follower_model.upper_rad[joint] - 1e-6  # at the stop all along
        assert np.all(np.abs(held) <= np.abs(held[0]) + 1e-15)  # never grows while pressed there
    else:
        # The integral pushes back as an integral does, but within its bound: the arm stays held off.
        assert np.abs(q_held - READY_Q[joint]).min() > 1e-3
    # Released: every command within the clamps, and the arm back at its target, swinging past it no further
    # than the plain PD does after the same push plus what the bounded integral can add: its bound is a torque
    # step, whose static deflection is bound / kp, and a second-order step response peaks below twice that.
    assert_commands_within_the_clamps(run, since_s=6.0)
    pd = held_and_released(make_core, sim_spec, PD_ONLY, joint, push_nm)
    overshoot, overshoot_pd = overshoot_after_release(run, joint, push_nm), overshoot_after_release(pd, joint, push_nm)
    assert overshoot <= overshoot_pd + 2.0 * cfg.integral_limit_nm[joint] / cfg.kp[joint], (overshoot, overshoot_pd)
    assert abs(run.records[-1]["q"][joint] - READY_Q[joint]) < 5e-3
    q_ref = np.array([r["cmd"].q_ref_rad for r in run.records if r["t"] >= 6.0])
    assert np.abs(np.diff(q_ref, axis=0)).max() < 0.01  # no setpoint jump at the release


def test_the_operator_sharing_the_arm_freezes_the_integral_and_a_takeover_drops_it(make_core, sim_spec):
    arb = SHIPPED.arbitration
    run = Run(make_core, sim_spec)
    threshold = run.core.takeover.threshold_nm[0]

    def lean(t):  # the operator leans on the leader's J1 below the takeover threshold for 5 s
        tau = np.zeros(7)
        if 1.0 <= t < 6.0:
            tau[0] = 0.6 * threshold * min(1.0, (t - 1.0) / 0.3)
        return tau

    run.run(8.0, smooth_motion, leader_push=lean)
    modes = run.arrays("mode", 0.3)
    assert all(m == Mode.POLICY for m in modes), "a push below the threshold must not take over"
    authority = run.arrays("authority")
    leaned = authority < SHIPPED.executor.integral_min_authority  # (cycles, J1-J4)
    assert leaned.any(axis=1).sum() > 0.5 / 0.002, "the lean should share the arm for a while"
    assert arb.takeover_authority < authority.min() < 0.9
    integral = np.abs(run.arrays("integral")[:, :4])
    # Where the operator leans the integral never grows (it may unwind); a cycle steps with the authority the
    # cycle before it left.
    k, j = np.nonzero(leaned[:-1])
    assert np.all(integral[k + 1, j] <= integral[k, j] + 1e-15)
    assert_commands_within_the_clamps(run)
    # Then the operator pushes harder and takes over: the integral is gone with the mode change.
    run.run(3.0, smooth_motion, leader_push=lambda t: np.array([2.0 * threshold, 0, 0, 0, 0, 0, 0]))
    assert run.core.mode == Mode.TELEOP
    assert run.core.arbitration_state().reason.startswith("operator takeover: J1 authority")
    np.testing.assert_array_equal(run.core.executor.integral_nm, 0.0)


def test_a_rejected_chunk_and_a_hold_leave_no_integral(make_core, sim_spec):
    run = Run(make_core, sim_spec)
    lean = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.25, 0.1])  # a steady load on the wrist the integral takes over
    run.run(2.0, follower_push=lambda t: lean)
    before = run.core.executor.integral_nm.copy()
    assert np.abs(before[5]) > 0.1 and np.abs(before[6]) > 0.05
    bad = chunk_of(lambda t: READY_Q, run.cell.t_s, 999)
    bad = dataclasses.replace(bad, positions=np.where(np.arange(7) == 2, np.nan, bad.positions))
    assert run.core.on_chunk(bad) is False
    run.run(0.002, follower_push=lambda t: lean, chunks=False)
    np.testing.assert_array_equal(run.records[-1]["integral"], 0.0)
    # Built up again, then the policy stops: the chunk goes stale, HOLD, and the integral is dropped.
    run.run(1.0, follower_push=lambda t: lean)
    assert np.abs(run.core.executor.integral_nm[5]) > 0.1
    run.run(1.0, follower_push=lambda t: lean, chunks=False)
    assert run.core.mode == Mode.HOLD
    np.testing.assert_array_equal(run.core.executor.integral_nm, 0.0)
    assert_commands_within_the_clamps(run)


def test_the_tracking_law_config_is_checked_naming_the_key():
    good = {"ki": [1.0] * 7}
    assert from_dict(ExecutorConfig, good).ki == (1.0,) * 7
    with pytest.raises(ConfigError, match=r"ki\[2\]"):
        from_dict(ExecutorConfig, {"ki": [1.0, 1.0, -1.0, 1.0, 1.0, 1.0, 1.0]})
    with pytest.raises(ConfigError, match=r"integral_limit_nm\[4\].*torque cap"):
        from_dict(ExecutorConfig, {"integral_limit_nm": [1.0, 1.0, 1.0, 1.0, 2.0, 0.1, 0.1]})
    with pytest.raises(ConfigError, match="friction_coulomb_nm"):
        from_dict(ExecutorConfig, {"friction_coulomb_nm": [float("nan")] + [0.0] * 6})
    with pytest.raises(ConfigError, match="integral_band_rad"):
        from_dict(ExecutorConfig, {"integral_band_rad": [0.03] * 6 + [0.0]})
    with pytest.raises(ConfigError, match="inertia_feedforward"):
        from_dict(ExecutorConfig, {"inertia_feedforward": "yes"})


def test_the_main_job_executes_with_the_shipped_law_and_checks_it_at_the_edge():
    from tp_policy_node.pipeline.config import MainJobConfig

    assert from_dict(MainJobConfig, {}).executor == SHIPPED.executor
    with pytest.raises(ConfigError, match=r"job\.yaml: executor\.integral_limit_nm\[4\]: .* exceeds the torque cap"):
        from_dict(MainJobConfig, {"executor": {"integral_limit_nm": [1, 1, 1, 1, 2, 0.1, 0.1]}}, source="job.yaml")
    with pytest.raises(ConfigError, match=r"executor\.feedforward_cap_fraction"):
        from_dict(MainJobConfig, {"executor": {"feedforward_cap_fraction": 1.5}})


def test_the_operator_share_scales_the_whole_policy_torque_feed_forward_included():
    """What reaches the arm while shared is (1 - w) of the policy's torque, integral and feed-forward included, plus
    w of the teleop coupling's, at every measured state (blend_references, as _share_with_operator uses it)."""
    from tp_wam_bridge.control.setpoint import blend_references, reference

    rng = np.random.default_rng(3)
    e = SHIPPED.executor
    for _ in range(50):
        pol = reference(rng.normal(size=7), rng.normal(size=7), e.kp, e.kd, rng.normal(size=7))
        tel = reference(rng.normal(size=7), rng.normal(size=7), SHIPPED.teleop.follower_kp, SHIPPED.teleop.follower_kd)
        w = np.zeros(7)
        w[:4] = rng.uniform(0, 1, size=4)  # 1 - authority on J1-J4
        q, dq = rng.normal(size=7), rng.normal(size=7)
        mixed = blend_references(w, pol, tel).torque_at(q, dq)
        np.testing.assert_allclose(mixed, (1 - w) * pol.torque_at(q, dq) + w * tel.torque_at(q, dq), atol=1e-9)

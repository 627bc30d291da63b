"""Arm dynamics at 500 Hz: stability at the stock gains, gravity compensation, clamping, torque limits, faults."""

from __future__ import annotations

import numpy as np
import pytest

from tp_wam_bridge.cell_io import ArmCommand, CellCommand
from tp_wam_bridge.model.wam import follower_model
from tp_wam_bridge.sim.arm import ArmDynamics, SimFault
from tp_wam_bridge.sim.config import READY_Q_RAD, ArmSimConfig

DT = 0.002


def _arm(model=None):
    cfg = ArmSimConfig(READY_Q_RAD)
    return ArmDynamics(model or follower_model(), np.array(READY_Q_RAD), np.array(cfg.viscous_damping_nm_s),
                       np.array(cfg.coulomb_friction_nm))


def test_stock_gains_track_step_targets_for_two_minutes():
    arm = _arm()
    rng = np.random.default_rng(0)
    q0 = np.array(READY_Q_RAD)
    target = q0.copy()
    max_speed, worst_error = 0.0, 0.0
    steps = int(120.0 / DT)
    for k in range(steps):
        if k % 1500 == 0:  # every 3 s a 0.1 rad step on every joint at once, alternating around q0
            target = q0 + rng.choice([-0.1, 0.1], size=7) if (k // 1500) % 2 == 0 else q0
        arm.step(ArmCommand(q_ref_rad=target), DT)  # kp/kd None: the stock libbarrett gains
        max_speed = max(max_speed, float(np.abs(arm.dq).max()))
        assert arm.arm.within_limits(arm.q)
        if k % 1500 == 1499:
            worst_error = max(worst_error, float(np.abs(target - arm.q).max()))
    assert max_speed < 10.0, f"a joint reached {max_speed:.2f} rad/s"
    # Settled at each target within 3 s (friction leaves a small offset at the light, low-gain wrist).
    assert worst_error < 0.02


def test_gravity_compensation_holds_the_arm():
    arm = _arm()
    q0 = arm.q.copy()
    for _ in range(1000):
        arm.step(ArmCommand(tau_nm=np.zeros(7)), DT)  # pure gravity compensation, no PD
    assert np.abs(arm.q - q0).max() < 1e-3


def test_without_gravity_compensation_the_arm_falls():
    arm = _arm()
    q0 = arm.q.copy()
    for _ in range(250):
        arm.step(ArmCommand(tau_nm=np.zeros(7), gravity_comp=False), DT)
    assert np.abs(arm.q - q0).max() > 0.05


def test_target_beyond_the_limits_is_clamped_never_followed():
    arm = _arm()
    target = np.array(READY_Q_RAD)
    target[0] = 4.0  # J1 stop is 2.6 rad
    target[3] = -3.0  # J4 stop is -0.9 rad
    for _ in range(3000):
        arm.step(ArmCommand(q_ref_rad=target, kp=np.array([40.0, 900, 400, 40, 20, 20, 5]),
                            kd=np.array([8.0, 20, 5, 4, 0.5, 0.5, 0.05])), DT)
        assert np.all(arm.q <= arm.arm.upper_rad + 1e-12) and np.all(arm.q >= arm.arm.lower_rad - 1e-12)
    assert abs(arm.q[0] - 2.6) < 0.01 and abs(arm.q[3] + 0.9) < 0.01


def test_torque_limits_apply_on_top_of_gravity():
    arm = _arm()
    applied = arm.motor_torque(ArmCommand(q_ref_rad=np.array(READY_Q_RAD) + 1.0))
    g = arm.arm.gravity(arm.q)
    fb = applied.motor_nm - g
    assert np.all(np.abs(fb) <= arm.arm.torque_limit_nm + 1e-9)
    assert np.all(np.abs(applied.motor_nm) <= arm.arm.motor_limit_nm + 1e-9)
    assert applied.saturated.all()


@pytest.mark.parametrize("field", ["q_ref_rad", "tau_nm", "kp"])
def test_nan_command_stops_the_cell(cell, field):
    q = cell.follower.q.copy()
    values = {"q_ref_rad": q.copy(), "tau_nm": np.zeros(7), "kp": np.full(7, 10.0)}
    values[field][2] = np.nan
    bad = CellCommand(ArmCommand(**values), ArmCommand(tau_nm=np.zeros(7)))
    with pytest.raises(SimFault, match=rf"follower command {field} is not finite for joints \['wam_j3'\]"):
        cell.step(bad)
    # The sim stays stopped: no later command is integrated from a poisoned state.
    good = CellCommand(ArmCommand(tau_nm=np.zeros(7)), ArmCommand(tau_nm=np.zeros(7)))
    with pytest.raises(SimFault, match="simulation stopped"):
        cell.step(good)
    assert np.all(np.isfinite(cell.state().follower.q_rad))


def test_nan_operator_torque_stops_the_cell(cell):
    cmd = CellCommand(ArmCommand(tau_nm=np.zeros(7)), ArmCommand(tau_nm=np.zeros(7)))
    push = np.zeros(7)
    push[5] = np.inf
    with pytest.raises(SimFault, match=r"leader external torque is not finite for joints \['wrist_j2'\]"):
        cell.step(cmd, push)


def test_wrong_command_shape_is_a_clear_error(cell):
    cmd = CellCommand(ArmCommand(q_ref_rad=np.zeros(6)), ArmCommand(tau_nm=np.zeros(7)))
    with pytest.raises(SimFault, match=r"follower command q_ref_rad has shape \(6,\)"):
        cell.step(cmd)

"""Teleoperation in the simulated cell: the scripted operator drives the leader, the bridge the follower."""

from __future__ import annotations

import numpy as np
import pytest

from tp_wam_bridge.control.bridge_core import BridgeCore
from tp_wam_bridge.control.config import BridgeConfig
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import SimCellConfig
from tp_wam_bridge.sim.lockstep import LockstepRunner, RunnerConfig, RunObserver
from tp_wam_bridge.sim.teleoperator import ScriptedTeleoperator, TeleoperatorConfig

# Stated tracking error of the coupling in the simulated cell while the operator reaches for the mug.
# (Measured: J1-J4 p99 0.006 rad; wrist p50 0.043, p99 0.077 rad: the lab's wrist gains kp (10, 10, 2.5) against
# the simulated Coulomb friction (0.1, 0.1, 0.05 N m) leave a 10-20 mrad dead band per joint.)
ARM_P99_RAD = 0.02  # J1-J4, 99th percentile
ARM_MAX_RAD = 0.05
WRIST_P99_RAD = 0.1  # wrist orientation relative to the forearm (follower J5-J7 vs exoskeleton)


class _Record(RunObserver):
    def __init__(self, follower, leader):
        self.follower, self.leader = follower, leader
        self.arm_err, self.wrist_err, self.modes = [], [], []

    def on_joint_states(self, state):
        self.arm_err.append(np.abs(state.follower.q_rad[:4] - state.leader.q_rad[:4]))
        # Independent check of the orientation match: both wrists with J1-J4 at zero.
        qf = np.zeros(7)
        ql = np.zeros(7)
        qf[4:] = state.follower.q_rad[4:]
        ql[4:] = state.leader.q_rad[4:]
        rf = self.follower.fk(qf)[1]
        rl = self.leader.fk(ql)[1]
        cos = np.clip((np.trace(rf.T @ rl) - 1.0) / 2.0, -1.0, 1.0)
        self.wrist_err.append(np.arccos(cos))

    def on_arbitration(self, arbitration):
        self.modes.append(arbitration.mode)


@pytest.fixture(scope="module")
def teleop_run(sim_spec):
    cfg = SimCellConfig()
    cell = SimCell(cfg, sim_spec, seed=1)
    core = BridgeCore(BridgeConfig(), sim_spec, cell.follower_model, cell.leader_model)
    operator = ScriptedTeleoperator(TeleoperatorConfig(), cfg, cell.follower_model, cell.leader_model, cell.layout,
                                    1, cell.follower.q)
    record = _Record(cell.follower_model, cell.leader_model)
    result = LockstepRunner(cell, core, operator, [record],
                            RunnerConfig(max_duration_s=5.0, render_images=False)).run()
    return core, record, result, cell


def test_follower_tracks_the_leader(teleop_run):
    core, record, result, cell = teleop_run
    assert result.fault is None
    err = np.array(record.arm_err)
    wrist = np.array(record.wrist_err)
    assert result.steps == 2500
    # The operator really moved the arm (otherwise tracking is trivial).
    moved = np.max(np.abs(cell.leader.q - np.array(SimCellConfig().dynamics.leader.initial_q_rad)))
    assert moved > 0.2, f"the operator hardly moved the leader ({moved:.3f} rad)"
    assert np.percentile(err, 99) < ARM_P99_RAD, np.percentile(err, 99, axis=0)
    assert err.max() < ARM_MAX_RAD, err.max(axis=0)
    assert np.percentile(wrist, 99) < WRIST_P99_RAD
    assert core.status().coupling_phase == "coupled"


def test_teleop_stays_teleop(teleop_run):
    core, record, _, _ = teleop_run
    assert Mode.TELEOP in record.modes
    history = core.mode_history()
    assert [(c.previous, c.mode) for c in history] == [(Mode.HOLD, Mode.TELEOP)]
    assert core.arbitration_state().leader_linked

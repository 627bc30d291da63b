"""Fixtures for the bridge tests: the WAM models, a default bridge, kinematic cell states."""

from __future__ import annotations

import numpy as np
import pytest

from tp_wam_bridge.cell_io import ArmState, CellState, HandState
from tp_wam_bridge.control.bridge_core import BridgeCore
from tp_wam_bridge.control.config import BridgeConfig
from tp_wam_bridge.model.wam import follower_model, leader_model

READY_Q = np.array([0.0, 0.75, 0.0, 1.95, 0.0, 0.44, 0.0])


@pytest.fixture(scope="session")
def models():
    return follower_model(), leader_model()


@pytest.fixture()
def make_core(sim_spec, models):
    def make(config: BridgeConfig | None = None) -> BridgeCore:
        return BridgeCore(config or BridgeConfig(), sim_spec, *models)

    return make


@pytest.fixture()
def state_at():
    """state_at(t_s, q_follower, q_leader=None, ...) -> CellState (see _cell_state)."""
    return _cell_state


def _cell_state(t_s, q_follower, q_leader=None, dq_follower=None, dq_leader=None, leader_stamp_s=None) -> CellState:
    """A measured state: both arms at rest unless velocities are given; the leader stamped at t unless told."""
    qf = np.asarray(q_follower, dtype=np.float64)
    ql = qf.copy() if q_leader is None else np.asarray(q_leader, dtype=np.float64)
    dqf = np.zeros(7) if dq_follower is None else np.asarray(dq_follower, dtype=np.float64)
    dql = np.zeros(7) if dq_leader is None else np.asarray(dq_leader, dtype=np.float64)
    return CellState(
        t_s=t_s,
        follower=ArmState(t_s, qf, dqf),
        leader=ArmState(t_s if leader_stamp_s is None else leader_stamp_s, ql, dql),
        hand=HandState(t_s, np.zeros(4), np.zeros(4)),
    )


class KinematicCell:
    """A plant that reaches every commanded follower setpoint exactly (perfect position tracking).

    Lets the tests check the bridge's setpoint logic without dynamics in the way; the leader is scripted
    (`leader_q`) and can be frozen to cut the link. A live policy node is beside it: its status reaches the
    bridge at 10 Hz until `policy_alive` is set False. Real dynamics are tested with the simulated cell.
    """

    def __init__(self, q0, period_s: float = 0.002):
        self.t = 0.0
        self.period_s = period_s
        self.qf = np.asarray(q0, dtype=np.float64).copy()
        self.dqf = np.zeros(7)
        self.ql = self.qf.copy()
        self.dql = np.zeros(7)
        self.leader_stamp = 0.0
        self.leader_frozen = False
        self.policy_alive = True
        self.commands = []
        self.states = []

    def state(self) -> CellState:
        if not self.leader_frozen:
            self.leader_stamp = self.t
        return CellState(
            t_s=self.t,
            follower=ArmState(self.t, self.qf.copy(), self.dqf.copy()),
            leader=ArmState(self.leader_stamp, self.ql.copy(), self.dql.copy()),
            hand=HandState(self.t, np.zeros(4), np.zeros(4)),
        )

    def step(self, core, leader_q=None):
        if leader_q is not None and not self.leader_frozen:
            q = np.asarray(leader_q, dtype=np.float64)
            self.dql = (q - self.ql) / self.period_s
            self.ql = q.copy()
        st = self.state()
        if self.policy_alive and abs(self.t * 10 - round(self.t * 10)) < 1e-6:
            core.on_policy_status(self.t)
        cmd = core.control(st)
        self.states.append(st)
        self.commands.append(cmd)
        if cmd.follower.q_ref_rad is not None:
            self.dqf = np.asarray(cmd.follower.dq_ref_rad_s, dtype=np.float64).copy()
            self.qf = np.asarray(cmd.follower.q_ref_rad, dtype=np.float64).copy()
        self.t = round(self.t + self.period_s, 9)
        return st, cmd

    def run(self, core, duration_s: float, leader_q=None):
        for _ in range(int(round(duration_s / self.period_s))):
            self.step(core, leader_q(self.t) if callable(leader_q) else leader_q)


@pytest.fixture()
def kinematic_cell():
    return KinematicCell

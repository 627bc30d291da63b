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

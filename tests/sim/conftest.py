"""Fixtures for the simulated-cell tests: the default sim config, a fresh cell, a bridge-core factory."""

from __future__ import annotations

import pytest

from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import SimCellConfig


@pytest.fixture(scope="session")
def sim_config():
    return SimCellConfig()


@pytest.fixture()
def cell(sim_config, sim_spec):
    return SimCell(sim_config, sim_spec, seed=3)


@pytest.fixture()
def bridge_for():
    """bridge_for(cell) -> the real bridge core (TELEOP) on the cell's models."""
    from tp_wam_bridge.control.bridge_core import BridgeCore
    from tp_wam_bridge.control.config import load_bridge_config

    def make(cell):
        return BridgeCore(load_bridge_config(), cell.spec, cell.follower_model, cell.leader_model)

    return make

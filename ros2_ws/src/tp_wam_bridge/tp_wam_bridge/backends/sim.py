"""The `sim` backend: the simulated cell (sim.cell.SimCell) behind the Backend interface.

Each write steps the cell by one control period, so the loop drives simulated time: in lockstep as fast as
the CPU allows, in real time at the wall-clock rate. An optional Operator (the simulated human) pushes on the
leader; its hand-button presses go to `on_hand_command` (the bridge's, as /bhand/command would).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tp_wam_bridge.cell_io import CellCommand, CellState, Operator
from tp_wam_bridge.msgs.convert import HandCommandData


class SimBackend:
    name = "sim"

    def __init__(self, cell, operator: Operator | None = None,
                 on_hand_command: Callable[[HandCommandData], None] | None = None):
        self.cell = cell
        self.operator = operator
        self.on_hand_command = on_hand_command
        self._push: np.ndarray | None = None
        self.operator_done = False

    def open(self) -> None:
        pass

    def read(self) -> CellState:
        state = self.cell.state()
        self._push = None
        if self.operator is not None:
            action = self.operator.act(state)
            self._push = action.leader_external_tau_nm
            self.operator_done = self.operator_done or action.done
            if action.hand_command is not None and self.on_hand_command is not None:
                self.on_hand_command(action.hand_command)
        return state

    def write(self, command: CellCommand) -> None:
        self.cell.step(command, self._push)

    def close(self) -> None:
        pass

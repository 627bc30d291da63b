"""The backend interface: where the bridge's 500 Hz loop reads the cell's state and writes its commands.

A backend is opened once, then read and written once per control cycle by the loop's thread; `read` and
`write` never block for long (the real-time loop cannot wait on a network or a serial line). What a backend
cannot measure it reports as stale: a state whose stamp does not advance means no fresh data, and the bridge
holds the arm (link monitors in control/link.py).

- `sim` (backends/sim.py): the simulated cell, stepped one period per write.
- `udp` (backends/udp.py): datagrams to a libbarrett-side real-time server (protocol: docs/udp_protocol.md).
- `barrett_ros2` (backends/barrett_ros2.py + nodes/barrett_ros2_backend.py): Barrett's ROS 2 driver topics.
"""

from __future__ import annotations

from typing import Protocol

from tp_wam_bridge.cell_io import CellCommand, CellState, HandState
from tp_wam_bridge.msgs.convert import HandCommandData

BACKENDS = ("sim", "udp", "barrett_ros2")


class BackendError(RuntimeError):
    """A backend cannot be opened or has lost its hardware for good."""


class Backend(Protocol):
    name: str

    def open(self) -> None:
        """Connect; returns once a first state is available (raises BackendError otherwise)."""

    def read(self) -> CellState:
        """The newest state (stamps unchanged when nothing new arrived)."""

    def write(self, command: CellCommand) -> None:
        """Send one cycle's commands (never blocks on the hardware)."""

    def close(self) -> None:
        """Release the hardware (the real side holds the arm on its own command timeout)."""


class HandDevice(Protocol):
    """A BarrettHand reachable outside the arm backend (the serial client's driver, or a simulated hand)."""

    def command_velocity(self, command: HandCommandData) -> None:
        """Non-blocking: the newest command replaces the previous one."""

    def state(self) -> HandState | None:
        """The newest measured hand state (None before the first)."""

"""What flows between the cell (simulated or real) and its controllers, one control cycle at a time.

These small dataclasses are the contract between the simulated cell (`tp_wam_bridge.sim`), the hardware
backends (`tp_wam_bridge.backends`), the bridge core (`tp_wam_bridge.control`) and the lockstep runner:

- a backend or the simulator produces a `CellState` each cycle (500 Hz);
- a `Controller` (the bridge core) turns it into a `CellCommand`;
- in simulation an `Operator` (the scripted teleoperator, i.e. the human) pushes on the leader and presses
  the hand buttons, which the bridge receives exactly as it would receive /bhand/command on the cell.

Arrays are float64 numpy arrays in joint order of the cell spec; angles in rad, torques in N m.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from tp_wam_bridge.msgs.convert import HandCommandData


@dataclass(frozen=True)
class ArmState:
    """Measured state of one arm at `stamp_s`."""

    stamp_s: float
    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    tau_nm: np.ndarray | None = None  # applied / measured joint torque, where the backend knows it


@dataclass(frozen=True)
class ArmCommand:
    """What one arm is asked to do for one control cycle.

    The backend applies  tau = tau_nm + kp (q_ref - q) + kd (dq_ref - dq) + g(q) [if gravity_comp],
    then clamps to its torque limits. With q_ref None the PD term is zero (pure torque control);
    kp/kd None mean the backend's stock gains. A position-only backend (Barrett's ROS 2 driver) uses q_ref
    and ignores the rest.
    """

    tau_nm: np.ndarray | None = None
    q_ref_rad: np.ndarray | None = None
    dq_ref_rad_s: np.ndarray | None = None
    kp: np.ndarray | None = None
    kd: np.ndarray | None = None
    gravity_comp: bool = True


@dataclass(frozen=True)
class HandState:
    """BarrettHand joint state (spread, f1, f2, f3) at `stamp_s`."""

    stamp_s: float
    q_rad: np.ndarray
    dq_rad_s: np.ndarray


@dataclass(frozen=True)
class CellState:
    """Everything measured in one control cycle."""

    t_s: float
    follower: ArmState
    leader: ArmState
    hand: HandState


@dataclass(frozen=True)
class CellCommand:
    """Everything commanded in one control cycle; `hand` None keeps the last hand command."""

    follower: ArmCommand
    leader: ArmCommand
    hand: HandCommandData | None = None


class Controller(Protocol):
    """Turns measured state into commands once per control cycle (the bridge core implements this)."""

    def control(self, state: CellState) -> CellCommand: ...


@dataclass(frozen=True)
class OperatorAction:
    """What the (simulated) human does in one cycle: push the leader, press the hand buttons."""

    leader_external_tau_nm: np.ndarray  # torque the human's hand applies on the leader's joints
    hand_command: HandCommandData | None = None  # the teleop device's /bhand/command, None = unchanged
    done: bool = False  # the operator considers the demo finished


class Operator(Protocol):
    """The human at the leader (the scripted teleoperator in simulation)."""

    def act(self, state: CellState) -> OperatorAction: ...

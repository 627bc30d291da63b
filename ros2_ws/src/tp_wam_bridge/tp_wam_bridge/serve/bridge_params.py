"""The bridge node's parameters and the backend they select (ROS-free, except barrett_ros2's transport).

    ros2 run tp_wam_bridge bridge --ros-args -p backend:=udp -p udp.host:=192.168.1.20
    ros2 run tp_wam_bridge bridge --ros-args -p backend:=sim                # beside a running sim_cell node
    ros2 run tp_wam_bridge bridge --ros-args -p backend:=sim -p sim.link:=local   # headless, in-process

Backends (tp_wam_bridge.backends):
- `sim`: the simulated cell. `sim.link: udp` (default) talks to the sim_cell node, which runs the simulated
  arms behind the same datagram protocol as the real server and renders the cameras; `sim.link: local` runs a
  SimCell inside the bridge (no cameras), optionally with the scripted teleoperator on the leader.
- `udp`: the libbarrett-side real-time server on the WAM PC (docs/udp_protocol.md).
- `barrett_ros2`: Barrett's ROS 2 driver topics (the rclpy transport lives in the node adapter).
A BarrettHand on this PC's serial port (`hand.port`) replaces the backend's own hand.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.control.config import BridgeConfig, load_bridge_config, position_only
from tp_wam_bridge.serve.params import param

SIM_PORT = 15510  # the sim_cell node's simulated "real-time server"
UDP_PORT = 15500  # the libbarrett-side server's default


@dataclass(frozen=True)
class SimLinkParams:
    link: Literal["udp", "local"] = param("udp", "udp: the sim_cell node's cell; local: a headless cell in here")
    host: str = param("127.0.0.1", "sim_cell node address (link udp)")
    port: int = param(SIM_PORT, "sim_cell node UDP port (link udp)", min=1, max=65535)
    seed: int = param(0, "scene seed (link local)", min=0, max=2**31 - 1)
    config: str = param("", "simulated cell YAML (link local; '' = built-in)")
    operator: Literal["none", "ph", "mh"] = param("none", "scripted teleoperator on the leader (link local)")


@dataclass(frozen=True)
class UdpParams:
    host: str = param("127.0.0.1", "real-time server address")
    port: int = param(UDP_PORT, "real-time server UDP port", min=1, max=65535)
    local_host: str = param("127.0.0.1", "address this side binds (the interface toward the server)")
    local_port: int = param(0, "port this side binds (0 = any free one)", min=0, max=65535)
    connect_timeout_s: float = param(2.0, "wait this long for the first state at start [s]", min=0.1, max=60.0)


@dataclass(frozen=True)
class BarrettRos2Params:
    joint_states_topic: str = param("/joint_states", "Barrett driver's joint states (q1..q7 + hand joints)")
    command_topic: str = param("/wam/RTJointPositionCMD", "Barrett driver's streamed joint targets")
    rate_limit_rad_s: float = param(1.0, "rate limit sent with every target [rad/s]", min=0.01, max=10.0)


@dataclass(frozen=True)
class HandParams:
    port: str = param("", "BarrettHand serial port, e.g. /dev/ttyUSB0 ('' = the backend's hand)")
    baudrate: int = param(9600, "BarrettHand baud rate", min=1200, max=115200)


@dataclass(frozen=True)
class BridgeNodeParams:
    spec: str = param("cell_sim", "cell spec: built-in name (cell_sim, cell_real) or YAML path")
    backend: Literal["sim", "udp", "barrett_ros2"] = param("sim", "where the arms are: sim | udp | barrett_ros2")
    config: str = param("", "bridge gains/limits/timeouts YAML ('' = the built-in bridge_default.yaml)")
    initial_mode: Literal["", "TELEOP", "HOLD", "POLICY"] = param("", "mode requested at start ('' = config's)")
    publish_queue: int = param(5000, "messages buffered toward the publisher thread", min=100, max=1_000_000)
    leader_wrist_axes: str = param("", "the exoskeleton's three joint axes, e.g. 'z,y,z' ('' = the model default)")
    sim: SimLinkParams = SimLinkParams()
    udp: UdpParams = UdpParams()
    barrett_ros2: BarrettRos2Params = BarrettRos2Params()
    hand: HandParams = HandParams()


def wrist_axes(params: BridgeNodeParams) -> tuple[str, ...] | None:
    """The leader exoskeleton's axes from 'z,y,z' ('' = the model default); each 'x', 'y', 'z' or '-x', ..."""
    if not params.leader_wrist_axes:
        return None
    axes = tuple(a.strip() for a in params.leader_wrist_axes.split(","))
    if len(axes) != 3 or any(a.lstrip("-") not in ("x", "y", "z") for a in axes):
        raise ConfigError("leader_wrist_axes", f"expected three axes like 'z,y,z', got {params.leader_wrist_axes!r}")
    return axes


def arm_models(params: BridgeNodeParams, spec: CellSpec, cell=None):
    """(follower, leader) models for the bridge core: the simulated cell's own, or built for the real arms."""
    if cell is not None:
        return cell.follower_model, cell.leader_model
    from tp_wam_bridge.model.wam import follower_model, leader_model

    axes = wrist_axes(params)
    leader = leader_model(joint_names=spec.leader.joints) if axes is None else leader_model(axes, spec.leader.joints)
    return follower_model(with_hand=True, joint_names=spec.follower.joints), leader


def bridge_config_for(params: BridgeNodeParams) -> BridgeConfig:
    """The bridge core's configuration: the YAML (or built-in), with the initial mode overridden if asked."""
    try:
        config = load_bridge_config(params.config or None)
    except ConfigError as exc:
        raise ConfigError("config", str(exc)) from None
    if params.initial_mode:
        config = replace(config, arbitration=replace(config.arbitration, initial_mode=params.initial_mode))
    if params.backend == "barrett_ros2":  # position-only: the executor's torque terms cannot reach the arm
        config = replace(config, executor=position_only(config.executor))
    return config


@dataclass
class BackendSetup:
    backend: object  # tp_wam_bridge.backends.base.Backend
    cell: object | None = None  # the in-process SimCell (sim.link local)
    hand: object | None = None  # the BarrettHand driver (hand.port given)
    stepped: bool = False  # the loop runs one cycle per state of the backend (`wait_for_state`): sim_cell on sim time

    def close(self) -> None:
        try:
            self.backend.close()
        finally:
            if self.hand is not None:
                self.hand.stop()


def make_backend(
    params: BridgeNodeParams,
    spec: CellSpec,
    clock: Callable[[], float] = time.time,
    on_hand_command: Callable | None = None,
    sim_time: bool = False,
) -> BackendSetup:
    """The backend `params` selects (not opened). `clock` stamps received states (the node's ROS clock);
    `on_hand_command` receives a local scripted teleoperator's button presses (the bridge's /bhand/command).
    `sim_time` with the sim_cell node (`sim.link: udp`): lockstep, the states stamped with their simulated time
    and the loop stepped by them (`BackendSetup.stepped`)."""
    from tp_wam_bridge.backends.udp import UdpBackend, UdpBackendConfig

    hand = None
    if params.hand.port and params.backend == "sim" and params.sim.link == "local":
        raise ConfigError("hand.port", "the local simulated cell has its own simulated hand")
    if params.hand.port:
        from tp_wam_bridge.hand.bh8_client import BH8Client
        from tp_wam_bridge.hand.bh8_driver import BH8HandDriver

        port, baud = params.hand.port, params.hand.baudrate
        hand = BH8HandDriver(lambda: BH8Client(port, baud), max_velocity_rad_s=spec.hand.max_velocity_rad_s,
                             clock=clock)
    n = (len(spec.follower.joints), len(spec.leader.joints), len(spec.hand.state.joints))
    if params.backend == "udp" or (params.backend == "sim" and params.sim.link == "udp"):
        if params.backend == "udp":
            u = params.udp
            cfg = UdpBackendConfig(u.host, u.port, u.local_host, u.local_port, u.connect_timeout_s, *n)
        else:
            s = params.sim
            cfg = UdpBackendConfig(s.host, s.port, "127.0.0.1", 0, 5.0, *n, stamp_from_server=sim_time)
        stepped = sim_time and params.backend == "sim"
        return BackendSetup(UdpBackend(cfg, clock=clock, hand=hand), hand=hand, stepped=stepped)
    if params.backend == "sim":
        return _local_sim(params, spec, on_hand_command, hand)
    raise ConfigError("backend", "barrett_ros2 needs the ROS transport of the bridge node (nodes/bridge_node.py)")


def _local_sim(params: BridgeNodeParams, spec: CellSpec, on_hand_command, hand) -> BackendSetup:
    from tp_wam_bridge.backends.sim import SimBackend
    from tp_wam_bridge.sim.cell import SimCell
    from tp_wam_bridge.sim.config import SimCellConfig, load_sim_config

    s = params.sim
    config = load_sim_config(s.config) if s.config else SimCellConfig()
    # Simulated time starts at the wall clock, so stamps read like the live cell's (a real-time run keeps them so).
    config = replace(config, start_time_s=time.time())
    cell = SimCell(config, spec, seed=s.seed)
    operator = None
    if s.operator != "none":
        from tp_wam_bridge.sim.teleoperator import ScriptedTeleoperator, TeleoperatorConfig

        operator = ScriptedTeleoperator(TeleoperatorConfig(style=s.operator), config, cell.follower_model,
                                        cell.leader_model, cell.layout, s.seed, cell.follower.q)
        if operator.failure:
            raise ConfigError("sim.operator", f"the scripted teleoperator cannot do this scene: {operator.failure}")
    return BackendSetup(SimBackend(cell, operator, on_hand_command), cell=cell)

"""The simulated cell: leader and follower WAMs, the BarrettHand, the task's scene and two cameras.

`SimCell` produces a `CellState` every 2 ms control cycle and consumes a `CellCommand` (cell_io), exactly
what a hardware backend does, plus the torque the operator's hand applies on the leader. Everything is
deterministic from the seed given to the constructor or to `reset`.

    cell = SimCell(SimCellConfig(), load_cell_spec("cell_sim"), seed=3)
    state = cell.state()
    cell.step(command, leader_external_tau_nm=push)
    rgb = cell.render("front")          # uint8 (H, W, 3) at the spec's native camera size
    cell.scene_state()                  # the true scene values of the spec's `scene.joints` (privileged)
    cell.task_status().success
"""

from __future__ import annotations

import numpy as np

from tp_wam_bridge.cell_io import CellCommand, CellState
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.model.wam import ArmModel, follower_model, leader_model
from tp_wam_bridge.msgs.convert import HandCommandData
from tp_wam_bridge.sim.arm import ArmDynamics, SimFault
from tp_wam_bridge.sim.config import ArmSimConfig, SimCellConfig
from tp_wam_bridge.sim.hand import SimHand
from tp_wam_bridge.sim.render import CellRenderer, RenderSnapshot
from tp_wam_bridge.sim.scene import TaskScene, TaskStatus
from tp_wam_bridge.sim.scene_state import SCENE_STATE_NAMES, SceneState, scene_columns, scene_state


def build_models(config: SimCellConfig, spec: CellSpec) -> tuple[ArmModel, ArmModel]:
    """The follower and leader models the simulated cell uses (controllers should use the same ones)."""
    d = config.dynamics
    return (follower_model(with_hand=d.follower_with_hand, joint_names=spec.follower.joints),
            leader_model(wrist_axes=d.leader_wrist_axes, joint_names=spec.leader.joints))


class SimCell:
    def __init__(self, config: SimCellConfig, spec: CellSpec, seed: int = 0):
        self.config, self.spec = config, spec
        period = config.dynamics.control_period_s
        if abs(spec.control_rate_hz * period - 1.0) > 1e-9:
            raise ConfigError("dynamics.control_period_s",
                              f"{period} s does not match the cell spec's control rate {spec.control_rate_hz} Hz")
        if len(spec.hand.state.joints) != SimHand.N_JOINTS:
            raise ConfigError("hand.state.joints", f"the simulated BarrettHand has {SimHand.N_JOINTS} joints "
                              f"(spread, f1, f2, f3), the cell spec names {len(spec.hand.state.joints)}")
        self.scene_names = spec.scene.joints if spec.scene is not None else SCENE_STATE_NAMES
        try:
            self._scene_columns = scene_columns(self.scene_names)
        except ValueError as exc:
            raise ConfigError("scene.joints", str(exc)) from None
        self.follower_model, self.leader_model = build_models(config, spec)
        d = config.dynamics
        self.follower = self._arm(self.follower_model, d.follower)
        self.leader = self._arm(self.leader_model, d.leader)
        self.hand = SimHand(config.hand, spec.hand.max_velocity_rad_s)
        self.scene = TaskScene(config.scene, config.hand_geometry, config.hand, config.task)
        self.renderer = CellRenderer(spec.cameras, config.render, config.scene, config.hand_geometry)
        self.reset(seed)

    def _arm(self, model: ArmModel, arm: ArmSimConfig) -> ArmDynamics:
        d = self.config.dynamics
        return ArmDynamics(model, np.array(arm.initial_q_rad), np.array(arm.viscous_damping_nm_s),
                           np.array(arm.coulomb_friction_nm), substeps=d.substeps,
                           velocity_fault_rad_s=d.velocity_fault_rad_s)

    # -------------------------------------------------------------------- episode
    def reset(self, seed: int) -> None:
        self.seed = int(seed)
        rng = np.random.default_rng(self.seed)
        self.layout = self.scene.reset(rng)
        d = self.config.dynamics
        self.follower.reset(np.array(d.follower.initial_q_rad))
        self.leader.reset(np.array(d.leader.initial_q_rad))
        self.hand.reset()
        self.steps = 0
        self.fault: str | None = None
        self._update_scene()

    @property
    def dt_s(self) -> float:
        return self.config.dynamics.control_period_s

    @property
    def t_s(self) -> float:
        return self.config.start_time_s + self.steps * self.dt_s

    # -------------------------------------------------------------------- cycle
    def state(self) -> CellState:
        t = self.t_s
        return CellState(t_s=t, follower=self.follower.state(t), leader=self.leader.state(t),
                         hand=self.hand.state(t))

    def step(self, command: CellCommand, leader_external_tau_nm: np.ndarray | None = None,
             follower_external_tau_nm: np.ndarray | None = None) -> None:
        """Apply one control cycle of commands and advance the cell by `dt_s`.

        The external torques are what a person (or an obstacle) applies on each arm's joints [N m].

        A non-finite torque or target raises `SimFault` (and every later step raises it again): the sim stops
        instead of propagating NaNs. Targets outside the joint limits are clamped.
        """
        if self.fault is not None:
            raise SimFault(f"the simulation stopped at t={self.t_s:.3f} s: {self.fault}")
        try:
            if command.hand is not None:
                self.hand.set_command(command.hand)
            self.follower.step(command.follower, self.dt_s, follower_external_tau_nm)
            self.leader.step(command.leader, self.dt_s, leader_external_tau_nm)
        except SimFault as exc:
            self.fault = str(exc)
            raise SimFault(f"the simulation stopped at t={self.t_s:.3f} s: {exc}") from None
        self.hand.step(self.dt_s)
        self.steps += 1
        self._update_scene()

    def _update_scene(self) -> None:
        pos, rot = self.follower_model.fk(self.follower.q)
        self.scene.update(self.t_s, pos, rot, self.hand)

    # -------------------------------------------------------------------- outputs
    def scene_state(self) -> SceneState:
        """The true scene now (privileged: what only the simulator knows), the spec's `scene.joints` in order."""
        return SceneState(self.t_s, self.scene_names, scene_state(self.scene, *self.tool_pose())[self._scene_columns])

    def applied_hand_command(self) -> HandCommandData:
        return self.hand.command

    @property
    def task(self) -> str:
        return self.scene.task

    def task_status(self) -> TaskStatus:
        return self.scene.status()

    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.follower_model.fk(self.follower.q)

    def snapshot(self) -> RenderSnapshot:
        s = self.scene
        return RenderSnapshot(
            link_poses=self.follower_model.link_poses(self.follower.q),
            hand_q_rad=self.hand.q.copy(),
            mug_pos=s.mug_pos.copy(),
            mug_rot=s.mug_rot.copy(),
            peg_origin=s.peg_origin if s.has_tree else None,
            peg_axis=s.peg_axis if s.has_tree else None,
            coaster_center=s.coaster_center,
        )

    def render(self, camera_name: str, snapshot: RenderSnapshot | None = None) -> np.ndarray:
        """uint8 RGB (H, W, 3) of camera `camera_name` at the cell spec's native size."""
        return self.renderer.render(camera_name, snapshot or self.snapshot())

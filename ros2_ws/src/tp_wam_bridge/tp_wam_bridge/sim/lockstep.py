"""The lockstep runner: simulated cell, cameras, controller and operator stepped together at 500 Hz, no ROS.

One `LockstepRunner.run()` is an episode in simulated time, as fast as the CPU allows and deterministic.
Per 2 ms cycle, in this order:
1. the cell's state is measured; observers get the joint states (500 Hz), and at their spec rates the hand
   state, the true scene state (when the spec has a `scene` stream) and camera images (rendered only when a
   frame is due);
2. due one-shot events (`schedule`) and periodic callbacks (`add_periodic`) run; a policy harness uses them
   to take an observation at the policy rate and deliver the chunk to the controller after a simulated
   inference latency (`runner.schedule(t + latency, lambda: controller.on_chunk(chunk))`);
3. the operator (the simulated human, optional) acts: its torque goes onto the leader, its hand buttons go
   to the controller as /bhand/command would (`on_hand_command`), or straight to the hand without one;
4. the controller turns the state into a `CellCommand`; observers get the applied hand command at the
   spec's rate and the controller's arbitration state at 10 Hz and whenever it changes;
5. the cell steps.

Observers subclass `RunObserver` and override what they need.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tp_wam_bridge.cell_io import CellCommand, CellState, Controller, HandState, Operator
from tp_wam_bridge.msgs.convert import ArbitrationData, HandCommandData
from tp_wam_bridge.sim.arm import SimFault
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.render import RenderSnapshot
from tp_wam_bridge.sim.scene import TaskStatus
from tp_wam_bridge.sim.scene_state import SceneState


class RunObserver:
    """Receives the cell's streams during a run (all no-ops here)."""

    def on_joint_states(self, state: CellState) -> None:
        """Leader and follower joint states, every control cycle."""

    def on_hand_state(self, hand: HandState) -> None:
        """Hand joint state, at the cell spec's hand state rate."""

    def on_hand_command_applied(self, command: HandCommandData) -> None:
        """The hand command the controller applied, at the spec's applied rate (stamp = now)."""

    def on_scene_state(self, scene: SceneState) -> None:
        """The true scene state (privileged), at the spec's scene rate (only when the spec has `scene`)."""

    def on_image(self, camera: str, t_s: float, rgb: np.ndarray) -> None:
        """A camera frame (uint8 RGB at native size), at the camera's fps (only with render_images)."""

    wants_snapshots = False  # set True to get on_frame (render elsewhere, e.g. in a recorder process)

    def on_frame(self, cameras: list[str], t_s: float, snapshot: RenderSnapshot) -> None:
        """Frames of `cameras` are due: what they would show (with wants_snapshots)."""

    def on_arbitration(self, arbitration: ArbitrationData) -> None:
        """The controller's arbitration state, at 10 Hz and on every change."""

    def on_command(self, state: CellState, command: CellCommand) -> None:
        """The controller's command for this cycle (for diagnostics)."""


@dataclass(frozen=True)
class RunnerConfig:
    max_duration_s: float = 40.0
    render_images: bool = True
    linger_after_done_s: float = 0.5  # keep running after the operator is done (the mug settles)
    arbitration_rate_hz: float = 10.0


@dataclass(frozen=True)
class RunResult:
    steps: int
    sim_duration_s: float
    wall_s: float
    end_reason: str
    status: TaskStatus
    fault: str | None = None
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def real_time_factor(self) -> float:
        return self.sim_duration_s / self.wall_s if self.wall_s > 0 else float("inf")


class _Rate:
    """Due times k / rate_hz from a start time, robust to float drift."""

    def __init__(self, rate_hz: float, start_s: float):
        self.period_s = 1.0 / rate_hz
        self.start_s = start_s
        self.k = 0

    def due(self, t_s: float) -> bool:
        if t_s + 1e-9 >= self.start_s + self.k * self.period_s:
            # Skip ticks that fell between cycles (a rate above the control rate is capped at it).
            self.k = int(np.floor((t_s + 1e-9 - self.start_s) / self.period_s)) + 1
            return True
        return False


class LockstepRunner:
    def __init__(self, cell: SimCell, controller: Controller, operator: Operator | None = None,
                 observers=(), config: RunnerConfig | None = None):
        self.cell, self.controller, self.operator = cell, controller, operator
        self.observers = list(observers)
        self.config = config or RunnerConfig()
        spec = cell.spec
        t0 = cell.t_s
        self._hand_rate = _Rate(spec.hand.state.rate_hz, t0)
        self._applied_rate = _Rate(spec.hand.applied_rate_hz, t0)
        self._arb_rate = _Rate(self.config.arbitration_rate_hz, t0)
        self._scene_rate = _Rate(spec.scene.rate_hz, t0) if spec.scene is not None else None
        self._camera_rates = {c.name: _Rate(c.fps, t0) for c in spec.cameras}
        self._periodic: list[tuple[_Rate, Callable]] = []
        self._events: list[tuple[float, int, Callable]] = []
        self._event_counter = 0
        self.latest_images: dict[str, tuple[float, np.ndarray]] = {}
        self.counts: dict[str, int] = {"joint_states": 0, "hand_state": 0, "hand_applied": 0, "arbitration": 0,
                                       **{f"image:{c.name}": 0 for c in spec.cameras}}
        if spec.scene is not None:
            self.counts["scene_state"] = 0
        self.state: CellState | None = None
        self._last_arb_key = None
        self._pending_hand: HandCommandData | None = None
        self._snapshot_observers = [o for o in self.observers if getattr(o, "wants_snapshots", False)]

    # -------------------------------------------------------------------- hooks
    def add_periodic(self, period_s: float, callback: Callable[["LockstepRunner", float], None],
                     first_s: float | None = None) -> None:
        """Call callback(runner, t_s) every period_s of simulated time (first at first_s, default now)."""
        rate = _Rate(1.0 / period_s, self.cell.t_s if first_s is None else first_s)
        self._periodic.append((rate, callback))

    def schedule(self, t_s: float, callback: Callable[[], None]) -> None:
        """Run callback() at the first control cycle at or after simulated time t_s."""
        self._event_counter += 1
        self._events.append((t_s, self._event_counter, callback))
        self._events.sort(key=lambda e: (e[0], e[1]))

    # -------------------------------------------------------------------- running
    def run(self) -> RunResult:
        wall0 = time.perf_counter()
        t_start = self.cell.t_s
        end_reason, fault = "time limit", None
        done_at: float | None = None
        while True:
            t = self.cell.t_s
            if t - t_start >= self.config.max_duration_s - 1e-9:
                end_reason = f"time limit ({self.config.max_duration_s:.1f} s)"
                break
            if done_at is not None and t - done_at >= self.config.linger_after_done_s - 1e-9:
                break
            try:
                done = self.step_once()
            except SimFault as exc:
                end_reason, fault = f"sim fault: {exc}", str(exc)
                break
            if done and done_at is None:
                done_at = self.cell.t_s
                failure = getattr(self.operator, "failure", None)
                end_reason = f"operator failed: {failure}" if failure else "operator done"
                if failure:
                    break
        return RunResult(
            steps=self.cell.steps,
            sim_duration_s=self.cell.t_s - t_start,
            wall_s=time.perf_counter() - wall0,
            end_reason=end_reason,
            status=self.cell.task_status(),
            fault=fault,
            counts=dict(self.counts),
        )

    def step_once(self) -> bool:
        """One control cycle; returns True when the operator says it is done."""
        cell = self.cell
        state = cell.state()
        self.state = state
        t = state.t_s
        self.counts["joint_states"] += 1
        for obs in self.observers:
            obs.on_joint_states(state)
        if self._hand_rate.due(t):
            self.counts["hand_state"] += 1
            for obs in self.observers:
                obs.on_hand_state(state.hand)
        if self._scene_rate is not None and self._scene_rate.due(t):
            self.counts["scene_state"] += 1
            scene = cell.scene_state()
            for obs in self.observers:
                obs.on_scene_state(scene)
        self._cameras(t)
        while self._events and self._events[0][0] <= t + 1e-9:
            _, _, callback = self._events.pop(0)
            callback()
        for rate, callback in self._periodic:
            if rate.due(t):
                callback(self, t)
        push, done = None, False
        if self.operator is not None:
            action = self.operator.act(state)
            push, done = action.leader_external_tau_nm, action.done
            if action.hand_command is not None:
                on_hand = getattr(self.controller, "on_hand_command", None)
                if on_hand is not None:
                    on_hand(action.hand_command)
                else:
                    self._pending_hand = action.hand_command
        command = self.controller.control(state)
        if self._pending_hand is not None and command.hand is None:
            command = CellCommand(command.follower, command.leader, self._pending_hand)
            self._pending_hand = None
        for obs in self.observers:
            obs.on_command(state, command)
        self._publish_hand_applied(t, command)
        self._publish_arbitration(t)
        cell.step(command, push)
        return done

    def _cameras(self, t: float) -> None:
        due = [name for name, rate in self._camera_rates.items() if rate.due(t)]
        if not due or not (self.config.render_images or self._snapshot_observers):
            return
        snapshot = self.cell.snapshot()
        for obs in self._snapshot_observers:
            obs.on_frame(due, t, snapshot)
        for name in due:
            self.counts[f"image:{name}"] += 1
            if self.config.render_images:
                rgb = self.cell.render(name, snapshot)
                self.latest_images[name] = (t, rgb)
                for obs in self.observers:
                    obs.on_image(name, t, rgb)

    def _publish_hand_applied(self, t: float, command: CellCommand) -> None:
        if not self._applied_rate.due(t):
            return
        applied = getattr(self.controller, "applied_hand_command", None)
        cmd = applied() if applied is not None else (command.hand or self.cell.applied_hand_command())
        cmd = HandCommandData(t, cmd.spread_velocity_rad_s, cmd.grasp_velocity_rad_s)
        self.counts["hand_applied"] += 1
        for obs in self.observers:
            obs.on_hand_command_applied(cmd)

    def _publish_arbitration(self, t: float) -> None:
        get = getattr(self.controller, "arbitration_state", None)
        if get is None:
            return
        arb = get()
        key = (arb.mode, arb.requested_mode, arb.reason, arb.leader_linked, arb.transitions)
        changed = key != self._last_arb_key
        if self._arb_rate.due(t) or changed:
            self._last_arb_key = key
            arb = dataclasses.replace(arb, stamp_s=t)  # stamped when published, as the bridge node does
            self.counts["arbitration"] += 1
            for obs in self.observers:
                obs.on_arbitration(arb)

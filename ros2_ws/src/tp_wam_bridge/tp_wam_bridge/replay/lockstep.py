"""Replay a recorded demo against the simulated WAM in one process, in lockstep (tools/replay.py).

The recorded leader stream drives the simulated follower through the real bridge core: each 2 ms cycle the
simulated leader is placed (kinematically) where the recorded leader was at that time, the bridge computes
its commands exactly as on the cell, and the simulated follower moves under them. The recorded hand commands
reach the bridge as the teleop device's /bhand/command. The simulated follower is then compared with the
recorded one (compare.py). Simulated time runs on the bag's clock (the first recorded leader stamp), so
stamps line up with the recording, and the run is deterministic and faster than real time.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from tp_wam_bridge.cell_io import CellState, OperatorAction
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.control.bridge_core import BridgeCore
from tp_wam_bridge.control.config import BridgeConfig
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import ArbitrationData, HandCommandData
from tp_wam_bridge.replay.compare import JointStream, TrackingReport, compare_streams
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import SimCellConfig
from tp_wam_bridge.sim.lockstep import LockstepRunner, RunnerConfig, RunObserver, RunResult


@dataclass(frozen=True)
class RecordedDemo:
    """The streams of one recording that a replay needs (joints in the cell spec's order)."""

    leader: JointStream
    follower: JointStream
    hand_commands: tuple[HandCommandData, ...] = ()  # in stamp order
    name: str = ""

    @property
    def start_s(self) -> float:
        return float(self.leader.stamps_s[0])

    @property
    def end_s(self) -> float:
        return float(self.leader.stamps_s[-1])

    def longest_stretch(self, max_gap_s: float) -> tuple["RecordedDemo", tuple[str, ...]]:
        """The demo cut to its leader's longest stretch without a gap over max_gap_s, and what was left out.

        A recording can hold samples far from the demo (a stamp of 0 published before a sim clock ran, a
        pause): replaying from the first to the last stamp would simulate the whole hole.
        """
        t = self.leader.stamps_s
        stretches = self.leader.stretches(max_gap_s)
        if len(stretches) == 1:
            return self, ()
        a, b = max(stretches, key=lambda p: t[p[1] - 1] - t[p[0]])
        if b - a < 2:
            raise ValueError(f"{self.name or 'demo'}: the leader stream has no two samples within {max_gap_s} s")
        left_out = tuple(f"{b_ - a_} leader sample(s) at {t[a_]:.3f}..{t[b_ - 1]:.3f} s"
                         for a_, b_ in stretches if (a_, b_) != (a, b))
        start_s, end_s = float(t[a]), float(t[b - 1])
        commands = tuple(c for c in self.hand_commands if start_s - max_gap_s <= c.stamp_s <= end_s)
        cut = RecordedDemo(self.leader.slice(a, b), self.follower, commands, self.name)
        return cut, left_out


class RecordedLeader:
    """The recorded leader at any time: positions interpolated, velocities from the recording's slope."""

    def __init__(self, stream: JointStream):
        self.t = stream.stamps_s
        self.q = stream.position
        self.dq = np.gradient(self.q, self.t, axis=0)

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        q = np.array([np.interp(t_s, self.t, self.q[:, j]) for j in range(self.q.shape[1])])
        dq = np.array([np.interp(t_s, self.t, self.dq[:, j]) for j in range(self.q.shape[1])])
        return q, dq


class RecordedLeaderCell:
    """A SimCell whose leader arm is played back from a recording (everything else is the SimCell's)."""

    def __init__(self, cell: SimCell, leader: RecordedLeader):
        self._cell = cell
        self._leader = leader

    def __getattr__(self, name):
        return getattr(self._cell, name)

    def state(self) -> CellState:
        q, dq = self._leader.at(self._cell.t_s)
        self._cell.leader.q = q
        self._cell.leader.dq = dq
        return self._cell.state()


class RecordedOperator:
    """The operator of the recording: presses the recorded hand buttons, done when the recording ends."""

    def __init__(self, hand_commands: tuple[HandCommandData, ...], end_s: float):
        self.commands = list(hand_commands)
        self.end_s = end_s
        self._next = 0
        self.failure = None

    def act(self, state: CellState) -> OperatorAction:
        due = None
        while self._next < len(self.commands) and self.commands[self._next].stamp_s <= state.t_s + 1e-9:
            due = self.commands[self._next]
            self._next += 1
        return OperatorAction(np.zeros(7), due, done=state.t_s >= self.end_s)


class FollowerRecorder(RunObserver):
    def __init__(self):
        self.t: list[float] = []
        self.q: list[np.ndarray] = []
        self.arbitration: list[ArbitrationData] = []

    def on_joint_states(self, state: CellState) -> None:
        self.t.append(state.follower.stamp_s)
        self.q.append(state.follower.q_rad)

    def on_arbitration(self, arbitration: ArbitrationData) -> None:
        self.arbitration.append(arbitration)


@dataclass(frozen=True)
class ReplayResult:
    demo: str
    start_s: float  # first recorded leader stamp
    simulated: JointStream
    tracking: TrackingReport
    run: RunResult
    modes: tuple[tuple[float, Mode, str], ...]  # (time, mode, reason) at each mode change
    coupled_s: float | None  # when the bridge first coupled leader and follower (TELEOP), None: never

    def summary(self) -> str:
        changes = ", ".join(f"{m.name} at {t - self.start_s:.2f} s ({r})" for t, m, r in self.modes)
        return f"replay of {self.demo or 'demo'}: {self.run.steps} cycles, {self.run.end_reason}; modes: {changes}"


def replay_demo(
    demo: RecordedDemo,
    spec: CellSpec,
    bridge_config: BridgeConfig | None = None,
    sim_config: SimCellConfig | None = None,
    seed: int = 0,
    settle_s: float = 0.5,
) -> ReplayResult:
    """Drive the simulated follower with the recorded leader through a BridgeCore; compare with the recording.

    Both simulated arms start where the recording starts; the first `settle_s` (while the bridge syncs and
    couples) are left out of the comparison.
    """
    leader = demo.leader.columns(spec.leader.joints)
    follower = demo.follower.columns(spec.follower.joints)
    cfg = sim_config or SimCellConfig()
    dyn = cfg.dynamics
    q_f0 = [float(np.interp(demo.start_s, follower.stamps_s, follower.position[:, j])) for j in range(7)]
    dyn = dataclasses.replace(
        dyn,
        follower=dataclasses.replace(dyn.follower, initial_q_rad=tuple(q_f0)),
        leader=dataclasses.replace(dyn.leader, initial_q_rad=tuple(float(v) for v in leader.position[0])),
    )
    cfg = dataclasses.replace(cfg, dynamics=dyn, start_time_s=demo.start_s)
    cell = SimCell(cfg, spec, seed=seed)
    core = BridgeCore(bridge_config or BridgeConfig(), spec, cell.follower_model, cell.leader_model)
    recorder = FollowerRecorder()
    runner = LockstepRunner(
        RecordedLeaderCell(cell, RecordedLeader(leader)),
        core,
        RecordedOperator(demo.hand_commands, demo.end_s),
        [recorder],
        RunnerConfig(max_duration_s=demo.end_s - demo.start_s + 1.0, render_images=False, linger_after_done_s=0.0),
    )
    run = runner.run()
    simulated = JointStream(np.array(recorder.t), np.array(recorder.q), spec.follower.joints, "simulated follower")
    changes = tuple((c.t_s, c.mode, c.reason) for c in core.mode_history())
    coupled = next((t for t, m, _ in changes if m == Mode.TELEOP), None)
    compare_from = demo.start_s + settle_s if coupled is None else max(coupled, demo.start_s) + settle_s
    keep = simulated.stamps_s >= compare_from
    if keep.sum() < 2:
        raise ValueError(f"{demo.name or 'demo'}: the replay is shorter than the {settle_s} s settling time")
    window = JointStream(simulated.stamps_s[keep], simulated.position[keep], simulated.names, simulated.label)
    tracking = compare_streams(window, dataclasses.replace(follower, label="recorded follower"), max_lag_s=0.2)
    return ReplayResult(demo.name, demo.start_s, simulated, tracking, run, changes, coupled)

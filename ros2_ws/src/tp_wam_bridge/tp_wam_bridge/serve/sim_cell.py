"""The simulated cell as a live process (the sim_cell node's core): arms, hand, scene, cameras, clock.

The simulated arms sit behind the bridge's `udp` datagram protocol (backends/udp_server.py, the same protocol
as the libbarrett-side server on the real WAM PC), so the real bridge node connects to it unchanged
(`backend:=sim`, `sim.link:=udp`). Around that server this runtime adds what the cell around a real WAM has:
- cameras: at each camera's rate a snapshot of the scene is taken on the simulation thread and rendered on a
  camera thread (rendering never delays a control cycle); a frame still waiting when the next is due is
  replaced (dropped, counted);
- a human at the leader (optional): the scripted teleoperator pushes on the leader and presses the hand
  buttons, which go out as the teleop device's /bhand/command;
- or a recorded leader (replay): the leader follows recorded joint states kinematically;
- the task's verdict: the scene judged after every cycle by the evaluation's own judge (sim/task_judge.py),
  handed out at 10 Hz of simulated time and at once on every change (phase, mug, success, end);
- the clock: `wall` steps at real time (times a real-time factor) and stamps with the wall clock; `sim` does
  the same but is the ROS clock itself (/clock = simulated time, so a slow policy can run the cell slower than
  real time); `follow` steps whenever the ROS clock (e.g. `ros2 bag play --clock`) passes the next cycle.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.msgs.convert import HandCommandData
from tp_wam_bridge.serve.bridge_params import SIM_PORT
from tp_wam_bridge.serve.params import param
from tp_wam_bridge.serve.schedule import RateSchedule

log = logging.getLogger("tp_wam_bridge.sim_cell")
ClockMode = Literal["wall", "sim", "follow"]


@dataclass(frozen=True)
class SimCellNodeParams:
    spec: str = param("cell_sim", "cell spec: built-in name or YAML path")
    config: str = param("", "simulated cell YAML ('' = built-in)")
    seed: int = param(0, "scene seed (mug and peg placement)", min=0, max=2**31 - 1)
    task: Literal["", "lift", "place", "hang"] = param("", "task of the ladder: lift | place | hang ('' = the "
                                                       "simulated cell YAML's, hang for the built-in cell)")
    host: str = param("127.0.0.1", "address the simulated real-time server binds")
    port: int = param(SIM_PORT, "its UDP port (the bridge's sim.port; 0 = any free port)", min=0, max=65535)
    command_timeout_s: float = param(0.05, "hold the arms after this long without commands [s]", min=0.004, max=5.0)
    clock: Literal["wall", "sim", "follow"] = param("wall", "wall | sim (publish /clock) | follow (/clock from "
                                                    "elsewhere, e.g. ros2 bag play --clock)")
    real_time_factor: float = param(1.0, "simulated seconds per wall second (wall and sim clocks)",
                                    min=0.01, max=10.0)
    clock_rate_hz: float = param(500.0, "/clock messages per simulated second (clock sim)", min=1.0, max=1000.0)
    lockstep_timeout_s: float = param(0.1, "clock sim: before each step wait up to this long (wall) for the "
                                      "bridge's answer to the last state (0 = free-running)", min=0.0, max=5.0)
    cameras: bool = param(True, "render and publish the cameras")
    success_hold_s: float = param(0.5, "the task's success must hold this long to end the episode [s]",
                                  min=0.0, max=60.0)
    operator: Literal["none", "ph", "mh"] = param("none", "scripted teleoperator on the leader")
    leader: Literal["sim", "recorded"] = param("sim", "sim: the simulated leader arm; recorded: follow a topic")
    recorded_leader_topic: str = param("", "recorded leader joint states ('' = /recorded<leader topic>)")
    recorded_follower_topic: str = param("", "recorded follower: the start pose ('' = /recorded<follower topic>)")

    def validate(self) -> None:
        if self.leader == "recorded" and self.operator != "none":
            raise ConfigError("operator", "a recorded leader and a scripted operator exclude each other")


# ----------------------------------------------------------------------------------------- recorded leader
class LeaderTrack:
    """Recorded leader samples as they arrive (stamp order), interpolated at simulated times."""

    def __init__(self, n_joints: int = 7, keep_s: float = 2.0):
        self.n = n_joints
        self.keep_s = keep_s
        self._t: deque[float] = deque()
        self._q: deque[np.ndarray] = deque()
        self._lock = threading.Lock()
        self.refused = 0

    def push(self, stamp_s: float, q_rad: np.ndarray) -> bool:
        q = np.asarray(q_rad, dtype=np.float64).reshape(-1)
        with self._lock:
            if q.size != self.n or not np.all(np.isfinite(q)) or (self._t and stamp_s <= self._t[-1]):
                self.refused += 1
                return False
            self._t.append(float(stamp_s))
            self._q.append(q)
            while len(self._t) > 2 and self._t[1] < stamp_s - self.keep_s:
                self._t.popleft()
                self._q.popleft()
        return True

    @property
    def first(self) -> tuple[float, np.ndarray] | None:
        with self._lock:
            return (self._t[0], self._q[0].copy()) if self._t else None

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(q, dq) at t_s: interpolated, held after the newest sample (zero velocity), None before any."""
        with self._lock:
            if not self._t:
                return None
            t = np.fromiter(self._t, float)
            q = np.stack(self._q)
        i = int(np.searchsorted(t, t_s, side="right"))
        if i == 0:
            return q[0].copy(), np.zeros(self.n)
        if i >= len(t):
            return q[-1].copy(), np.zeros(self.n)
        w = (t_s - t[i - 1]) / (t[i] - t[i - 1])
        return q[i - 1] + w * (q[i] - q[i - 1]), (q[i] - q[i - 1]) / (t[i] - t[i - 1])


class KinematicLeaderCell:
    """A SimCell whose leader is placed on a recorded track after every step (the server sends that state)."""

    def __init__(self, cell, track: LeaderTrack, time_offset_s: Callable[[], float]):
        self._cell = cell
        self._track = track
        self._offset = time_offset_s

    def __getattr__(self, name):
        return getattr(self._cell, name)

    def step(self, command, leader_external_tau_nm=None) -> None:
        self._cell.step(command, None)
        got = self._track.at(self._cell.t_s + self._offset())
        if got is not None:
            self._cell.leader.q, self._cell.leader.dq = got


# ----------------------------------------------------------------------------------------- cameras
class CameraWorker:
    """Renders posted scene snapshots on its own thread and hands the frames to `on_image`."""

    def __init__(self, render: Callable[[str, object], np.ndarray], on_image: Callable[[str, float, np.ndarray], None]):
        self.render = render
        self.on_image = on_image
        self._cv = threading.Condition()
        self._job: tuple[float, tuple[str, ...], object] | None = None
        self._stop = False
        self.rendered = 0
        self.dropped = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="sim-cameras", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def post(self, stamp_s: float, cameras: tuple[str, ...], snapshot) -> None:
        with self._cv:
            if self._job is not None:
                self.dropped += len(self._job[1])
            self._job = (stamp_s, cameras, snapshot)
            self._cv.notify()

    def stop(self, timeout_s: float = 2.0) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._job is None and not self._stop:
                    self._cv.wait(0.5)
                if self._stop:
                    return
                stamp, cameras, snapshot = self._job
                self._job = None
            for name in cameras:
                try:
                    self.on_image(name, stamp, self.render(name, snapshot))
                    self.rendered += 1
                except Exception:  # a failing frame must not end the camera thread
                    self.errors += 1
                    log.exception("camera %s: rendering or publishing failed", name)


# ----------------------------------------------------------------------------------------- the runtime
class SimCellRuntime:
    """The simulated cell behind the UDP server, stepped by one of the three clocks (see the module docstring).

    Callbacks (all optional, called from the simulation thread except on_image): `on_clock(t_s)` at
    `clock_rate_hz` of simulated time (clock 'sim'), `on_hand_command(cmd)` for the scripted operator's
    buttons, `on_image(camera, stamp_s, rgb)` from the camera thread, `on_scene_state(stamp_s, scene)` at the
    spec's scene rate when the spec has a `scene` stream (the simulator's privileged true scene state),
    `on_task_status(TaskStatusData)` at TASK_RATE_HZ and on every change of the verdict.
    """

    TASK_RATE_HZ = 10.0

    def __init__(
        self,
        params: SimCellNodeParams,
        spec: CellSpec,
        ros_now: Callable[[], float] = time.time,
        on_clock: Callable[[float], None] | None = None,
        on_hand_command: Callable[[HandCommandData], None] | None = None,
        on_image: Callable[[str, float, np.ndarray], None] | None = None,
        on_scene_state: Callable[[float, object], None] | None = None,
        on_task_status: Callable[[object], None] | None = None,
    ):
        from tp_wam_bridge.backends.udp_server import UdpReferenceServer
        from tp_wam_bridge.sim.cell import SimCell
        from tp_wam_bridge.sim.config import SimCellConfig, load_sim_config, with_task
        from tp_wam_bridge.sim.task_judge import TaskJudge

        self.params, self.spec = params, spec
        self.ros_now = ros_now
        self.on_clock, self.on_hand_command, self.on_image = on_clock, on_hand_command, on_image
        config = with_task(load_sim_config(params.config) if params.config else SimCellConfig(), params.task or None)
        # wall and sim clocks start at the wall time (stamps read like the live cell's); follow starts at 0 and
        # keeps an offset to the followed clock, set when the first recorded sample and clock tick are known.
        # A whole second: the streams' slots (serve/schedule.py) then fall on the policy's grid, as in the lockstep
        # runner (whose cells start at 0).
        start = 0.0 if params.clock == "follow" else float(math.floor(time.time()))
        self.config = replace(config, start_time_s=start)
        self.cell = SimCell(self.config, spec, seed=params.seed)
        self.judge = TaskJudge(self.cell, params.success_hold_s, params.seed)
        self.on_task_status = on_task_status
        self._task_rate = RateSchedule(self.TASK_RATE_HZ)
        self._task_key: tuple | None = None
        self.time_offset_s = 0.0
        self.leader_track: LeaderTrack | None = None
        self.follower_start: np.ndarray | None = None
        served = self.cell
        if params.leader == "recorded":
            self.leader_track = LeaderTrack(len(spec.leader.joints))
            served = KinematicLeaderCell(self.cell, self.leader_track, lambda: self.time_offset_s)
        self.operator = None
        if params.operator != "none":
            from tp_wam_bridge.sim.teleoperator import ScriptedTeleoperator, TeleoperatorConfig

            self.operator = ScriptedTeleoperator(TeleoperatorConfig(style=params.operator), self.config,
                                                 self.cell.follower_model, self.cell.leader_model, self.cell.layout,
                                                 params.seed, self.cell.follower.q)
            if self.operator.failure:
                raise ConfigError("operator", f"the scripted teleoperator cannot do this scene: "
                                  f"{self.operator.failure}")
        # On sim time the simulated clock is the only clock: commands age in simulated time, and (lockstep) the
        # arms never step ahead of the bridge's answer, so a busy machine slows the whole graph instead of
        # starving the control loop.
        on_sim_time = params.clock != "wall"
        self.server = UdpReferenceServer(served, params.host, params.port, params.command_timeout_s,
                                         external_torque=self._operator_push if self.operator else None,
                                         clock=(lambda: self.cell.t_s) if on_sim_time else time.monotonic,
                                         lockstep_timeout_s=params.lockstep_timeout_s if params.clock == "sim" else 0,
                                         stamp_clock=(lambda: self.t_s) if on_sim_time else None)
        self.real_time_factor = 0.0  # simulated seconds per wall second over the last report period
        self._camera_rates = {c.name: RateSchedule(c.fps) for c in spec.cameras} if params.cameras else {}
        self.cameras = None
        if self._camera_rates and on_image is not None:
            self.cameras = CameraWorker(self.cell.render, on_image)
        self._clock_rate = RateSchedule(params.clock_rate_hz)
        self.on_scene_state = on_scene_state
        self._scene_rate = RateSchedule(spec.scene.rate_hz) if spec.scene is not None else None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.started_s: float | None = None  # simulated time of the first step
        self.behind_s = 0.0  # how far the wall/sim clocks lag their schedule (wall time) [s]
        self.error: BaseException | None = None

    @property
    def address(self) -> tuple[str, int]:
        return self.server.address

    @property
    def t_s(self) -> float:
        """Simulated time on the ROS clock [s]."""
        return self.cell.t_s + self.time_offset_s

    # ------------------------------------------------------------------------------- one cycle
    def _operator_push(self, t_s: float):
        action = self.operator.act(self.cell.state())
        if action.hand_command is not None and self.on_hand_command is not None:
            cmd = action.hand_command
            self.on_hand_command(HandCommandData(self._stamp(), cmd.spread_velocity_rad_s, cmd.grasp_velocity_rad_s))
        return action.leader_external_tau_nm

    def _stamp(self) -> float:
        """What events of this cycle are stamped with: the wall clock, or simulated time on the ROS clock."""
        return time.time() if self.params.clock == "wall" else self.t_s

    def step(self) -> None:
        """One 2 ms control cycle: serve the bridge, step the cell, post due camera frames, tick the clock."""
        if self.started_s is None:
            self.started_s = self.t_s
        self.server.serve_cycle()
        t = self.t_s
        if self.cameras is not None:
            due = tuple(name for name, rate in self._camera_rates.items() if rate.due(t))
            if due:
                self.cameras.post(self._stamp(), due, self.cell.snapshot())
        if self._scene_rate is not None and self.on_scene_state is not None and self._scene_rate.due(t):
            self.on_scene_state(self._stamp(), self.cell.scene_state())
        self.judge.update()
        if self.on_task_status is not None:
            status = self.judge.status(self._stamp())
            key = (status.phase, status.mug_state, status.success_now, status.done)
            if self._task_rate.due(t) or key != self._task_key:
                self._task_key = key
                self.on_task_status(status)
        if self.params.clock == "sim" and self.on_clock is not None and self._clock_rate.due(t):
            self.on_clock(t)

    # ------------------------------------------------------------------------------- replay start
    def ready_to_follow(self) -> bool:
        """clock 'follow': the followed clock runs (and, with a recorded leader, its first sample is in)."""
        now = self.ros_now()
        if not now > 0:
            return False
        if self.leader_track is not None:
            first = self.leader_track.first
            if first is None:
                return False
            self._start_at(first[0], first[1])
        else:
            self.time_offset_s = now - self.cell.t_s
        return True

    def _start_at(self, t0: float, leader_q: np.ndarray) -> None:
        """Put both arms where the recording starts and align simulated time with the recording's."""
        self.cell.leader.reset(leader_q)
        if self.follower_start is not None:
            self.cell.follower.reset(self.follower_start)
        self.time_offset_s = t0 - self.cell.t_s

    # ------------------------------------------------------------------------------- running
    def start(self) -> None:
        if self.cameras is not None:
            self.cameras.start()
        self._thread = threading.Thread(target=self._main, name="sim-cell", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self.cameras is not None:
            self.cameras.stop()
        self.server.close()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _main(self) -> None:
        try:
            if self.params.clock == "follow":
                self._run_follow()
            else:
                self._run_paced()
        except BaseException as exc:  # the node reports it; the bridge sees the states stop and holds
            self.error = exc
            log.exception("the simulated cell stopped")

    def _run_paced(self) -> None:
        period_ns = int(round(self.cell.dt_s / self.params.real_time_factor * 1e9))
        deadline = time.monotonic_ns() + period_ns
        while not self._stop.is_set():
            remaining = deadline - time.monotonic_ns()
            if remaining > 300_000:
                self._stop.wait((remaining - 300_000) * 1e-9)
            while deadline - time.monotonic_ns() > 0:
                pass
            self.step()
            deadline += period_ns
            late = time.monotonic_ns() - deadline
            if self.params.clock == "sim":
                # Sim time is the clock: running late only slows it (and every node on it); never catch up.
                deadline = max(deadline, time.monotonic_ns())
                continue
            self.behind_s = max(0.0, late * 1e-9)
            if late > 50 * period_ns:  # far behind: do not try to catch up (the arms would run in bursts)
                deadline = time.monotonic_ns() + period_ns

    def _run_follow(self, max_burst: int = 50) -> None:
        while not self._stop.is_set() and not self.ready_to_follow():
            self._stop.wait(0.01)
        dt = self.cell.dt_s
        while not self._stop.is_set():
            behind = self.ros_now() - self.t_s
            steps = min(max_burst, int(math.floor(behind / dt + 1e-9)))
            for _ in range(steps):
                self.step()
            if steps == 0:
                self._stop.wait(dt / 2)

"""Closed-loop success over the real ROS 2 graph: the nodes a user runs, judged by the cell's own task topic.

One episode = one `ros2 launch tp_wam_bridge sim_cell.launch.py` on a held-out scene, on sim time (the
simulated cell is the clock and steps in lockstep with the bridge): sim_cell + bridge + the `policy` node with
its default schedule and backend. The tool (tools/ros_evaluate.py, its rclpy side in nodes/ros_evaluator_node.py)
waits until the bridge publishes and the policy ticks, asks the bridge for POLICY (/tp/set_mode), listens to
/sim/task_status (the task judge the lockstep evaluation uses, sim/task_judge.py), /tp/arbitration, the chunks
and the policy's status, and ends the episode when the judge says it is over or `max_episode_s` of simulated
time after POLICY began; then Ctrl-C to the launch's process group. The results have the layout of
tools/evaluate.py's eval.json (`EpisodeResult`, `episodes_report`), so both tables read alike.

What differs from the lockstep evaluation, by construction: the episode's clock starts when POLICY starts (the
policy loads while the arm holds in TELEOP); the policy's latency is what its process takes on this machine
while the cell waits for nobody but the bridge (sim time runs at up to `real_time_factor`), so the delays and
hence the chunks vary from run to run: a scene over ROS is repeatable up to that timing, not bit for bit.
"""

from __future__ import annotations

import os
import resource
import signal
import socket
import subprocess
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from tp_policy_node.evaluation.episode import EpisodeResult
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import ArbitrationData, ChunkData, PolicyStatusData, TaskStatusData
from tp_wam_bridge.sim.scene import phases_of

STARTUP_TIMEOUT_S = 180.0  # wall time for the launch to come up (torch and the checkpoint load in the policy)


def free_udp_port() -> int:
    """A UDP port nobody uses on 127.0.0.1 now (for the simulated arms of one launch)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class LaunchSettings:
    """What one episode's `ros2 launch` gets besides its scene."""

    spec: str  # built-in cell spec name or YAML path
    task: str
    ckpt: str = ""  # a checkpoint, or
    replay_demo: str = ""  # DATASET.hdf5:DEMO (the demo's rows through the policy node)
    nfe: int = 10
    backend: str = "auto"
    replan: str = "execute"
    cameras: bool = True
    real_time_factor: float = 1.0
    bridge_config: str = ""
    sim_config: str = ""
    threads: int = 0  # the policy node's CPU threads (0: its default)

    def command(self, seed: int, port: int) -> list[str]:
        args = {"spec": self.spec, "task": self.task, "seed": str(seed), "use_sim_time": "true",
                "real_time_factor": f"{self.real_time_factor:g}", "cameras": "true" if self.cameras else "false",
                "port": str(port), "nfe": str(self.nfe), "backend": self.backend, "replan": self.replan}
        if self.ckpt:
            args["ckpt"] = self.ckpt
        if self.replay_demo:
            args["replay_demo"] = self.replay_demo
        if self.bridge_config:
            args["bridge_config"] = self.bridge_config
        if self.sim_config:
            args["sim_config"] = self.sim_config
        if self.threads:
            args["threads"] = str(self.threads)
        return ["ros2", "launch", "tp_wam_bridge", "sim_cell.launch.py", *(f"{k}:={v}" for k, v in args.items())]


def default_sigint() -> None:
    """In the launch's process, before exec: Ctrl-C back to its default. A program started in the background of a
    script (`nohup ... &`, a CI runner) inherits SIGINT ignored, and so would every process of the launch: `stop()`'s
    Ctrl-C would reach none of them and a recorder would never close its bag."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class LaunchedCell:
    """A `ros2 launch` in its own process group, its output in a log file; `stop()` is Ctrl-C to the group."""

    def __init__(self, command: list[str], log_path: Path, env: dict[str, str]):
        self.command = command
        self.log_path = Path(log_path)
        self._log = open(self.log_path, "wb")
        self._usage0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        self.proc = subprocess.Popen(command, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     start_new_session=True, env=env, preexec_fn=default_sigint)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 30.0) -> tuple[int, float]:
        """Ctrl-C to every process of the launch; (exit code, CPU seconds the launch's processes used). A launch
        that ignores it for `timeout_s` is killed (exit code -9)."""
        code = self.proc.poll()
        if code is None:
            _signal_group(self.proc.pid, signal.SIGINT)
            try:
                code = self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                _signal_group(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
                code = -signal.SIGKILL
        self._log.close()
        u = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (u.ru_utime - self._usage0.ru_utime) + (u.ru_stime - self._usage0.ru_stime)
        return int(code), float(cpu)

    def tail(self, chars: int = 3000) -> str:
        return self.log_path.read_bytes()[-chars:].decode(errors="replace")


def _signal_group(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)
    except ProcessLookupError:
        pass


@dataclass
class RosEpisode:
    """What the tool hears of one episode over ROS, and the EpisodeResult it makes of it. Feed it the messages
    (as tp_wam_bridge.msgs.convert data) from any thread-safe place; times are simulated (ROS time)."""

    index: int
    seed: int
    max_episode_s: float
    policy_start_s: float | None = None  # first arbitration state in POLICY
    task: TaskStatusData | None = None
    arbitration: ArbitrationData | None = None
    policy_alive: bool = False
    reached_s: dict[str, float] = field(default_factory=dict)
    mode_changes: list[tuple[float, str]] = field(default_factory=list)  # (stamp, "A->B: reason")
    delivery_delay_ms: list[float] = field(default_factory=list)
    chunks: int = 0
    problems: Counter = field(default_factory=Counter)
    problem_examples: dict[str, str] = field(default_factory=dict)
    error: str | None = None
    notes: list[str] = field(default_factory=list)  # e.g. a launch that did not end cleanly (the verdict stands)

    def on_task(self, status: TaskStatusData) -> None:
        self.task = status
        if self.policy_start_s is not None:
            for phase in phases_of(status.task)[1: status.phase_index + 1]:
                self.reached_s.setdefault(phase, status.stamp_s - self.policy_start_s)

    def on_arbitration(self, arb: ArbitrationData) -> None:
        prev = self.arbitration
        if arb.mode == Mode.POLICY and self.policy_start_s is None:
            self.policy_start_s = arb.stamp_s
        if prev is None or prev.mode != arb.mode:
            before = prev.mode.name if prev is not None else "-"
            self.mode_changes.append((arb.stamp_s, f"{before}->{arb.mode.name}: {arb.reason}"))
        self.arbitration = arb

    def on_chunk(self, chunk: ChunkData) -> None:
        if self.policy_start_s is not None:
            self.chunks += 1
            self.delivery_delay_ms.append(chunk.inference_latency_s * 1e3)

    def on_policy_status(self, status: PolicyStatusData) -> None:
        self.policy_alive = True
        if status.problem and self.policy_start_s is not None:
            key = status.problem.split(":")[0]
            self.problems[key] += 1
            self.problem_examples.setdefault(key, status.problem)

    def elapsed_s(self) -> float:
        if self.policy_start_s is None or self.task is None:
            return 0.0
        return self.task.stamp_s - self.policy_start_s

    def over(self) -> str | None:
        """Why the episode is over (None: not yet): the judge's verdict, or the time limit since POLICY began."""
        if self.task is not None and self.task.done:
            return self.task.end_reason
        if self.policy_start_s is not None and self.elapsed_s() >= self.max_episode_s - 1e-9:
            return f"time limit ({self.max_episode_s:.1f} s)"
        return None

    def result(self, wall_s: float, cpu_s: float) -> EpisodeResult:
        st = self.task
        end = self.error and f"error: {self.error.splitlines()[0]}" or self.over() or "ended before the verdict"
        success = bool(st is not None and st.success and self.error is None)
        phases = phases_of(st.task) if st is not None else ("none",)
        reached = {p: t for p, t in self.reached_s.items()}
        t0 = self.policy_start_s if self.policy_start_s is not None else (
            self.mode_changes[0][0] if self.mode_changes else 0.0)
        changes = [f"{t - t0:.2f}s {text}" for t, text in self.mode_changes]  # from POLICY's start
        return EpisodeResult(
            index=self.index, seed=self.seed, success=success, phase=st.phase if st else "none",
            phase_index=st.phase_index if st else 0, reached_s=reached, end_reason=end,
            duration_s=float(self.elapsed_s()),
            time_to_success_s=reached.get(phases[-1]) if success else None,
            wall_s=float(wall_s), cpu_s=float(cpu_s), chunks=self.chunks,
            chunks_rejected=int(self.arbitration.rejected_chunks) if self.arbitration else 0, rejected_by_kind={},
            latency_ms=[], latency_cpu_ms=[], delivery_delay_ms=list(self.delivery_delay_ms), transport_ee=[],
            straightness_ee=[], transport_joint=[], straightness_joint=[], mode_changes=changes,
            tick_problems=dict(self.problems), tick_problem_examples=dict(self.problem_examples),
            events=list(self.notes), frames_rendered=0, error=self.error,
        )


def wait_for(predicate, timeout_s: float, period_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return bool(predicate())


def episode_wall_timeout_s(max_episode_s: float, real_time_factor: float) -> float:
    """Wall time an episode may take once POLICY began: its simulated time on a cell running at a tenth of the
    asked real-time factor (a heavily loaded machine), then it is ended as an error."""
    return max_episode_s / max(0.1 * real_time_factor, 1e-3) + 30.0


def ros_environment(domain_id: int) -> dict[str, str]:
    """The environment of the launch and the tool's node: a DDS domain of their own, on this machine only."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def default_domain_id() -> int:
    """A domain unlikely to be the lab's (0) or another run's: 100..199 by process id."""
    return 100 + os.getpid() % 100


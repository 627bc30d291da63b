"""One closed-loop episode: the simulated cell (seeded scene), the bridge core in POLICY, the policy harness.

The bridge starts with POLICY requested, so it holds the arm until the first valid chunk arrives and then
executes chunks (ruckig streaming, clamps, receding horizon) exactly as on the cell; nobody touches the leader,
which follows the follower. An episode ends at the first of:
- what the task judge says (tp_wam_bridge.sim.task_judge, the same judge the ROS sim_cell publishes):
  `success_hold_s` after the task's success test came true (and it still holds), or the mug fell off the table;
- a simulation fault (reported with its reason);
- an exception in the bridge or the policy (a bug: the episode counts as failed, `error` holds the traceback,
  and the summary counts it, so one bad episode neither hides nor aborts the others);
- `max_episode_s` of simulated time.
Success is the scene's own test at the end (hang: the mug hangs on the peg and the hand has let go); the phase reached
(hang: none < grasped < carried < aligned < hung; each task's in tp_wam_bridge.sim.scene.TASK_PHASES) and when
each was first reached come with it.
"""

from __future__ import annotations

import dataclasses
import logging
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from tp_policy_node.evaluation.config import EvalConfig
from tp_policy_node.evaluation.harness import PolicyHarness
from tp_policy_node.evaluation.video import FrameRecorder
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.control.bridge_core import BridgeCore
from tp_wam_bridge.control.config import BridgeConfig
from tp_wam_bridge.sim.arm import SimFault
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import SimCellConfig
from tp_wam_bridge.sim.lockstep import LockstepRunner, RunnerConfig, RunObserver
from tp_wam_bridge.sim.task_judge import TaskJudge

log = logging.getLogger("tp_policy_node.evaluation")



@dataclass
class EpisodeResult:
    index: int
    seed: int
    success: bool
    phase: str
    phase_index: int
    reached_s: dict[str, float]
    end_reason: str
    duration_s: float  # simulated
    time_to_success_s: float | None  # when the mug came to hang (successes only)
    wall_s: float
    cpu_s: float
    chunks: int
    chunks_rejected: int
    rejected_by_kind: dict
    latency_ms: list[float]  # per policy step (observation build + inference), wall time on this machine
    latency_cpu_ms: list[float]  # the same steps' CPU time
    delivery_delay_ms: list[float]  # observation stamp -> chunk handed to the bridge (simulated)
    transport_ee: list[float]
    straightness_ee: list[float]
    transport_joint: list[float]
    straightness_joint: list[float]
    mode_changes: list[str]
    tick_problems: dict[str, int]
    tick_problem_examples: dict[str, str]
    events: list[str]
    frames_rendered: int
    video: str | None = None
    error: str | None = None
    contact_frames: list = field(default_factory=list, repr=False)  # [(t, {camera: rgb})], not serialized

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("contact_frames")
        return d


def policy_bridge_config(config: BridgeConfig, eval_config: EvalConfig) -> BridgeConfig:
    """The bridge configuration with POLICY requested from the start and the evaluation's stale-chunk timeout
    (everything else unchanged)."""
    timeout = eval_config.resolved_chunk_timeout_s(config.executor.chunk_timeout_s)
    return dataclasses.replace(
        config,
        arbitration=dataclasses.replace(config.arbitration, initial_mode="POLICY"),
        executor=dataclasses.replace(config.executor, chunk_timeout_s=timeout),
    )


def check_receding_horizon(config: BridgeConfig, execute_steps: int, period_s: float) -> None:
    """A stale-chunk bound shorter than the K executed rows would hold every chunk before its rows run out (an
    old bridge YAML with the per-tick 0.5 s): refused, naming both."""
    rows_s = execute_steps * period_s
    if config.executor.chunk_timeout_s <= rows_s:
        raise ConfigError("executor.chunk_timeout_s", f"{config.executor.chunk_timeout_s} s does not outlast the "
                          f"{execute_steps} executed rows of a chunk ({rows_s:.2f} s): the bridge would hold every "
                          "chunk before its rows run out (1.5 s is the shipped bound)")


def run_episode(
    policy,
    spec: CellSpec,
    index: int,
    seed: int,
    config: EvalConfig,
    sim_config: SimCellConfig,
    bridge_config: BridgeConfig,
    video_path=None,
    keep_frames: bool = False,
    extra_observers: Callable[[SimCell, BridgeCore], Sequence[RunObserver]] | None = None,
) -> EpisodeResult:
    """One episode on scene `seed`; `extra_observers(cell, bridge)` adds lockstep observers (diagnostics, tests)."""
    wall0, cpu0 = time.perf_counter(), time.process_time()
    bridge_config = policy_bridge_config(bridge_config, config)
    check_receding_horizon(bridge_config, config.execute_steps or policy.execute_steps, 1.0 / spec.policy_rate_hz)
    cell = SimCell(sim_config, spec, seed=seed)
    bridge = BridgeCore(bridge_config, spec, cell.follower_model, cell.leader_model)
    policy.reset()
    harness = PolicyHarness(policy, spec, bridge, cell.render, config, seed, fk=cell.follower_model.fk)
    observers = [harness, *(extra_observers(cell, bridge) if extra_observers else ())]
    recorder = None
    if video_path is not None or keep_frames:
        recorder = FrameRecorder(cell, video_path, config.video_fps,
                                 config.contact_sheet_times_s if keep_frames else (),
                                 status=lambda: cell.scene.status().phase)
        observers.append(recorder)
    runner = LockstepRunner(cell, bridge, None, observers,
                            RunnerConfig(max_duration_s=config.max_episode_s, render_images=False))
    rate = spec.policy_rate_hz
    t0 = cell.t_s
    first_tick = np.ceil(t0 * rate - 1e-9) / rate + config.tick_offset_s
    runner.add_periodic(1.0 / rate, harness.tick, first_s=first_tick)

    end_reason, error = f"time limit ({config.max_episode_s:.1f} s)", None
    judge = TaskJudge(cell, config.success_hold_s, seed)
    try:
        while cell.t_s - t0 < config.max_episode_s - 1e-9:
            try:
                runner.step_once()
            except SimFault as exc:
                end_reason = f"sim fault: {exc}"
                break
            except Exception as exc:  # noqa: BLE001 - recorded with its traceback, counted in the summary
                end_reason = f"error: {type(exc).__name__}: {exc}"
                error = traceback.format_exc()
                log.error("episode %d (seed %d) stopped by an error at t=%.3f s: %s", index, seed, cell.t_s, exc)
                break
            if judge.update() is not None:
                end_reason = judge.end_reason
                break
    except BaseException:
        if recorder is not None:
            recorder.abort()
        raise
    video = recorder.close() if recorder is not None else None
    status = cell.task_status()
    bstat = bridge.status()
    chunks = harness.log.chunks
    return EpisodeResult(
        index=index,
        seed=seed,
        success=bool(status.success),
        phase=status.phase,
        phase_index=status.phase_index,
        reached_s={k: float(v - t0) for k, v in status.reached.items()},
        end_reason=end_reason,
        duration_s=float(cell.t_s - t0),
        time_to_success_s=(float(status.reached[status.success_phase] - t0)
                           if status.success and status.success_phase in status.reached else None),
        wall_s=time.perf_counter() - wall0,
        cpu_s=time.process_time() - cpu0,
        chunks=len(chunks),
        chunks_rejected=int(bstat.chunks_rejected),
        rejected_by_kind=dict(bstat.rejected_by_kind),
        latency_ms=[c.compute_s * 1e3 for c in chunks],
        latency_cpu_ms=[c.compute_cpu_s * 1e3 for c in chunks],
        delivery_delay_ms=[(c.delivered_s - c.observation_s) * 1e3 for c in chunks],
        transport_ee=[c.transport_ee for c in chunks if c.transport_ee is not None],
        straightness_ee=[c.straightness_ee for c in chunks if c.straightness_ee is not None],
        transport_joint=[c.transport_joint for c in chunks if c.transport_joint is not None],
        straightness_joint=[c.straightness_joint for c in chunks if c.straightness_joint is not None],
        mode_changes=[f"{m.t_s - t0:.2f}s {m.previous.name}->{m.mode.name}: {m.reason}" for m in bridge.mode_history()],
        tick_problems=dict(harness.log.problems),
        tick_problem_examples=dict(harness.log.problem_examples),
        events=list(status.events),
        frames_rendered=harness.log.frames_rendered,
        video=str(video) if video else None,
        error=error,
        contact_frames=recorder.kept if recorder is not None else [],
    )

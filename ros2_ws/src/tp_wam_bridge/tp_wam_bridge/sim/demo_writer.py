"""Simulated teleoperated demos written as ROS 2 bags: one bag per demo, plus metadata and configs beside them.

Each demo is one episode of the lockstep runner: the simulated cell (seeded), the bridge core in TELEOP mode
(the same leader-follower coupling as on the real cell) and the scripted teleoperator pushing the leader.
Only successful episodes become bags (a failed or unreachable one is skipped with its reason, and the next
seed is tried, up to `max_attempts`), so the output folder holds exactly the demos a policy should learn from.

Output folder:
    demo_0000/            rosbag2 (MCAP) of seed 0 ...
    demo_0000.json        its metadata: task, seed, style, strategy, success, phase reached, timings, events
    sim_config.yaml       the SimCellConfig used
    teleop_config.yaml    the TeleoperatorConfig used (style included)
    bridge_config.yaml    the BridgeConfig used
    cell_spec.yaml        the cell spec the bags follow
    demos.json            summary: written and skipped seeds with reasons, speed
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.config_io import save_json, save_yaml
from tp_wam_bridge.msgs.bags import BagWriter
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import SimCellConfig
from tp_wam_bridge.sim.lockstep import LockstepRunner, RunnerConfig
from tp_wam_bridge.sim.recorder import BagRecorder, PipelinedBagRecorder, bag_custom_data
from tp_wam_bridge.sim.teleoperator import ScriptedTeleoperator, TeleoperatorConfig

log = logging.getLogger("tp_wam_bridge.sim.demos")


@dataclass(frozen=True)
class EpisodeResult:
    seed: int
    style: str
    written: bool
    reason: str  # why it was skipped ('' when written)
    strategy: str = ""
    success: bool = False
    phase: str = "none"
    end_reason: str = ""
    sim_duration_s: float = 0.0
    wall_s: float = 0.0
    bag: str = ""
    bag_bytes: int = 0
    sim_cpu_s: float = 0.0  # CPU time of the simulating process
    recorder_cpu_s: float = 0.0  # CPU time of the recorder process (pipelined recording)
    counts: dict[str, int] = field(default_factory=dict)
    reached: dict[str, float] = field(default_factory=dict)
    events: tuple[str, ...] = ()
    operator_log: tuple[str, ...] = ()
    task: str = ""  # the simulated cell's task (SimCellConfig.task)

    @property
    def real_time_factor(self) -> float:
        return self.sim_duration_s / self.wall_s if self.wall_s > 0 else 0.0


def default_controller_factory(spec: CellSpec, cell: SimCell):
    """The bridge core with its shipped configuration, in TELEOP (its initial mode)."""
    from tp_wam_bridge.control.bridge_core import BridgeCore
    from tp_wam_bridge.control.config import load_bridge_config

    return BridgeCore(load_bridge_config(), spec, cell.follower_model, cell.leader_model)


def recorded_spec(spec: CellSpec, cameras: bool) -> CellSpec:
    """The spec a demo bag follows: `spec` itself, or without its cameras (refused if the policy needs one)."""
    if cameras:
        return spec
    if spec.conditioning.cameras:
        raise ValueError(f"cell spec {spec.name!r} conditions the policy on cameras "
                         f"{list(spec.conditioning.cameras)}: its demos must record them")
    return dataclasses.replace(spec, cameras=())


def run_episode(
    seed: int,
    spec: CellSpec,
    sim_config: SimCellConfig,
    teleop_config: TeleoperatorConfig,
    bag_path: Path | None,
    runner_config: RunnerConfig | None = None,
    controller_factory: Callable[[CellSpec, SimCell], Any] = default_controller_factory,
    keep_failed: bool = False,
    storage: str = "mcap",
    pipelined: bool = True,
    cameras: bool = True,
) -> EpisodeResult:
    """One teleoperated episode; with bag_path, recorded to a bag that appears only if the episode is kept.

    cameras=False records every topic but the cameras' (nothing rendered): bags for a policy that sees no camera.
    """
    wall0, cpu0 = time.perf_counter(), time.process_time()
    cell = SimCell(sim_config, spec, seed=seed)
    operator = ScriptedTeleoperator(teleop_config, sim_config, cell.follower_model, cell.leader_model, cell.layout,
                                    seed, cell.follower.q)
    style = teleop_config.style
    if operator.failure:
        return EpisodeResult(seed, style, False, operator.failure, operator.strategy.name,
                             operator_log=tuple(operator.log), wall_s=time.perf_counter() - wall0,
                             task=sim_config.task)
    controller = controller_factory(spec, cell)
    recorder = None
    recorded = recorded_spec(spec, cameras)
    if bag_path is not None:
        if pipelined:
            recorder = PipelinedBagRecorder(bag_path, recorded, sim_config, storage)
        else:
            bag = BagWriter(bag_path, storage=storage, custom_data=bag_custom_data(sim_config))
            recorder = BagRecorder(bag, recorded)
    try:
        observers = [recorder] if recorder is not None else []
        rc = runner_config or RunnerConfig(render_images=recorder is not None and not pipelined and cameras)
        result = LockstepRunner(cell, controller, operator, observers, rc).run()
        st = result.status
        keep = st.success or keep_failed
        reason = "" if st.success else f"task not done ({st.phase} reached; {result.end_reason})"
        if recorder is not None:
            if keep:
                _close(recorder)
            else:
                _abort(recorder)
        size = _folder_bytes(bag_path) if (recorder is not None and keep) else 0
    except BaseException:
        if recorder is not None:
            _abort(recorder)
        raise
    return EpisodeResult(
        seed=seed, style=style, written=recorder is not None and keep, reason=reason,
        strategy=operator.strategy.name, success=st.success, phase=st.phase, end_reason=result.end_reason,
        sim_duration_s=result.sim_duration_s, wall_s=time.perf_counter() - wall0,
        bag=str(bag_path) if (recorder is not None and keep) else "", bag_bytes=size,
        sim_cpu_s=time.process_time() - cpu0, recorder_cpu_s=getattr(recorder, "cpu_s", 0.0),
        counts=result.counts, reached=st.reached, events=st.events, operator_log=tuple(operator.log),
        task=sim_config.task,
    )


def _close(recorder) -> None:
    if isinstance(recorder, PipelinedBagRecorder):
        recorder.close()
    else:
        recorder.sink.bag.close()


def _abort(recorder) -> None:
    if isinstance(recorder, PipelinedBagRecorder):
        recorder.abort()
    else:
        recorder.sink.bag.abort()


def _folder_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())


def _episode_job(args: tuple) -> EpisodeResult:
    return run_episode(*args)


def write_demos(
    out_dir: str | os.PathLike,
    episodes: int,
    style: str,
    seed: int,
    spec: CellSpec,
    sim_config: SimCellConfig | None = None,
    teleop_config: TeleoperatorConfig | None = None,
    max_attempts: int | None = None,
    workers: int = 1,
    keep_failed: bool = False,
    storage: str = "mcap",
    progress: Callable[[EpisodeResult, int, int], None] | None = None,
    cameras: bool = True,
) -> list[EpisodeResult]:
    """Write `episodes` successful demos from seeds seed, seed + 1, ... (skipping failures) into out_dir.

    Deterministic: the same arguments give the same demos whatever `workers` is (the first `episodes`
    seeds in order whose episode succeeds). Returns every attempted episode's result, in seed order.
    cameras=False leaves the camera topics out of every bag (run_episode).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sim_config = sim_config or SimCellConfig()
    teleop_config = dataclasses.replace(teleop_config or TeleoperatorConfig(), style=style)
    max_attempts = max_attempts or (2 * episodes + 5)
    from tp_wam_bridge.control.config import load_bridge_config

    existing = [p.name for p in out.glob("demo_*") if p.is_dir()]
    if existing:
        raise FileExistsError(f"{out} already holds demo bags ({', '.join(sorted(existing)[:3])}, ...); "
                              "write into an empty folder")
    save_yaml(sim_config, out / "sim_config.yaml")
    save_yaml(teleop_config, out / "teleop_config.yaml")
    save_yaml(load_bridge_config(), out / "bridge_config.yaml")
    save_yaml(recorded_spec(spec, cameras), out / "cell_spec.yaml")

    def job(s: int) -> tuple:
        return (s, spec, sim_config, teleop_config, out / f"demo_{s:04d}", None, default_controller_factory,
                keep_failed, storage, True, cameras)

    results: list[EpisodeResult] = []
    written = 0
    wall0 = time.perf_counter()
    seeds: Iterable[int] = range(seed, seed + max_attempts)
    if workers <= 1:
        for s in seeds:
            res = run_episode(*job(s))
            written += _record(res, out, results)
            if progress:
                progress(res, written, episodes)
            if written >= episodes:
                break
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            pending = list(seeds)
            futures = {}
            while pending or futures:
                while pending and len(futures) < workers and written + len(futures) < episodes:
                    s = pending.pop(0)
                    futures[s] = pool.submit(_episode_job, job(s))
                if not futures:
                    break
                s = min(futures)  # collect in seed order: the same demos whatever the worker count
                res = futures.pop(s).result()
                written += _record(res, out, results)
                if progress:
                    progress(res, written, episodes)
                if written >= episodes:
                    for other in futures.values():
                        other.cancel()
                    for other in sorted(futures):
                        _discard(futures[other], out)
                    break
    wall = time.perf_counter() - wall0
    save_json({
        "task": sim_config.task,
        "style": style,
        "first_seed": seed,
        "requested": episodes,
        "written": written,
        "attempted": len(results),
        "wall_s": wall,
        "sim_s": sum(r.sim_duration_s for r in results),
        "demos": [{"seed": r.seed, "bag": Path(r.bag).name, "strategy": r.strategy, "phase": r.phase,
                   "sim_duration_s": r.sim_duration_s} for r in results if r.written],
        "skipped": [{"seed": r.seed, "reason": r.reason} for r in results if not r.written],
    }, out / "demos.json")
    if written < episodes:
        log.warning("only %d of %d demos written after %d attempts", written, episodes, len(results))
    return results


def _record(res: EpisodeResult, out: Path, results: list[EpisodeResult]) -> int:
    results.append(res)
    if res.written:
        save_json(dataclasses.asdict(res), out / f"demo_{res.seed:04d}.json")
        return 1
    log.info("seed %d skipped: %s", res.seed, res.reason)
    return 0


def _discard(future, out: Path) -> None:
    """A demo finished past the requested count: remove its bag so the output stays deterministic."""
    try:
        res = future.result()
    except Exception:
        return
    if res.written and res.bag:
        import shutil

        shutil.rmtree(res.bag, ignore_errors=True)

"""Closed-loop evaluation of a checkpoint over held-out scenes, in parallel processes, summarised as JSON.

    report = evaluate("runs/train/tp", EvalConfig(episodes=50, nfe=10, workers=2), out_dir="runs/eval/tp")
    report["summary"]["success_rate"]

The checkpoint is loaded against the simulated cell's spec (a checkpoint for another cell is refused, naming the
mismatch), the episode seeds are checked against the scenes it was trained on (refused if they overlap), and
each worker process loads the policy once and runs its share of the episodes (one torch thread each, so two
workers use two cores without contention). Results do not depend on the worker count, except through the
measured latency (`latency: wall | cpu`); `latency: fixed` makes them exactly reproducible.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from tp_policy_node.checkpoint import CheckpointError, read_policy_meta, resolve_checkpoint_dir
from tp_policy_node.data.task import TaskMismatchError, check_task, checkpoint_task
from tp_policy_node.evaluation.config import EvalConfig
from tp_policy_node.evaluation.episode import EpisodeResult, run_episode
from tp_policy_node.evaluation.machine import machine_info
from tp_policy_node.evaluation.seeds import check_held_out, checkpoint_demo_seeds
from tp_policy_node.evaluation.video import contact_sheet, write_png
from tp_wam_bridge.cell_spec import CellSpec, load_cell_spec
from tp_wam_bridge.config_io import save_json, to_dict
from tp_wam_bridge.control.config import BridgeConfig, load_bridge_config
from tp_wam_bridge.sim.config import SimCellConfig
from tp_wam_bridge.sim.scene import PHASES, phases_of


def load_policy(ckpt, spec: CellSpec, threads: int = 1, backend: str = "eager"):
    """The checkpoint as a Policy for `spec` (CheckpointError naming any mismatch) on `backend`
    (eager | onnx | int8 | auto: policy/policy.py)."""
    import torch

    from tp_policy_node.policy.policy import Policy

    torch.set_num_threads(threads)
    return Policy.from_checkpoint(ckpt, device="cpu", expected_spec=spec, threads=threads, backend=backend)


# ------------------------------------------------------------------------------------------ worker processes
_WORKER: dict = {}


def _init_worker(ckpt: str, spec: CellSpec, threads: int, backend: str) -> None:
    _WORKER["policy"] = load_policy(ckpt, spec, threads, backend)
    _WORKER["spec"] = spec


def _run_job(job: tuple) -> EpisodeResult:
    index, seed, config, sim_config, bridge_config, video, keep = job
    return run_episode(_WORKER["policy"], _WORKER["spec"], index, seed, config, sim_config, bridge_config, video, keep)


def _video_path(out_dir: Path | None, index: int, seed: int) -> str | None:
    return None if out_dir is None else str(out_dir / "videos" / f"episode_{index:03d}_seed_{seed}.mp4")


def run_episodes(ckpt, spec: CellSpec, config: EvalConfig, sim_config: SimCellConfig, bridge_config: BridgeConfig,
                 out_dir: Path | None = None, progress: Callable[[EpisodeResult, int, int], None] | None = None,
                 policy=None) -> list[EpisodeResult]:
    seeds = config.episode_seeds()
    jobs = []
    for i, s in enumerate(seeds):
        video = _video_path(out_dir, i, s) if i in config.videos or config.outcome_videos else None
        keep = config.contact_sheet_episode == i
        jobs.append((i, s, config, sim_config, bridge_config, video, keep))
    results: list[EpisodeResult] = []
    if config.workers <= 1:
        if policy is None:
            policy = load_policy(ckpt, spec, config.threads, config.backend)
        _WORKER.update(policy=policy, spec=spec)
        for job in jobs:
            results.append(_run_job(job))
            if progress:
                progress(results[-1], len(results), len(jobs))
        return _keep_outcome_videos(results, config)
    ctx = mp.get_context("spawn")  # torch's thread pools do not survive fork
    with ProcessPoolExecutor(max_workers=min(config.workers, len(jobs)), mp_context=ctx, initializer=_init_worker,
                             initargs=(str(ckpt), spec, config.threads, config.backend)) as pool:
        futures = [pool.submit(_run_job, job) for job in jobs]
        for fut in futures:
            results.append(fut.result())
            if progress:
                progress(results[-1], len(results), len(jobs))
    return _keep_outcome_videos(results, config)


def _keep_outcome_videos(results: list[EpisodeResult], config: EvalConfig) -> list[EpisodeResult]:
    """With outcome_videos: delete every recorded video but the first success's, the first failure's and those
    asked for by index."""
    if not config.outcome_videos:
        return results
    keep = set(config.videos)
    for wanted in (True, False):
        first = next((r for r in results if r.success == wanted and r.video), None)
        if first is not None:
            keep.add(first.index)
    for r in results:
        if r.video and r.index not in keep:
            Path(r.video).unlink(missing_ok=True)
            r.video = None
    return results


# ------------------------------------------------------------------------------------------ summary
def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _stats(values) -> dict:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"count": 0, "mean": None, "median": None, "p95": None, "max": None}
    return {"count": int(v.size), "mean": float(v.mean()), "median": float(np.median(v)),
            "p95": float(np.percentile(v, 95)), "max": float(v.max())}


def summarize(results: list[EpisodeResult], phases: tuple[str, ...] = PHASES) -> dict:
    """Success with its 95 % interval, the rate of reaching each of the task's `phases`, timings, latencies."""
    n = len(results)
    wins = sum(r.success for r in results)
    lo, hi = wilson_interval(wins, n)
    reached = Counter()
    for r in results:
        for p in phases[1 : r.phase_index + 1]:
            reached[p] += 1
    cat = lambda key: [x for r in results for x in getattr(r, key)]  # noqa: E731
    return {
        "episodes": n,
        "successes": wins,
        "success_rate": wins / n if n else 0.0,
        "success_ci95": [lo, hi],
        "phase_reached_rate": {p: reached[p] / n for p in phases[1:]},
        "final_phase_counts": dict(Counter(r.phase for r in results)),
        "end_reasons": dict(Counter(r.end_reason.split(":")[0] for r in results)),
        "errors": sum(r.error is not None for r in results),
        "time_to_success_s": _stats([r.time_to_success_s for r in results if r.success]),
        "episode_s": _stats([r.duration_s for r in results]),
        "latency_ms": _stats(cat("latency_ms")),
        "latency_cpu_ms": _stats(cat("latency_cpu_ms")),
        "delivery_delay_ms": _stats(cat("delivery_delay_ms")),
        "chunks": sum(r.chunks for r in results),
        "chunks_rejected": sum(r.chunks_rejected for r in results),
        "rejected_by_kind": dict(sum((Counter(r.rejected_by_kind) for r in results), Counter())),
        "transport_ee": _stats(cat("transport_ee")),
        "straightness_ee": _stats(cat("straightness_ee")),
        "transport_joint_normalized": _stats(cat("transport_joint")),
        "straightness_joint_normalized": _stats(cat("straightness_joint")),
        "wall_s": float(sum(r.wall_s for r in results)),
        "cpu_s": float(sum(r.cpu_s for r in results)),
        "sim_s": float(sum(r.duration_s for r in results)),
    }


def checkpoint_sim_spec(meta: dict) -> CellSpec | str:
    """The spec to run a checkpoint on in the simulated cell when none is given: its own when it is a spec of the
    simulated cell (it declares the simulator's scene stream: cell_sim, cell_sim_jpeg_held with its JPEG cameras
    and held hand command, the privileged ones), else (a real cell's spec, or none recorded) cell_sim."""
    data = meta.get("cell_spec")
    if data:
        own = CellSpec.from_dict(data, source="policy.json:cell_spec")
        if own.scene is not None:
            return own
    return "cell_sim"


def resolve_cell(spec: CellSpec | str, sim_config: SimCellConfig | None,
                 bridge_config: BridgeConfig | None) -> tuple[CellSpec, SimCellConfig, BridgeConfig]:
    """The cell spec, simulated cell and bridge configuration an evaluation runs with (None: the defaults)."""
    spec = load_cell_spec(spec) if isinstance(spec, str) else spec
    return spec, sim_config or SimCellConfig(), bridge_config or load_bridge_config()


def episodes_report(checkpoint: dict, config: EvalConfig, sim_config: SimCellConfig, bridge_config: BridgeConfig,
                    nfe: int | None, sampler: str | None, seeds: dict, results: list[EpisodeResult],
                    wall_s: float) -> dict:
    """The JSON-able evaluation report (eval.json): what ran, on which cell and executor, and every episode."""
    return {
        "checkpoint": checkpoint,
        "task": sim_config.task,  # the simulated cell's task the episodes ran
        "phases": list(phases_of(sim_config.task)),
        "config": to_dict(config),
        "sim_config": to_dict(sim_config),  # the scene distribution the episodes were drawn from
        "bridge_config": to_dict(bridge_config),  # the executor law the chunks were played with
        "nfe": nfe,
        "sampler": sampler,
        "seeds": seeds,
        "summary": summarize(results, phases_of(sim_config.task)),
        "wall_s": wall_s,
        "machine": machine_info(),
        "episodes": [r.to_json() for r in results],
    }


def evaluate(
    ckpt,
    config: EvalConfig,
    spec: CellSpec | str | None = None,
    sim_config: SimCellConfig | None = None,
    bridge_config: BridgeConfig | None = None,
    out_dir: str | os.PathLike | None = None,
    progress: Callable[[EpisodeResult, int, int], None] | None = None,
    policy=None,
) -> dict:
    """Evaluate a checkpoint closed-loop; returns the JSON-able report (also written to out_dir/eval.json).

    spec None: the checkpoint's own spec when it is the simulated cell's, else cell_sim (`checkpoint_sim_spec`).
    Raises CheckpointError for a checkpoint that does not fit the cell and HeldOutError for seeds it saw.
    """
    # The task from policy.json alone, so a checkpoint of another task is refused before any (int8) export is built.
    meta = policy.meta if policy is not None else read_policy_meta(resolve_checkpoint_dir(ckpt))
    spec, sim_config, bridge_config = resolve_cell(spec if spec is not None else checkpoint_sim_spec(meta),
                                                   sim_config, bridge_config)
    trained_task = checkpoint_task(meta)
    try:
        task_notes = check_task(trained_task, sim_config.task, f"checkpoint {ckpt}")
    except TaskMismatchError as exc:
        raise CheckpointError(str(exc)) from None
    # Refuses a mismatching checkpoint up front; builds the int8 export once here, before any worker loads it.
    policy = policy or load_policy(ckpt, spec, config.threads, config.backend)
    seeds = config.episode_seeds()
    seed_check = check_held_out(seeds, checkpoint_demo_seeds(policy.meta), config.allow_demo_seeds)
    out = Path(out_dir) if out_dir is not None else None
    wall0 = time.perf_counter()
    results = run_episodes(ckpt, spec, config, sim_config, bridge_config, out, progress,
                           policy=policy if config.workers <= 1 else None)
    meta = policy.meta
    checkpoint = {
        "path": str(ckpt),
        "method": policy.method,
        "step": meta.get("step"),
        "preset": (meta.get("train") or {}).get("preset"),
        "parameters": meta.get("parameter_counts"),
        "dataset": (meta.get("dataset") or {}).get("path"),
        "backend": policy.backend,
        "backend_reason": policy.backend_reason,
        "task": trained_task,
        "cell_spec": spec.name,
        "observation": spec.observation_kind,  # 'privileged (state only)' for the simulator's true scene state
    }
    report = episodes_report(
        checkpoint, config, sim_config, bridge_config,
        nfe=config.nfe if config.nfe is not None else policy.model.method.default_nfe,
        sampler=config.sampler or policy.config.inference.sampler or policy.model.method.default_sampler,
        seeds={"first": seeds[0], "last": seeds[-1], "demo_seeds_known": len(seed_check.demo_seeds.seeds),
               "overlap": list(seed_check.overlap), "notes": list(seed_check.notes) + task_notes},
        results=results, wall_s=time.perf_counter() - wall0)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        sheet = next((r for r in results if r.contact_frames), None)
        if sheet is not None:
            title = (f"{policy.method} nfe {report['nfe']} - episode {sheet.index} (seed {sheet.seed}): "
                     f"{'success' if sheet.success else 'failure'}, phase {sheet.phase}")
            path = write_png(out / "contact_sheet.png", contact_sheet(sheet.contact_frames, title))
            report["contact_sheet"] = str(path)
        save_json(report, out / "eval.json")
    report["_results"] = results  # in-process callers (the report's contact sheet) get the frames too
    return report

"""A small scheduler: command-line jobs with dependencies, run as subprocesses on a fixed number of cores.

Each job is one tool invocation (tools/sim_demos.py, convert_bags.py, train.py, evaluate.py) that uses `cores`
of the machine; at most `slots` cores are busy at once, and a job starts when the jobs it depends on have
finished. Its output goes to its own log file; its wall time and CPU time (user + system of the job and every
process it waited for, from wait4) are measured, so stage timings can be stated independently of how busy a
shared machine was. A failed job stops the run: running jobs finish (or are terminated on Ctrl-C), nothing else
starts, and the error names the job, its exit status and the end of its log.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from tp_policy_node.pipeline.stages import PipelineError


@dataclass
class Job:
    name: str
    argv: list[str]
    log: Path
    deps: tuple[str, ...] = ()
    cores: int = 1
    on_success: Callable[["Job"], None] | None = None  # e.g. write the stage's completion marker
    prepare: Callable[[], None] | None = None  # run just before the job starts (clear its output folder ...)
    env: dict[str, str] = field(default_factory=dict)
    # Filled in when it ran:
    wall_s: float = 0.0
    cpu_s: float = 0.0
    peak_rss_mb: float = 0.0  # the largest resident set of the job's process tree (ru_maxrss)
    returncode: int | None = None
    started_s: float | None = None  # since the scheduler started


def _tail(path: Path, lines: int = 25) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


def run_jobs(jobs: Sequence[Job], slots: int, echo: Callable[[str], None] = print, poll_s: float = 0.1) -> None:
    """Run every job respecting dependencies and the core budget; raises PipelineError on the first failure."""
    by_name = {j.name: j for j in jobs}
    for j in jobs:
        missing = [d for d in j.deps if d not in by_name]
        if missing:
            raise PipelineError(f"job {j.name!r} depends on unknown jobs {missing}")
        if j.cores > slots:
            raise PipelineError(f"job {j.name!r} needs {j.cores} cores, only {slots} are available")
    pending = list(jobs)
    running: dict[int, tuple[Job, subprocess.Popen, float]] = {}
    done: set[str] = set()
    failed: Job | None = None
    t0 = time.perf_counter()
    busy = 0
    try:
        while pending or running:
            if failed is None:
                for job in list(pending):
                    if all(d in done for d in job.deps) and busy + job.cores <= slots:
                        if job.prepare is not None:
                            job.prepare()
                        job.log.parent.mkdir(parents=True, exist_ok=True)
                        with open(job.log, "w") as log:
                            env = {**os.environ, **job.env}
                            proc = subprocess.Popen(job.argv, stdout=log, stderr=subprocess.STDOUT, env=env,
                                                    start_new_session=True)
                        job.started_s = time.perf_counter() - t0
                        running[proc.pid] = (job, proc, time.perf_counter())
                        busy += job.cores
                        pending.remove(job)
                        echo(f"[{job.started_s:7.1f} s] start  {job.name}")
            elif not running:
                break
            if not running:
                if pending and failed is None:
                    blocked = [j.name for j in pending]
                    raise PipelineError(f"jobs {blocked} can never start (dependency cycle?)")
                break
            finished = False
            for pid in list(running):
                wpid, status, usage = os.wait4(pid, os.WNOHANG)
                if wpid == 0:
                    continue
                job, proc, start = running.pop(pid)
                proc.returncode = os.waitstatus_to_exitcode(status)
                busy -= job.cores
                job.wall_s = time.perf_counter() - start
                job.cpu_s = usage.ru_utime + usage.ru_stime
                job.peak_rss_mb = usage.ru_maxrss / 1024.0  # Linux reports KiB
                job.returncode = proc.returncode
                finished = True
                if job.returncode == 0:
                    if job.on_success is not None:
                        job.on_success(job)
                    done.add(job.name)
                    echo(f"[{time.perf_counter() - t0:7.1f} s] done   {job.name} ({job.wall_s:.1f} s wall, "
                         f"{job.cpu_s:.1f} s CPU)")
                elif failed is None:
                    failed = job
                    echo(f"[{time.perf_counter() - t0:7.1f} s] FAILED {job.name} (exit {job.returncode})")
            if not finished:
                time.sleep(poll_s)
    except BaseException:
        for _job, proc, _ in running.values():
            try:
                os.killpg(proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for _job, proc, _ in running.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
        raise
    if failed is not None:
        raise PipelineError(
            f"job {failed.name!r} failed with exit status {failed.returncode}; command: {' '.join(failed.argv)}\n"
            f"log {failed.log} ends with:\n{_tail(failed.log)}"
        )

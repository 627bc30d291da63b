"""The main job: simulated demos -> bags -> dataset -> TP, CFM, DDPM checkpoints -> closed-loop evaluations -> report.

Output folder (default runs/demo/):
    main_job.yaml                 the resolved configuration
    demos/                        the demo bags (tools/sim_demos.py), renamed into place when all are written
    data/demos.hdf5               the dataset (tools/convert_bags.py) + its summary
    train/<method>/               training runs (tools/train.py): checkpoints, log.csv, loss.png
    eval/<run>/                   closed-loop evaluations (tools/evaluate.py): eval.json, videos/, contact_sheet.png
    stages/<stage>.json           completion markers (pipeline/stages.py)
    logs/<stage>.log              each job's output
    timings.json                  wall and CPU time of every stage of every invocation
    report/report.md + *.png      the report (pipeline/report.py), rebuilt on every run

Every heavy stage is a tool invocation run as a subprocess on one core; `cores` of them run side by side
(jobs.py). Stages already finished with the same settings are skipped; an interrupted training resumes from its
newest checkpoint; nothing half-written is ever read (stages.py).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path

from tp_policy_node.pipeline.config import MainJobConfig
from tp_policy_node.pipeline.jobs import Job, run_jobs
from tp_policy_node.pipeline.stages import PipelineError, StageStore, fingerprint
from tp_wam_bridge.config_io import atomic_write_text, read_mapping, save_json, save_yaml, to_dict

TOOLS = Path(__file__).resolve().parents[5] / "tools"  # the checkout's tools/ (editable install)


def tool(name: str) -> list[str]:
    path = TOOLS / name
    if not path.is_file():
        raise PipelineError(f"tool {path} not found (run from a checkout of the repository)")
    return [sys.executable, str(path)]


class MainJob:
    def __init__(self, config: MainJobConfig, out_dir: str | Path, echo: Callable[[str], None] = print):
        self.config = config
        self.out = Path(out_dir)
        self.store = StageStore(self.out)
        self.echo = echo
        self.jobs: list[Job] = []
        self.skipped: list[str] = []
        self._running: set[str] = set()

    # ------------------------------------------------------------------------------------------ paths
    @property
    def demos_dir(self) -> Path:
        return self.out / "demos"

    @property
    def dataset(self) -> Path:
        return self.out / "data" / "demos.hdf5"

    def train_dir(self, method: str) -> Path:
        return self.out / "train" / method

    def eval_dir(self, run_name: str) -> Path:
        return self.out / "eval" / run_name

    def log(self, stage: str) -> Path:
        return self.out / "logs" / f"{stage}.log"

    # ------------------------------------------------------------------------------------------ fingerprints
    def fp_demos(self) -> str:
        return fingerprint("demos", self.config.spec, to_dict(self.config.demos))

    def fp_dataset(self) -> str:
        return fingerprint("dataset", self.fp_demos())

    def fp_train(self, method: str) -> str:
        t = self.config.training
        return fingerprint("train", self.fp_dataset(), method, t.preset, t.steps, t.batch_size, t.seed,
                           t.time_limit_s, t.overrides(method))

    def fp_eval(self, run) -> str:
        return fingerprint("eval", self.fp_train(run.method), to_dict(self.config.eval), to_dict(run),
                           self.config.spec)

    # ------------------------------------------------------------------------------------------ planning
    def _todo(self, stage: str, fp: str, upstream: tuple[str, ...]) -> bool:
        """Whether a stage must run: not finished, finished with other settings, or an upstream stage runs."""
        rerun = [u for u in upstream if u in self._running]
        if rerun:
            self.store.clear(stage)
            return True
        state = self.store.status(stage, fp)
        if state == "done":
            self.skipped.append(stage)
            return False
        if state == "stale":
            self.echo(f"stage {stage}: settings changed since it finished: redoing it")
            self.store.clear(stage)
        return True

    def plan(self) -> list[Job]:
        """The jobs still to run (finished stages are skipped); raises PipelineError for untrustworthy artifacts."""
        cfg = self.config
        self.jobs, self.skipped, self._running = [], [], set()

        def add(job: Job) -> None:
            self.jobs.append(job)
            self._running.add(job.name)

        if self._todo("demos", self.fp_demos(), ()):
            add(self._demos_job())
        if self._todo("dataset", self.fp_dataset(), ("demos",)):
            add(self._dataset_job(tuple(d for d in ("demos",) if d in self._running)))
        for method in cfg.training.methods:
            if self._todo(f"train_{method}", self.fp_train(method), ("dataset",)):
                add(self._train_job(method, tuple(d for d in ("dataset",) if d in self._running)))
        for run in cfg.runs:
            train = f"train_{run.method}"
            if self._todo(f"eval_{run.name}", self.fp_eval(run), (train,)):
                add(self._eval_job(run, tuple(d for d in (train,) if d in self._running)))
        return self.jobs

    def _mark(self, stage: str, fp: str, artifact: Path, content_digest: bool = True):
        def on_success(job: Job) -> None:
            self.store.mark(stage, fp, artifact, {"wall_s": job.wall_s, "cpu_s": job.cpu_s,
                                                  "command": job.argv}, content_digest)
        return on_success

    def _demos_job(self) -> Job:
        d = self.config.demos
        partial = self.out / "demos.partial"
        # A previous run's half-written demos are never used: start them again in an empty folder.
        shutil.rmtree(partial, ignore_errors=True)
        if self.demos_dir.exists():
            shutil.rmtree(self.demos_dir)
        argv = tool("sim_demos.py") + ["--episodes", str(d.episodes), "--style", d.style, "--out", str(partial),
                                       "--seed", str(d.seed), "--workers", str(d.workers), "--spec", self.config.spec]
        fp = self.fp_demos()

        def finish(job: Job) -> None:
            partial.rename(self.demos_dir)  # the bag paths the dataset records are the final ones
            self._mark("demos", fp, self.demos_dir, content_digest=False)(job)

        # The demo writer runs `workers` simulations at once: it takes that many cores.
        return Job("demos", argv, self.log("demos"), cores=min(d.workers, self.config.cores), on_success=finish)

    def _dataset_job(self, deps) -> Job:
        self.dataset.parent.mkdir(parents=True, exist_ok=True)
        workers = min(2, self.config.cores)
        argv = tool("convert_bags.py") + [str(self.demos_dir), "--spec", self.config.spec, "--out", str(self.dataset),
                                          "--workers", str(workers), "--strict", "--quiet"]
        return Job("dataset", argv, self.log("dataset"), deps=deps, cores=workers,
                   on_success=self._mark("dataset", self.fp_dataset(), self.dataset))

    def _train_job(self, method: str, deps) -> Job:
        t = self.config.training
        run_dir = self.train_dir(method)
        fp = self.fp_train(method)
        stamp = run_dir / "pipeline_fingerprint.txt"
        # Resume only a run of these very settings on this very dataset (not one being rebuilt now).
        resume = ("dataset" not in self._running and run_dir.exists() and stamp.is_file()
                  and stamp.read_text().strip() == fp and any((run_dir / "checkpoints").glob("step_*")))
        if run_dir.exists() and not resume:
            shutil.rmtree(run_dir)  # another configuration's (or an unmarked) run: start afresh
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(stamp, fp + "\n")
        argv = tool("train.py") + ["--data", str(self.dataset), "--out", str(run_dir), "--preset", t.preset,
                                   "--method", method, "--steps", str(t.steps), "--batch-size", str(t.batch_size),
                                   "--seed", str(t.seed), "--threads", "1", "--no-progress"]
        if t.time_limit_s is not None:
            argv += ["--time-limit-s", str(t.time_limit_s)]
        for key, value in t.overrides(method).items():
            argv += ["--set", f"{key}={_yaml_scalar(value)}"]
        if resume:
            argv.append("--resume")
            self.echo(f"stage train_{method}: resuming the interrupted run from its newest checkpoint")
        return Job(f"train_{method}", argv, self.log(f"train_{method}"), deps=deps,
                   on_success=self._mark(f"train_{method}", fp, run_dir))

    def _eval_job(self, run, deps) -> Job:
        out = self.eval_dir(run.name)
        shutil.rmtree(out, ignore_errors=True)  # an unmarked evaluation is redone from scratch
        out.mkdir(parents=True, exist_ok=True)
        base = self.config.eval
        cfg = to_dict(base)
        cfg.update({"episodes": run.episodes, "nfe": run.nfe, "sampler": run.sampler,
                    "noise_scale": run.noise_scale, "videos": list(run.videos), "workers": 1, "threads": 1,
                    "contact_sheet_episode": 0 if run.contact_sheet else None})
        cfg_path = out.parent / f"{run.name}.eval_config.yaml"
        save_yaml(cfg, cfg_path)
        argv = tool("evaluate.py") + ["--ckpt", str(self.train_dir(run.method)), "--config", str(cfg_path),
                                      "--out", str(out), "--spec", self.config.spec, "--quiet"]
        return Job(f"eval_{run.name}", argv, self.log(f"eval_{run.name}"), deps=deps,
                   on_success=self._mark(f"eval_{run.name}", self.fp_eval(run), out / "eval.json"))

    # ------------------------------------------------------------------------------------------ running
    def run(self, report: bool = True) -> Path | None:
        self.out.mkdir(parents=True, exist_ok=True)
        save_yaml(self.config, self.out / "main_job.yaml")
        jobs = self.plan()
        if self.skipped:
            self.echo(f"already finished (skipped): {', '.join(self.skipped)}")
        wall0 = time.perf_counter()
        try:
            run_jobs(jobs, self.config.cores, echo=self.echo)
        finally:
            self._save_timings(jobs, time.perf_counter() - wall0)
        if not report:
            return None
        from tp_policy_node.pipeline.report import write_report

        return write_report(self)

    def _save_timings(self, jobs: list[Job], wall_s: float) -> None:
        path = self.out / "timings.json"
        history = read_mapping(path).get("invocations", []) if path.is_file() else []
        history.append({
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(time.time() - wall_s)),
            "wall_s": wall_s,
            "skipped": list(self.skipped),
            "jobs": [{"name": j.name, "wall_s": j.wall_s, "cpu_s": j.cpu_s, "started_s": j.started_s,
                      "returncode": j.returncode} for j in jobs],
        })
        save_json({"invocations": history}, path)


def _yaml_scalar(value) -> str:
    """A --set value train.py parses back to the same value (JSON is YAML)."""
    return json.dumps(value)

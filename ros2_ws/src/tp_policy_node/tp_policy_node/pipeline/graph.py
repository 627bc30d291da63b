"""A graph of resumable stages (demos, dataset, training, evaluation) over one output folder.

The main job (main_job.py) and the study (study.py) are both such graphs; this module knows how each kind of
stage is run (which tool, which arguments), where its artifact lives, what its fingerprint covers, and how to
resume it. `plan()` decides what must run (stages.py rules; a stage whose upstream runs again runs again too)
and returns the jobs without touching any file (a job clears its own output only when it starts); `run()`
runs them on the core budget (jobs.py) and records timings.

Layout under the output folder: `<kind dir>/<stage name>/...` (demos/, data/, train/, eval/), `stages/`
(markers), `logs/` (one per job), `timings.json`.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tp_policy_node.evaluation.config import EvalConfig
from tp_policy_node.pipeline.config import DemosConfig, EvalRun, StudentConfig, TrainingConfig
from tp_policy_node.pipeline.jobs import Job, run_jobs
from tp_policy_node.pipeline.stages import PipelineError, StageStore, fingerprint
from tp_policy_node.train.config import preset_dict
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import atomic_write_text, read_mapping, save_json, save_yaml, to_dict
from tp_wam_bridge.control.config import BridgeConfig
from tp_wam_bridge.sim.config import DEFAULT_TASK, SimCellConfig
from tp_wam_bridge.sim.teleoperator import TeleoperatorConfig

TOOLS = Path(__file__).resolve().parents[5] / "tools"  # the checkout's tools/ (editable install)


def tool(name: str) -> list[str]:
    path = TOOLS / name
    if not path.is_file():
        raise PipelineError(f"tool {path} not found (run from a checkout of the repository)")
    return [sys.executable, str(path)]


@dataclass
class Stage:
    name: str
    kind: str  # demos | dataset | train | eval
    fingerprint: str
    upstream: tuple[str, ...]
    artifact: Path
    build: Callable[["Stage"], Job]  # called at plan time when the stage must run
    content_digest: bool = True
    params: dict = field(default_factory=dict)


class StageGraph:
    def __init__(self, out_dir: str | Path, spec: str = "cell_sim", cores: int = 2,
                 echo: Callable[[str], None] = print, sim: SimCellConfig | None = None,
                 bridge: BridgeConfig | None = None):
        self.out = Path(out_dir)
        self.spec = spec
        # The bridge configuration of every evaluation (None: the shipped one), written beside the run.
        self.bridge = bridge
        # The simulated cell of the demos and of every evaluation (None: the built-in one); one file for both,
        # so the policies are evaluated on the very scene distribution they were shown.
        self.sim = sim
        self.cores = cores
        self.echo = echo
        self.store = StageStore(self.out)
        self.stages: dict[str, Stage] = {}
        self.jobs: list[Job] = []
        self.skipped: list[str] = []
        self._running: set[str] = set()

    # ------------------------------------------------------------------------------------------ paths
    def log(self, stage: str) -> Path:
        return self.out / "logs" / f"{stage}.log"

    def fp(self, name: str) -> str:
        return self.stages[name].fingerprint

    @property
    def sim_config_path(self) -> Path:
        return self.out / "sim_config.yaml"

    def _sim_args(self) -> list[str]:
        """The --sim-config arguments of a tool (and the file they name, written when a job starts)."""
        if self.sim is None:
            return []
        return ["--sim-config", str(self.sim_config_path)]

    def _write_sim_config(self) -> None:
        if self.sim is not None:
            save_yaml(self.sim, self.sim_config_path)

    def _sim_record(self):
        if self.sim is None:
            return None
        record = to_dict(self.sim)
        if record.get("task") == DEFAULT_TASK:
            del record["task"]  # the task before the ladder: runs from before it keep their fingerprints
        return record

    @property
    def bridge_config_path(self) -> Path:
        return self.out / "bridge_config.yaml"

    def _bridge_args(self) -> list[str]:
        return [] if self.bridge is None else ["--bridge-config", str(self.bridge_config_path)]

    def _bridge_record(self):
        return None if self.bridge is None else to_dict(self.bridge)

    def _write_cell_configs(self) -> None:
        """The sim and bridge configuration files a closed-loop job's --sim-config / --bridge-config name."""
        self._write_sim_config()
        if self.bridge is not None:
            save_yaml(self.bridge, self.bridge_config_path)

    def _resumable(self, run_dir: Path, fp: str, upstream: str,
                   has_progress: Callable[[], bool]) -> tuple[bool, Callable[[], None]]:
        """(resume, prepare) of a stage whose run folder an interrupted job can go on with: resume only a run of
        these very settings (its fingerprint stamp) on an upstream artifact not being rebuilt now, with something
        done (`has_progress`); prepare clears any other run's folder and stamps it with `fp`."""
        stamp = run_dir / "pipeline_fingerprint.txt"
        resume = (upstream not in self._running and stamp.is_file() and stamp.read_text().strip() == fp
                  and has_progress())

        def prepare() -> None:
            if run_dir.exists() and not resume:
                shutil.rmtree(run_dir)  # another configuration's (or an unmarked) run: start afresh
            run_dir.mkdir(parents=True, exist_ok=True)
            atomic_write_text(stamp, fp + "\n")

        return resume, prepare

    def _add(self, stage: Stage) -> Stage:
        if stage.name in self.stages:
            raise PipelineError(f"stage {stage.name!r} defined twice")
        missing = [u for u in stage.upstream if u not in self.stages]
        if missing:
            raise PipelineError(f"stage {stage.name!r} needs undefined stages {missing}")
        self.stages[stage.name] = stage
        return stage

    # ------------------------------------------------------------------------------------------ stage kinds
    def demos(self, name: str, cfg: DemosConfig, folder: Path) -> Stage:
        record = to_dict(cfg)
        teleop = dataclasses.replace(cfg.teleop, style=cfg.style)  # the demos' style is DemosConfig's
        if cfg.teleop == TeleoperatorConfig():
            del record["teleop"]  # the default operator: runs from before the option keep their fingerprints
        fp = fingerprint("demos", self.spec, record, self._sim_record())
        teleop_path = self.out / "teleop_config.yaml"

        def build(stage: Stage) -> Job:
            partial = folder.with_name(folder.name + ".partial")

            def prepare() -> None:
                # A previous run's half-written demos are never used: start again in an empty folder.
                shutil.rmtree(partial, ignore_errors=True)
                if folder.exists():
                    shutil.rmtree(folder)
                partial.parent.mkdir(parents=True, exist_ok=True)
                self._write_sim_config()
                save_yaml(teleop, teleop_path)

            argv = tool("sim_demos.py") + ["--episodes", str(cfg.episodes), "--style", cfg.style, "--out",
                                           str(partial), "--seed", str(cfg.seed), "--workers", str(cfg.workers),
                                           "--spec", self.spec, "--teleop-config", str(teleop_path),
                                           *self._sim_args()]
            if not cfg.records_cameras(load_cell_spec(self.spec)):
                argv.append("--no-cameras")
            mark = self._marker(stage)

            def finish(job: Job) -> None:
                partial.rename(folder)  # the bag paths the dataset records are the final ones
                mark(job)

            # The demo writer simulates `workers` episodes at once: it takes that many cores.
            return Job(name, argv, self.log(name), deps=self._deps(stage), cores=min(cfg.workers, self.cores),
                       on_success=finish, prepare=prepare)

        return self._add(Stage(name, "demos", fp, (), folder, build, content_digest=False))

    def dataset(self, name: str, demos_stage: str, path: Path) -> Stage:
        fp = fingerprint("dataset", self.fp(demos_stage))
        demos_dir = self.stages[demos_stage].artifact

        def build(stage: Stage) -> Job:
            workers = min(2, self.cores)
            argv = tool("convert_bags.py") + [str(demos_dir), "--spec", self.spec, "--out", str(path),
                                              "--workers", str(workers), "--strict", "--quiet"]
            return Job(name, argv, self.log(name), deps=self._deps(stage), cores=workers,
                       on_success=self._marker(stage), prepare=lambda: path.parent.mkdir(parents=True, exist_ok=True))

        return self._add(Stage(name, "dataset", fp, (demos_stage,), path, build))

    def training(self, name: str, dataset_stage: str, method: str, cfg: TrainingConfig, run_dir: Path,
                 extra: dict | None = None) -> Stage:
        overrides = {**cfg.overrides(method), **(extra or {})}
        # The preset's own values too: a preset whose recipe changed retrains (train.config.preset_dict).
        fp = fingerprint("train", self.fp(dataset_stage), method, cfg.preset, preset_dict(cfg.preset, method),
                         cfg.steps_for(method), cfg.batch_size, cfg.seed, cfg.time_limit_s, overrides)
        data = self.stages[dataset_stage].artifact

        threads = min(cfg.threads, self.cores)

        def build(stage: Stage) -> Job:
            resume, prepare = self._resumable(run_dir, fp, dataset_stage,
                                              lambda: any((run_dir / "checkpoints").glob("step_*")))
            argv = tool("train.py") + ["--data", str(data), "--out", str(run_dir), "--preset", cfg.preset,
                                       "--method", method, "--steps", str(cfg.steps_for(method)), "--batch-size",
                                       str(cfg.batch_size), "--seed", str(cfg.seed), "--threads", str(threads),
                                       "--no-progress"]
            if cfg.time_limit_s is not None:
                argv += ["--time-limit-s", str(cfg.time_limit_s)]
            for key, value in overrides.items():
                argv += ["--set", f"{key}={json.dumps(value)}"]  # JSON is YAML: train.py parses it back
            if resume:
                argv.append("--resume")
                self.echo(f"stage {name}: resuming the interrupted run from its newest checkpoint")
            return Job(name, argv, self.log(name), deps=self._deps(stage), on_success=self._marker(stage),
                       prepare=prepare, cores=threads)

        return self._add(Stage(name, "train", fp, (dataset_stage,), run_dir, build,
                               params={"method": method, "overrides": overrides}))

    def student(self, name: str, train_stage: str, cfg: StudentConfig, base: EvalConfig, run_dir: Path) -> Stage:
        """The one-step student of a Temporal Policy run (tools/distill_on_policy.py), its rollouts on the cell of
        the evaluations with `base`'s closed-loop settings; an interrupted one goes on after its last round."""
        fp = fingerprint("student", self.fp(train_stage), to_dict(cfg), to_dict(base), self.spec,
                         self._sim_record(), self._bridge_record())
        teacher = self.stages[train_stage].artifact
        config_path = run_dir.with_name(run_dir.name + ".on_policy.yaml")

        def build(stage: Stage) -> Job:
            resume, start_dir = self._resumable(run_dir, fp, train_stage, lambda: True)

            def prepare() -> None:
                start_dir()
                rollout = {k: v for k, v in to_dict(base).items()
                           if k not in ("videos", "outcome_videos", "contact_sheet_episode", "workers")}
                save_yaml({"teacher": str(teacher), "rounds": cfg.rounds, "rollout_episodes": cfg.rollout_episodes,
                           "steps": cfg.steps, **cfg.set, "rollout": {**rollout, "contact_sheet_episode": None,
                                                                      "transport_every": 0}}, config_path)
                self._write_cell_configs()

            argv = tool("distill_on_policy.py") + ["--config", str(config_path), "--out", str(run_dir), "--spec",
                                                   self.spec, *self._sim_args(), *self._bridge_args()]
            if resume:
                argv.append("--resume")
                self.echo(f"stage {name}: going on after the interrupted run's last finished round")
            return Job(name, argv, self.log(name), deps=self._deps(stage), on_success=self._marker(stage),
                       prepare=prepare)

        return self._add(Stage(name, "train", fp, (train_stage,), run_dir, build, params={"student": True}))

    def evaluation(self, name: str, train_stage: str, run: EvalRun, base: EvalConfig, out: Path,
                   checkpoint: str | None = None) -> Stage:
        """checkpoint: a step folder name under the run's checkpoints (None: the run's latest)."""
        record = to_dict(run)
        if not record["student"]:
            del record["student"]  # the policies' own evaluations keep the fingerprints they had before students
        fp = fingerprint("eval", self.fp(train_stage), to_dict(base), record, self.spec, checkpoint,
                         self._sim_record(), self._bridge_record())
        run_dir = self.stages[train_stage].artifact

        def build(stage: Stage) -> Job:
            cfg = to_dict(base)
            cfg.update({"episodes": run.episodes, "nfe": run.nfe, "sampler": run.sampler,
                        "noise_scale": run.noise_scale, "videos": list(run.videos), "workers": 1, "threads": 1,
                        "outcome_videos": run.outcome_videos,
                        "contact_sheet_episode": 0 if run.contact_sheet else None})
            ckpt = run_dir / "checkpoints" / checkpoint if checkpoint else run_dir
            return self._evaluate_job(stage, cfg, out, ["--ckpt", str(ckpt)])

        return self._add(Stage(name, "eval", fp, (train_stage,), out / "eval.json", build,
                               params={"run": run, "checkpoint": checkpoint, "train": train_stage}))

    def replay(self, name: str, dataset_stage: str, base: EvalConfig, episodes: int, out: Path) -> Stage:
        """The dataset's demos replayed as chunks through the bridge on their own scenes (evaluate.py
        --replay-demos): the success a perfect imitator of the demos would have, the learned policies' ceiling."""
        fp = fingerprint("replay", self.fp(dataset_stage), to_dict(base), episodes, self.spec, self._sim_record(),
                         self._bridge_record())
        dataset = self.stages[dataset_stage].artifact

        def build(stage: Stage) -> Job:
            cfg = to_dict(base)
            cfg.update({"episodes": episodes, "videos": [], "workers": 1, "threads": 1,
                        "contact_sheet_episode": None})
            return self._evaluate_job(stage, cfg, out, ["--replay-demos", str(dataset)])

        return self._add(Stage(name, "eval", fp, (dataset_stage,), out / "eval.json", build,
                               params={"replay": True}))

    def over_ros(self, name: str, train_stage: str, base: EvalConfig, nfe: int, episodes: int, out: Path,
                 after: tuple[str, ...] = ()) -> Stage:
        """The checkpoint over the real ROS 2 graph (tools/ros_evaluate.py, one launch per held-out scene), after
        the `after` stages and on every core: its nodes run beside each other, in real processes."""
        fp = fingerprint("over_ros", self.fp(train_stage), to_dict(base), nfe, episodes, self.spec,
                         self._sim_record(), self._bridge_record())
        run_dir = self.stages[train_stage].artifact

        def build(stage: Stage) -> Job:
            def prepare() -> None:
                shutil.rmtree(out, ignore_errors=True)
                out.mkdir(parents=True, exist_ok=True)
                self._write_cell_configs()

            argv = tool("ros_evaluate.py") + [
                "--ckpt", str(run_dir), "--episodes", str(episodes), "--seed", str(base.seed), "--nfe", str(nfe),
                "--backend", base.backend, "--replan", base.replan, "--max-episode-s", str(base.max_episode_s),
                "--out", str(out), "--spec", self.spec, *self._sim_args(), *self._bridge_args()]
            return Job(stage.name, argv, self.log(stage.name), deps=self._deps(stage), cores=self.cores,
                       on_success=self._marker(stage), prepare=prepare)

        return self._add(Stage(name, "eval", fp, (train_stage, *after), out / "eval.json", build,
                               params={"over_ros": True}))

    def _evaluate_job(self, stage: Stage, cfg: dict, out: Path, what: list[str]) -> Job:
        """A tools/evaluate.py job writing out/eval.json, its EvalConfig saved beside the folder."""
        cfg_path = out.parent / f"{out.name}.eval_config.yaml"

        def prepare() -> None:
            shutil.rmtree(out, ignore_errors=True)  # an unmarked evaluation is redone from scratch
            out.mkdir(parents=True, exist_ok=True)
            save_yaml(cfg, cfg_path)
            self._write_cell_configs()

        argv = tool("evaluate.py") + [*what, "--config", str(cfg_path), "--out", str(out), "--spec", self.spec,
                                      "--quiet", *self._sim_args(), *self._bridge_args()]
        return Job(stage.name, argv, self.log(stage.name), deps=self._deps(stage), on_success=self._marker(stage),
                   prepare=prepare)

    # ------------------------------------------------------------------------------------------ planning
    def _deps(self, stage: Stage) -> tuple[str, ...]:
        return tuple(u for u in stage.upstream if u in self._running)

    def _marker(self, stage: Stage):
        def on_success(job: Job) -> None:
            self.store.mark(stage.name, stage.fingerprint, stage.artifact,
                            {"wall_s": job.wall_s, "cpu_s": job.cpu_s, "peak_rss_mb": job.peak_rss_mb,
                             "command": job.argv}, stage.content_digest)
        return on_success

    def _todo(self, stage: Stage) -> bool:
        """Whether a stage must run: not finished, finished with other settings, or an upstream stage runs."""
        if any(u in self._running for u in stage.upstream):
            return True
        state = self.store.status(stage.name, stage.fingerprint)
        if state == "done":
            self.skipped.append(stage.name)
            return False
        if state == "stale":
            self.echo(f"stage {stage.name}: settings changed since it finished: redoing it")
        return True

    def downstream(self, name: str) -> list[str]:
        """Every stage that (transitively) reads stage `name`'s artifact."""
        out: list[str] = []
        for stage in self.stages.values():  # definition order is a topological order
            if any(u == name or u in out for u in stage.upstream):
                out.append(stage.name)
        return out

    def plan(self) -> list[Job]:
        """The jobs still to run, in definition order (finished stages skipped), without touching any file;
        PipelineError for an artifact that cannot be trusted."""
        self.jobs, self.skipped, self._running = [], [], set()
        for stage in self.stages.values():
            if self._todo(stage):
                job = stage.build(stage)
                job.prepare = self._invalidating(stage.name, job.prepare)
                self.jobs.append(job)
                self._running.add(stage.name)
        return self.jobs

    def _invalidating(self, name: str, prepare):
        """Before a stage runs again, its marker and those of every stage downstream of it go: should the run
        be interrupted, nothing computed from the old artifact can pass for finished."""
        def run() -> None:
            for stage in [name, *self.downstream(name)]:
                self.store.clear(stage)
            if prepare is not None:
                prepare()
        return run

    def run(self, config_record=None) -> list[Job]:
        self.out.mkdir(parents=True, exist_ok=True)
        if config_record is not None:
            save_yaml(config_record[1], self.out / config_record[0])
        jobs = self.plan()
        if self.skipped:
            self.echo(f"already finished (skipped): {', '.join(self.skipped)}")
        wall0 = time.perf_counter()
        try:
            run_jobs(jobs, self.cores, echo=self.echo)
        finally:
            self._save_timings(jobs, time.perf_counter() - wall0)
        return jobs

    def _save_timings(self, jobs: list[Job], wall_s: float) -> None:
        path = self.out / "timings.json"
        history = read_mapping(path).get("invocations", []) if path.is_file() else []
        history.append({
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(time.time() - wall_s)),
            "wall_s": wall_s,
            "skipped": list(self.skipped),
            "jobs": [{"name": j.name, "wall_s": j.wall_s, "cpu_s": j.cpu_s, "peak_rss_mb": j.peak_rss_mb,
                      "started_s": j.started_s,
                      "returncode": j.returncode} for j in jobs],
        })
        save_json({"invocations": history}, path)

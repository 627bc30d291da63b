"""The main job: simulated demos -> bags -> dataset -> TP, CFM, DDPM checkpoints -> closed-loop evaluations -> report.

Output folder (default runs/demo/):
    main_job.yaml                 the resolved configuration
    sim_config.yaml               the simulated cell of the demos and of the evaluations (config.sim)
    bridge_config.yaml            the bridge configuration of the evaluations (shipped, with config.executor)
    demos/                        the demo bags (tools/sim_demos.py), renamed into place when all are written
    data/demos.hdf5               the dataset (tools/convert_bags.py) + its summary
    train/<method>/               training runs (tools/train.py): checkpoints, log.csv, loss.png
    train/temporal_student/       the one-step student of train/temporal (tools/distill_on_policy.py), its
                                  rounds (rounds.jsonl), rollouts and checkpoints; its config beside it
    eval/<run>/                   closed-loop evaluations (tools/evaluate.py): eval.json, videos/, contact_sheet.png
    eval/demo_replay/             the demos replayed as chunks on their own scenes: the ceiling (--replay-demos)
    eval/over_ros/                the headline policy over the real ROS 2 graph (tools/ros_evaluate.py), when the
                                  job runs where ROS 2 Jazzy is sourced
    stages/<stage>.json           completion markers (pipeline/stages.py)
    logs/<stage>.log              each job's output
    timings.json                  wall and CPU time of every stage of every invocation
    report/report.md + *.png      the report (pipeline/report.py), rebuilt on every run

Every heavy stage is a tool invocation run as a subprocess on one core; `cores` of them run side by side
(jobs.py). Stages already finished with the same settings are skipped; an interrupted training resumes from its
newest checkpoint; nothing half-written is ever read (stages.py, graph.py).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import shutil
from collections.abc import Callable
from pathlib import Path

from tp_policy_node.pipeline.config import EvalRun, MainJobConfig
from tp_policy_node.pipeline.graph import StageGraph
from tp_policy_node.pipeline.jobs import Job
from tp_wam_bridge.control.config import load_bridge_config


def ros_missing() -> str | None:
    """Why the evaluation over ROS cannot run from this interpreter (None: it can)."""
    if importlib.util.find_spec("rclpy") is None:
        return "rclpy is not importable here (run the job from a sourced ROS 2 Jazzy and its venv: docs/ros_bringup.md)"
    if shutil.which("ros2") is None:
        return "`ros2` is not on PATH (source ROS 2 Jazzy and ros2_ws/install/setup.bash)"
    return None


class MainJob:
    def __init__(self, config: MainJobConfig, out_dir: str | Path, echo: Callable[[str], None] = print):
        self.config = config
        self.out = Path(out_dir)
        bridge = dataclasses.replace(load_bridge_config(), executor=config.executor)
        self.graph = StageGraph(self.out, config.spec, config.cores, echo, sim=config.sim, bridge=bridge)
        g = self.graph
        g.demos("demos", config.demos, self.demos_dir)
        g.dataset("dataset", "demos", self.dataset)
        for method in config.training.methods:
            g.training(f"train_{method}", "dataset", method, config.training, self.train_dir(method))
        if config.student is not None and "temporal" in config.training.methods:
            g.student("student_temporal", "train_temporal", config.student, config.eval, self.student_dir)
        for run in config.runs:
            source = "student_temporal" if run.student else f"train_{run.method}"
            g.evaluation(f"eval_{run.name}", source, run, config.eval, self.eval_dir(run.name))
        if config.replay_episodes:
            g.replay("eval_demo_replay", "dataset", config.eval, config.replay_episodes, self.replay_dir)
        self.ros_skipped = ros_missing() if config.ros_episodes else "ros_episodes: 0"
        method, nfe = config.headline
        if self.ros_skipped is None and method in config.training.methods:
            after = tuple(name for name in g.stages if name.startswith("eval_"))
            g.over_ros("eval_ros", f"train_{method}", config.eval, nfe, config.ros_episodes, self.ros_dir, after)

    # ------------------------------------------------------------------------------------------ paths
    @property
    def store(self):
        return self.graph.store

    @property
    def skipped(self) -> list[str]:
        return self.graph.skipped

    @property
    def demos_dir(self) -> Path:
        return self.out / "demos"

    @property
    def dataset(self) -> Path:
        return self.out / "data" / "demos.hdf5"

    def train_dir(self, method: str) -> Path:
        return self.out / "train" / method

    @property
    def student_dir(self) -> Path:
        return self.out / "train" / "temporal_student"

    def eval_dir(self, run_name: str) -> Path:
        return self.out / "eval" / run_name

    @property
    def replay_dir(self) -> Path:
        return self.out / "eval" / "demo_replay"

    @property
    def ros_dir(self) -> Path:
        return self.out / "eval" / "over_ros"

    def fp_eval(self, run: EvalRun) -> str:
        return self.graph.fp(f"eval_{run.name}")

    # ------------------------------------------------------------------------------------------ running
    def plan(self) -> list[Job]:
        """The jobs still to run (finished stages are skipped); raises PipelineError for untrustworthy artifacts."""
        return self.graph.plan()

    def run(self, report: bool = True, command: str | None = None) -> Path | None:
        self.graph.run(("main_job.yaml", self.config))
        if not report:
            return None
        from tp_policy_node.pipeline.report import write_report

        return write_report(self, command)

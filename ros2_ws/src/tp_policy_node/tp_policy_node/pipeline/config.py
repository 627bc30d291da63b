"""The main job's configuration: demos, conversion, training of each method, the closed-loop evaluation plan.

`MainJobConfig()` is the full main job (tools/demo.py); `quick_config()` the CI variant (--quick). A YAML file
names only what differs (`tools/demo.py --config my.yaml`); the resolved configuration is saved as
`<out>/main_job.yaml` and each stage's part of it goes into the stage's fingerprint.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from tp_policy_node.evaluation.config import EvalConfig
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.control.config import ExecutorConfig
from tp_wam_bridge.sim.config import SimCellConfig
from tp_wam_bridge.sim.teleoperator import TeleoperatorConfig

METHODS = ("temporal", "cfm", "ddpm")
METHOD_LABELS = {"temporal": "TP", "cfm": "CFM", "ddpm": "DDPM"}
# The report's series beside the methods: the one-step student of the job's Temporal Policy (StudentConfig).
STUDENT_SERIES = "temporal_student"
SERIES_LABELS = {**METHOD_LABELS, STUDENT_SERIES: "TP 1-step student"}


@dataclass(frozen=True)
class DemosConfig:
    episodes: int = 100  # ~200 MB of bags each with both cameras raw (20 GB under <out>/demos), ~6 MB without
    style: Literal["ph", "mh"] = "ph"
    seed: int = 0  # scene seed of the first demo (then +1, ...; failed episodes are skipped)
    workers: int = 2
    # The camera topics in the bags: `auto` records them when the spec's policy looks through a camera, `record`
    # always (the bags then also train a cameras policy), `skip` never. Without them a demo writes 36x fewer
    # bytes and runs 1.3x faster with two workers on two cores (docs/benchmarks.md).
    cameras: Literal["auto", "record", "skip"] = "auto"
    # The scripted operator (sim/teleoperator.py; `style` above overrides its own), e.g. `teleop:
    # {hang_approach_offset_m: 0.03}`: on hang it arrives off the peg's axis and corrects (docs/results.md).
    teleop: TeleoperatorConfig = field(default_factory=TeleoperatorConfig)

    def validate(self) -> None:
        if self.episodes < 1:
            raise ConfigError("episodes", f"must be >= 1, got {self.episodes}")
        if self.teleop.style != TeleoperatorConfig().style:
            raise ConfigError("teleop.style", f"{self.teleop.style!r}: the demos' style is `demos.style`")
        if self.teleop.hang_approach_offset_m < 0:
            raise ConfigError("teleop.hang_approach_offset_m",
                              f"must be >= 0, got {self.teleop.hang_approach_offset_m}")
        if self.cameras not in ("auto", "record", "skip"):
            raise ConfigError("cameras", f"must be auto, record or skip, got {self.cameras!r}")

    def records_cameras(self, spec) -> bool:
        """Whether the demos of `spec` record the camera topics (skip is refused for a policy that needs them)."""
        if self.cameras == "skip" and spec.conditioning.cameras:
            raise ConfigError("cameras", f"skip, but cell spec {spec.name!r} conditions the policy on cameras "
                                         f"{list(spec.conditioning.cameras)}")
        return self.cameras == "record" or bool(spec.conditioning.cameras)


@dataclass(frozen=True)
class TrainingConfig:
    preset: str = "cpu"
    methods: tuple[str, ...] = ("temporal",)  # the baselines too with tools/demo.py --baselines
    # The cpu preset's FiLM-MLP on the privileged state: ~2000-2400 samples/s on one busy core at batch 256
    # (measured), so 3000 steps of 256 (~60 epochs of 90 training demos) take a few minutes on two cores. On
    # `place` (docs/results.md "Learning at the CPU budget"): 40 demos 3000 steps 13/20, 6000 steps 16/20;
    # 100 demos 3000 steps 18/20: the demos are worth more than the steps.
    steps: int = 3000
    batch_size: int = 256
    seed: int = 0
    time_limit_s: float | None = None  # per run: stop early with a checkpoint (the cosine schedule spans steps)
    threads: int = 2  # torch threads (and cores of the job scheduler) per training run
    set: dict[str, Any] = field(default_factory=dict)  # train.py --set KEY=VALUE for every method
    method_set: dict[str, dict[str, Any]] = field(default_factory=dict)  # per method: {temporal: {KEY: VALUE}}
    # Per method, a budget other than `steps` (e.g. `{ddpm: 12000}`: on `lift` DP needs about four times TP's steps,
    # docs/results.md); every report names each method's own steps.
    method_steps: dict[str, int] = field(default_factory=dict)

    def validate(self) -> None:
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise ConfigError("methods", f"unknown methods {bad} (choose from {list(METHODS)})")
        bad = [m for m in self.method_set if m not in METHODS]
        if bad:
            raise ConfigError("method_set", f"unknown methods {bad}")
        if self.steps < 1 or self.batch_size < 1:
            raise ConfigError("steps", "steps and batch_size must be >= 1")
        bad = [m for m in self.method_steps if m not in METHODS]
        if bad:
            raise ConfigError("method_steps", f"unknown methods {bad}")
        for m, n in self.method_steps.items():
            if not isinstance(n, int) or isinstance(n, bool) or n < 1:
                raise ConfigError(f"method_steps.{m}", f"must be an integer >= 1, got {n!r}")
        if self.threads < 1:
            raise ConfigError("threads", f"must be >= 1, got {self.threads}")

    def overrides(self, method: str) -> dict[str, Any]:
        return {**self.set, **self.method_set.get(method, {})}

    def steps_for(self, method: str) -> int:
        """The training steps of `method` (its `method_steps` entry, else `steps`)."""
        return int(self.method_steps.get(method, self.steps))


@dataclass(frozen=True)
class StudentConfig:
    """The one-step student of the job's Temporal Policy, trained on its own closed-loop states with the 10-NFE
    policy as the expert (train/on_policy.py, tools/distill_on_policy.py). Each round rolls the student out at
    1 NFE on `rollout_episodes` scenes of their own range (neither demo nor held-out scenes), labels what it saw
    with the teacher's ODE and fine-tunes `steps` steps. The rollouts use the job's `eval` settings. Measured on
    `place` over three training seeds (docs/results.md "A one-step student trained on its own states"): the plain
    policy at 1 NFE 45/90, the student 82/90 after two rounds, 76/90 after one (19/30 for the weakest seed)."""

    rounds: int = 2
    rollout_episodes: int = 20
    steps: int = 300
    set: dict[str, Any] = field(default_factory=dict)  # distill_on_policy.py --set KEY=VALUE

    def validate(self) -> None:
        for key in ("rounds", "rollout_episodes", "steps"):
            if getattr(self, key) < 1:
                raise ConfigError(key, f"must be >= 1, got {getattr(self, key)}")


@dataclass(frozen=True)
class EvalRun:
    """One closed-loop evaluation: a method's checkpoint at one NFE / sampler on `episodes` held-out scenes."""

    method: str
    nfe: int
    episodes: int
    sampler: str | None = None
    noise_scale: float | None = None
    videos: tuple[int, ...] = ()  # episode indices recorded as mp4
    outcome_videos: bool = False  # also keep a video of the first successful and the first failed episode
    contact_sheet: bool = False
    student: bool = False  # the one-step student of the method (StudentConfig; temporal only)

    def validate(self) -> None:
        if self.method not in METHODS:
            raise ConfigError("method", f"unknown method {self.method!r} (choose from {list(METHODS)})")
        if self.nfe < 1 or self.episodes < 1:
            raise ConfigError("nfe", "nfe and episodes must be >= 1")
        if self.student and self.method != "temporal":
            raise ConfigError("student", f"a one-step student is Temporal Policy's, not {self.method!r}'s")

    @property
    def series(self) -> str:
        """What the report's rows and plots group by: the method, or the student of Temporal Policy."""
        return STUDENT_SERIES if self.student else self.method

    @property
    def name(self) -> str:
        parts = [self.series, f"nfe{self.nfe}"]
        if self.sampler:
            parts.append(self.sampler)
        if self.noise_scale is not None:
            parts.append(f"s{self.noise_scale:g}")
        return "_".join(parts)


def _default_runs() -> tuple[EvalRun, ...]:
    # The cameras-only headline (issue 29): Temporal Policy at 10 NFE on 30 held-out scenes with a video of a success
    # and of a failure and a contact sheet. Other NFE, the one-step student and the baselines are one YAML away
    # (docs/results/main_job_privileged.yaml has the privileged job's sweep); on two cores each 30-scene camera
    # evaluation is ~1-3 minutes and the student ~10, which the 45-minute budget does not hold beside this training.
    return (EvalRun("temporal", 10, 30, outcome_videos=True, contact_sheet=True),)


BASELINE_METHODS = ("cfm", "ddpm")


def baseline_runs() -> tuple[EvalRun, ...]:
    """CFM and DDPM (DDIM below 100 steps) beside Temporal Policy: what `tools/demo.py --baselines` adds. Sized
    as measured 2026-12-14: DDPM-100 is the longest job (100 network evaluations per chunk)."""
    main = (EvalRun("cfm", 10, 20, videos=(0,)), EvalRun("ddpm", 100, 10, sampler="ddpm", videos=(0,)))
    sweep = tuple(EvalRun("cfm", n, 8) for n in (1, 2, 4))
    sweep += tuple(EvalRun("ddpm", n, 8, sampler="ddim") for n in (2, 4, 10))
    return main + sweep


@dataclass(frozen=True)
class MainJobConfig:
    name: str = "full"
    # The cell spec of demos, dataset, training and evaluation. The default is the cameras-only policy
    # (`cell_sim_jpeg_held`: front + wrist camera recorded as JPEG, joint history, hand, the tool pose from the
    # encoders, the hand command held), what the real cell has: this job placed 55/60 over two training seeds, 35
    # minutes alone on 2 cores (docs/results.md, sixth camera session). `cell_sim_privileged` (the simulator's true
    # scene state, no cameras) is one YAML away: docs/results/main_job_privileged.yaml; every report names the
    # observation.
    spec: str = "cell_sim_jpeg_held"
    # The simulated cell of the demos and of every evaluation (task, scene region, dynamics, cameras); a YAML names
    # only what differs, e.g. `sim: {task: lift}` or `sim: {scene: {mug_x_m: [0.65, 0.69]}}`.
    sim: SimCellConfig = field(default_factory=lambda: SimCellConfig(task="place"))
    # The bridge's chunk executor in every evaluation and the demo replay (POLICY gains, clamps, streaming
    # limits); the default is the lab's policy-execution law of the shipped bridge config, e.g. a YAML
    # `executor: {kp: [750, 1000, 400, 200, 10, 10, 2.5]}` evaluates with the teleop follower's stiffness.
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    # 250 demos (225 to train on): the camera policy needs the scenes' spread (docs/results.md, camera sessions).
    demos: DemosConfig = field(default_factory=lambda: DemosConfig(episodes=250))
    # 6000 steps of 128 with the hand snapped to the button's levels: the camera recipe that fits 45 minutes
    # (docs/results/cameras/place_cam_held_b128.yaml). A YAML's `training:` is merged onto this one key by key.
    training: TrainingConfig = field(default_factory=lambda: TrainingConfig(
        steps=6000, batch_size=128, set={"policy.inference.snap_levels": True}))
    # The evaluations run the backend the policy node runs by default (`auto`: int8 where it passes the accuracy
    # gate, else onnx fp32), so the report measures what `ros2 run tp_policy_node policy` deploys.
    eval: EvalConfig = field(default_factory=lambda: EvalConfig(latency="cpu", max_episode_s=25.0))
    runs: tuple[EvalRun, ...] = field(default_factory=_default_runs)
    # The one-step student of the job's Temporal Policy (None: none; the runs with `student: true` need it), e.g.
    # `student: {}` with `runs: [..., {method: temporal, nfe: 1, episodes: 30, student: true}]`.
    student: StudentConfig | None = None
    cores: int = 2  # jobs run side by side on this many cores (one core each)
    headline: tuple[str, int] = ("temporal", 10)  # the run the report's target refers to
    # The demos themselves replayed as chunks through the bridge on their own scenes (0: skip): the success a
    # perfect imitator would have, which the report sets beside the policies' (evaluation/demo_replay.py).
    replay_episodes: int = 10
    # The headline policy over the real ROS 2 graph (tools/ros_evaluate.py: sim_cell + bridge + the policy node on
    # sim time, held-out scenes): run when this interpreter has rclpy and `ros2` (a sourced ROS 2 Jazzy); 0: never.
    ros_episodes: int = 20
    target_success: float = 0.9  # issue 17: TP at 10 NFE >= 90 % over >= 30 held-out episodes
    target_success_1nfe: float = 0.8  # issue 17: and at 1 NFE >= 80 % (the plain policy's and the student's rows)
    # Where the report looks for the last study runs (tools/study.py writes <study>/table1.json there) to show
    # the other rungs of the ladder beside this job's; relative paths are from the working directory.
    study_results: str = "docs/results"

    def validate(self) -> None:
        if self.cores < 1:
            raise ConfigError("cores", f"must be >= 1, got {self.cores}")
        spec = load_cell_spec(self.spec)  # a ConfigError naming the unknown spec or its bad key, before any stage
        self.demos.records_cameras(spec)  # demos.cameras: skip for a policy that needs a camera is refused here
        if self.replay_episodes < 0:
            raise ConfigError("replay_episodes", f"must be >= 0, got {self.replay_episodes}")
        if self.ros_episodes < 0:
            raise ConfigError("ros_episodes", f"must be >= 0, got {self.ros_episodes}")
        missing = sorted({r.method for r in self.runs} - set(self.training.methods))
        if missing:
            raise ConfigError("runs", f"evaluations of methods {missing} that training.methods does not train")
        if any(r.student for r in self.runs) and self.student is None:
            raise ConfigError("runs", "evaluations of the one-step student (student: true) but `student` is none")
        names = [r.name for r in self.runs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigError("runs", f"duplicate evaluation runs {dup}")


def with_baselines(config: MainJobConfig) -> MainJobConfig:
    """The job with CFM and DDPM trained and evaluated beside Temporal Policy (runs already named are kept)."""
    methods = tuple(dict.fromkeys((*config.training.methods, *BASELINE_METHODS)))
    names = {r.name for r in config.runs}
    runs = config.runs + tuple(r for r in baseline_runs() if r.name not in names)
    return dataclasses.replace(config, training=dataclasses.replace(config.training, methods=methods), runs=runs)


def quick_config() -> MainJobConfig:
    """The CI variant: a handful of demos, a few training steps, short episodes. Checks that the pipeline runs
    and writes its report, not that the policies succeed."""
    return MainJobConfig(
        name="quick",
        spec="cell_sim",  # the cameras path end to end (the privileged one has its own quick test)
        sim=SimCellConfig(),
        demos=DemosConfig(episodes=3),
        replay_episodes=1,
        ros_episodes=0,  # the quick job checks the pipeline; tests/ros runs the ROS path
        training=TrainingConfig(methods=METHODS, steps=30, batch_size=16, threads=1,
                                set={"val_every": 30, "ckpt_every": 30, "log_every": 5}),
        # backend eager: the CI variant checks the pipeline, not inference speed, and skips the int8 export.
        eval=dataclasses.replace(EvalConfig(latency="cpu", backend="eager"), max_episode_s=4.0,
                                 contact_sheet_times_s=(0.0, 1.0, 2.0, 3.0)),
        runs=(
            EvalRun("temporal", 10, 2, videos=(0,), contact_sheet=True),
            EvalRun("temporal", 2, 1),
            EvalRun("cfm", 10, 1),
            EvalRun("cfm", 2, 1),
            EvalRun("ddpm", 100, 1, sampler="ddpm"),
            EvalRun("ddpm", 4, 1, sampler="ddim"),
            EvalRun("temporal", 1, 1, student=True),
        ),
        student=StudentConfig(rounds=1, rollout_episodes=1, steps=3, set={"batch_size": 16}),
    )

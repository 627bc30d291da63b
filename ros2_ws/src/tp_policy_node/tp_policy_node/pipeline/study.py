"""The study: the paper's experiments on the simulated cell, as one resumable stage graph (tools/study.py).

Experiments (each can be switched off, and every size is configurable):
- `table1`: DP (DDPM, 100 steps), CFM (10 NFE) and TP (10 NFE), on ph and mh demos, `seeds` training seeds each;
  each training run is evaluated at its last `last_checkpoints` checkpoints on `episodes` held-out scenes; per
  method: Max and Average success over those checkpoints (the paper's Table 1), then mean +- std over seeds;
  with transport cost and straightness of every evaluated chunk (the paper's Table 2);
- `nfe`: success vs NFE for TP and CFM (ODE), DDPM (DDIM below 100, DDPM at 100) on the ph seed-0 runs;
- `noise`: TP success vs the inference noise scale of the SDE sampler (g = s * gamma);
- `demos`: TP success vs the number of training demos (the first N demos of the ph dataset);
- `eps`: TP success vs the training noise scale epsilon;
- `beyond`: velocity-projected source (trained) and the Heun sampler (inference), beyond the paper.
The protocol of the paper is 3 seeds x 50 episodes per checkpoint; a reduced run says so in its output.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tp_policy_node.evaluation.config import EvalConfig
from tp_policy_node.generative import make_method
from tp_policy_node.pipeline.config import DemosConfig, EvalRun, TrainingConfig
from tp_policy_node.pipeline.graph import StageGraph
from tp_policy_node.policy.config import preset
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.sim.config import DEFAULT_TASK, SimCellConfig, check_task, with_task

PAPER_PROTOCOL = {"seeds": 3, "episodes": 50, "last_checkpoints": 3}
TABLE1_METHODS = ("ddpm", "cfm", "temporal")  # the paper's Table 1 rows, in its order


def _preset_method(config: "StudyConfig"):
    """Temporal Policy's method config in the study's preset (what a run without overrides trains)."""
    return preset(config.training.preset, "temporal").method


@dataclass(frozen=True)
class StudyConfig:
    name: str = "study"
    spec: str = "cell_sim_privileged"  # as the main job: `cell_sim` for the cameras-only policies
    task: str = DEFAULT_TASK  # the simulated cell's task of the demos and evaluations (lift, place, hang)
    styles: tuple[str, ...] = ("ph", "mh")
    demos: int = 40
    demo_seed: dict[str, int] = field(default_factory=lambda: {"ph": 0, "mh": 10_000})
    # The main job's recipe (cpu preset, batch 256), one core per training so that two run side by side.
    training: TrainingConfig = field(default_factory=lambda: TrainingConfig(
        steps=3000, batch_size=256, threads=1, set={"ckpt_every": 500, "keep_checkpoints": 3}))
    seeds: tuple[int, ...] = (0, 1, 2)
    last_checkpoints: int = 3
    episodes: int = 50
    eval: EvalConfig = field(default_factory=lambda: EvalConfig(latency="cpu", max_episode_s=25.0))
    experiments: tuple[str, ...] = ("table1", "nfe", "noise", "demos", "eps", "beyond")
    nfe_values: tuple[int, ...] = (1, 2, 4, 8, 10, 16, 32, 64, 100)
    nfe_episodes: int = 20
    noise_scales: tuple[float, ...] = (0.0, 0.25, 0.5, 1.0, 1.5, 2.0)
    demo_counts: tuple[int, ...] = (5, 10, 20, 40)
    eps_values: tuple[float, ...] = (0.01, 0.1, 0.5, 1.0)
    heun_nfe: tuple[int, ...] = (2, 4, 10)
    ablation_episodes: int = 20
    cores: int = 2

    def validate(self) -> None:
        check_task(self.task)
        unknown = sorted(set(self.experiments) - {"table1", "nfe", "noise", "demos", "eps", "beyond"})
        if unknown:
            raise ConfigError("experiments", f"unknown experiments {unknown}")
        if not self.seeds or self.last_checkpoints < 1 or self.episodes < 1:
            raise ConfigError("seeds", "need at least one seed, checkpoint and episode")
        every = int(self.training.set.get("ckpt_every", 500))
        for method in TABLE1_METHODS:
            steps = self.training.steps_for(method)
            if self.last_checkpoints > 1 and every * (self.last_checkpoints - 1) >= steps:
                raise ConfigError("last_checkpoints", f"{self.last_checkpoints} checkpoints every {every} steps do "
                                                      f"not fit in {method}'s {steps} steps")
            if self.last_checkpoints > 1 and steps % every:
                # Training saves at multiples of ckpt_every and at its last step: the ones before it must be saved.
                raise ConfigError("last_checkpoints", f"{method}'s {steps} steps are not a multiple of ckpt_every "
                                                      f"{every}: its checkpoints before the last are not saved")
        keep = int(self.training.set.get("keep_checkpoints", 2))
        if keep < self.last_checkpoints:
            raise ConfigError("training.set.keep_checkpoints", f"must be >= last_checkpoints "
                                                               f"({self.last_checkpoints}), got {keep}")

    def reduced(self) -> list[str]:
        """How this configuration falls short of the paper's protocol (empty: it is the protocol)."""
        notes = []
        if len(self.seeds) < PAPER_PROTOCOL["seeds"]:
            notes.append(f"{len(self.seeds)} training seed(s) instead of {PAPER_PROTOCOL['seeds']}")
        if self.episodes < PAPER_PROTOCOL["episodes"]:
            notes.append(f"{self.episodes} episodes per checkpoint instead of {PAPER_PROTOCOL['episodes']}")
        if self.last_checkpoints < PAPER_PROTOCOL["last_checkpoints"]:
            notes.append(f"last {self.last_checkpoints} checkpoint(s) instead of {PAPER_PROTOCOL['last_checkpoints']}")
        return notes

    def checkpoint_steps(self, method: str) -> list[int]:
        """The checkpoints of `method`'s Table 1 evaluations: its last `last_checkpoints`, oldest first."""
        every = int(self.training.set.get("ckpt_every", 500))
        steps = self.training.steps_for(method)
        return [steps - i * every for i in range(self.last_checkpoints)][::-1]


def _sampler_for(method: str, nfe: int) -> str | None:
    if method == "ddpm":
        return "ddpm" if nfe >= 100 else "ddim"
    return None


class Study:
    def __init__(self, config: StudyConfig, out_dir: str | Path, echo: Callable[[str], None] = print):
        self.config = config
        self.out = Path(out_dir)
        # The default task keeps the built-in cell (sim None), so studies from before the ladder keep their stages.
        sim = None if config.task == DEFAULT_TASK else with_task(SimCellConfig(), config.task)
        self.graph = StageGraph(self.out, config.spec, config.cores, echo, sim=sim)
        self.evals: list[dict] = []  # what each evaluation stage measures (for the results tables)
        self._build()

    def _train(self, name: str, style: str, method: str, seed: int, extra: dict | None = None) -> str:
        stage = f"train_{name}"
        if stage not in self.graph.stages:
            t = dataclasses.replace(self.config.training, seed=seed)
            self.graph.training(stage, f"dataset_{style}", method, t, self.out / "train" / name, extra)
        return stage

    def _eval(self, experiment: str, train_stage: str, run: EvalRun, checkpoint_step: int | None = None,
              **labels) -> None:
        ckpt = f"step_{checkpoint_step:07d}" if checkpoint_step is not None else None
        name = f"eval_{train_stage.removeprefix('train_')}_{run.name}" + (f"_{ckpt}" if ckpt else "")
        if name not in self.graph.stages:  # an evaluation two experiments share runs once, and counts for both
            base = dataclasses.replace(self.config.eval, episodes=run.episodes)
            self.graph.evaluation(name, train_stage, run, base, self.out / "eval" / name.removeprefix("eval_"), ckpt)
        self.evals.append({"experiment": experiment, "stage": name, "method": run.method, "nfe": run.nfe,
                           "sampler": run.sampler, "noise_scale": run.noise_scale, "checkpoint": ckpt, **labels})

    def _build(self) -> None:
        c = self.config
        g = self.graph
        styles = c.styles if "table1" in c.experiments else ("ph",)
        for style in styles:
            demos = DemosConfig(episodes=c.demos, style=style, seed=c.demo_seed.get(style, 0),
                                workers=min(2, c.cores))
            g.demos(f"demos_{style}", demos, self.out / "demos" / style)
            g.dataset(f"dataset_{style}", f"demos_{style}", self.out / "data" / f"{style}.hdf5")
        exp = set(c.experiments)
        if "table1" in exp:
            for style in styles:
                for method in TABLE1_METHODS:
                    for seed in c.seeds:
                        tr = self._train(f"{style}_{method}_s{seed}", style, method, seed)
                        nfe = make_method(method).default_nfe  # the paper's: 10 for TP and CFM, 100 for DP
                        run = EvalRun(method, nfe, c.episodes, sampler=_sampler_for(method, nfe))
                        for step in c.checkpoint_steps(method):
                            self._eval("table1", tr, run, step, style=style, seed=seed, step=step)
        s0 = c.seeds[0]
        if "nfe" in exp:
            for method in ("temporal", "cfm", "ddpm"):
                tr = self._train(f"ph_{method}_s{s0}", "ph", method, s0)
                for nfe in c.nfe_values:
                    self._eval("nfe", tr, EvalRun(method, nfe, c.nfe_episodes, sampler=_sampler_for(method, nfe)),
                               style="ph", seed=s0)
        if "noise" in exp:
            tr = self._train(f"ph_temporal_s{s0}", "ph", "temporal", s0)
            for s in c.noise_scales:
                run = EvalRun("temporal", 10, c.ablation_episodes, sampler="ode" if s == 0 else "sde",
                              noise_scale=None if s == 0 else s)
                self._eval("noise", tr, run, style="ph", seed=s0, noise_scale=s)
        if "demos" in exp:
            for n in c.demo_counts:
                extra = {} if n >= c.demos else {"data.max_demos": n}
                name = f"ph_temporal_s{s0}" if not extra else f"ph_temporal_s{s0}_demos{n}"
                tr = self._train(name, "ph", "temporal", s0, extra)
                self._eval("demos", tr, EvalRun("temporal", 10, c.ablation_episodes), style="ph", seed=s0, demos=n)
        if "eps" in exp:
            base_eps = c.training.overrides("temporal").get("policy.method.eps", _preset_method(c).eps)
            for e in c.eps_values:
                extra = {} if e == base_eps else {"policy.method.eps": e}
                name = f"ph_temporal_s{s0}" if not extra else f"ph_temporal_s{s0}_eps{e:g}"
                tr = self._train(name, "ph", "temporal", s0, extra)
                self._eval("eps", tr, EvalRun("temporal", 10, c.ablation_episodes), style="ph", seed=s0, eps=e)
        if "beyond" in exp:
            # The velocity-projected source against the run's own (the cpu preset's: time-aligned), and the
            # paper's history source, each with Euler; Heun on the run's own source.
            source = c.training.overrides("temporal").get("policy.method.source", _preset_method(c).source)
            base = self._train(f"ph_temporal_s{s0}", "ph", "temporal", s0)
            variants = [(base, f"{source} source, Euler", None), (base, f"{source} source, Heun", "heun")]
            for other in ("velocity_projected", "history"):
                if other != source:
                    tr = self._train(f"ph_temporal_s{s0}_{other}", "ph", "temporal", s0,
                                     {"policy.method.source": other})
                    variants.append((tr, f"{other.replace('_', '-')} source, Euler", None))
            for nfe in c.heun_nfe:
                for tr, label, sampler in variants:
                    self._eval("beyond", tr, EvalRun("temporal", nfe, c.ablation_episodes, sampler=sampler),
                               style="ph", seed=s0, variant=label)

    def run(self):
        return self.graph.run(("study.yaml", self.config))

"""On-policy one-step distillation of Temporal Policy (beyond the paper; DAgger with the teacher as the expert).

Why: the one-step student of train/distill.py learns the teacher's N-step ODE sample on the *demos'* windows, but
closed loop at 1 NFE the policy sees its own histories, which drift from the demos' (a grasp begun a little late,
an arm a centimetre off the demo path); there the student was never taught and the conditional mean it falls back
on commands a fraction of the hand's action (docs/results.md "One NFE"). DAgger (Ross, Gordon & Bagnell 2011, "A
Reduction of Imitation Learning and Structured Prediction to No-Regret Online Learning") fixes the distribution:
roll out the current student, ask the expert what it would do on the states the student visited, train on them,
repeat. Here the expert is the teacher itself, its 10-NFE probability-flow ODE from the student's own source
(the history is a point given the observation, so the teacher's answer at a state is one deterministic chunk).

Round r (`distill_on_policy`):
1. roll out the student at 1 NFE closed loop on `rollout_episodes` scenes of their own seed range (neither demo
   scenes nor the held-out evaluation's; the checkpoint records them, so an evaluation on them is refused),
   recording every observation the policy acted on (`ObservationRecorder`);
2. label each with the teacher's `teacher_nfe`-step ODE sample (`teacher_labels`);
3. fine-tune the student on every observation gathered so far with train/distill.py's loss (Eq. 3 at lam = 0,
   x1 = the teacher's sample: `one_step_targets`), `steps` steps of `batch_size` (`fine_tune`).
The student starts from the teacher's weights, normalizers and data record; it runs at 1 NFE (its policy.json says
so: `policy_config.inference.nfe = 1`, `distilled.kind = on_policy`).

Output folder:
    on_policy_config.yaml            the configuration (also inside every checkpoint)
    rounds.jsonl                     one record per finished round (rollout success, observations, losses, time)
    states/round_NNN.safetensors     the round's observations as model inputs, with the teacher's labels
    rollouts/round_NNN/eval.json     the round's rollouts (tools/evaluate.py's report)
    checkpoints/step_*/              the student after each round (safetensors + JSON), the newest marked latest
An interrupted run resumes (`resume=True`) after its last finished round: the states and the student are on disk,
and every random draw of a round is seeded by (seed, round), so the result equals the uninterrupted run's.
"""

from __future__ import annotations

import copy
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import safetensors.torch
import torch
import yaml

from tp_policy_node.checkpoint import (
    CheckpointError,
    mark_latest,
    read_policy_meta,
    read_tensors,
    resolve_checkpoint_dir,
    write_checkpoint,
)
from tp_policy_node.evaluation.config import HELD_OUT_SEED_BASE, EvalConfig
from tp_policy_node.evaluation.runner import checkpoint_sim_spec, evaluate, load_policy, resolve_cell
from tp_policy_node.policy.model import PolicyModel
from tp_policy_node.policy.processing import observation_batch
from tp_policy_node.train.config import deep_merge
from tp_policy_node.train.distill import one_step_targets
from tp_wam_bridge.config_io import ConfigError, atomic_write_text, from_dict, read_mapping, to_dict

CONFIG_FILE = "on_policy_config.yaml"
ROUNDS_FILE = "rounds.jsonl"

# Rollout scenes start here by default: above the held-out evaluation's range (HELD_OUT_SEED_BASE, 100000 ..) by
# far more than any evaluation runs, and far above the demo seeds (0 ..).
ROLLOUT_SEED_BASE = 2 * HELD_OUT_SEED_BASE


def _rollout_default() -> EvalConfig:
    # The main job's evaluation settings; no videos, no contact sheet, no transport metric: the rollouts are data.
    return EvalConfig(latency="cpu", max_episode_s=25.0, backend="eager", transport_every=0,
                      contact_sheet_episode=None)


@dataclass(frozen=True)
class OnPolicyConfig:
    teacher: str = ""  # a Temporal Policy checkpoint or run directory (its latest)
    teacher_nfe: int = 10
    rounds: int = 3
    rollout_episodes: int = 20  # per round
    rollout_seed: int = ROLLOUT_SEED_BASE  # round r's scenes: rollout_seed + r * rollout_episodes + i
    steps: int = 300  # fine-tuning steps per round
    batch_size: int = 256
    lr: float = 1e-4  # AdamW, constant; a new optimizer each round (the data grew)
    weight_decay: float = 0.0
    seed: int = 0
    threads: int = 1  # torch threads of the rollouts, the labels and the fine-tuning
    # The closed loop of the rollouts (latency, episode length, bridge timeout, ...); episodes, seed, nfe and
    # workers are set per round (1 NFE, one in-process worker whose observations are recorded).
    rollout: EvalConfig = field(default_factory=_rollout_default)

    def validate(self) -> None:
        if not self.teacher:
            raise ConfigError("teacher", "name the teacher checkpoint (or its run directory)")
        if self.teacher_nfe < 2:
            raise ConfigError("teacher_nfe", f"must be >= 2 (1 NFE is what the student learns), got {self.teacher_nfe}")
        for key in ("rounds", "rollout_episodes", "steps", "batch_size", "threads"):
            if getattr(self, key) < 1:
                raise ConfigError(key, f"must be >= 1, got {getattr(self, key)}")
        if not self.lr > 0 or self.weight_decay < 0:
            raise ConfigError("lr", f"lr must be > 0 and weight_decay >= 0, got {self.lr}, {self.weight_decay}")
        if self.rollout_seed < 0:
            raise ConfigError("rollout_seed", f"must be >= 0, got {self.rollout_seed}")

    def round_seeds(self, round_index: int) -> list[int]:
        first = self.rollout_seed + round_index * self.rollout_episodes
        return list(range(first, first + self.rollout_episodes))

    def rollout_config(self, round_index: int) -> EvalConfig:
        record = {**to_dict(self.rollout), "episodes": self.rollout_episodes, "seed": self.round_seeds(round_index)[0],
                  "nfe": 1, "sampler": "ode", "noise_scale": None, "workers": 1, "threads": self.threads,
                  "videos": [], "outcome_videos": False, "contact_sheet_episode": None}
        return from_dict(EvalConfig, record, source="rollout")


def load_on_policy_config(path: str | None, overrides: dict | None = None) -> OnPolicyConfig:
    """The config from YAML (only what differs from the defaults), with `overrides` (a nested dict) on top."""
    base = to_dict(OnPolicyConfig())
    user = read_mapping(path) if path else {}
    config = from_dict(OnPolicyConfig, deep_merge(deep_merge(base, user), overrides or {}), source=path or "config")
    config.validate()
    return config


class ExistingRunError(ValueError):
    """An output folder that holds another run's rounds (finished, or made with another configuration)."""


class ObservationRecorder:
    """A Policy that keeps every observation it acts on, as the model's input batch (what `teacher_labels` and
    `fine_tune` consume). Everything else is the wrapped policy's."""

    def __init__(self, policy):
        self.__dict__["_policy"] = policy
        self.__dict__["batches"] = []

    def __getattr__(self, name):
        return getattr(self._policy, name)

    def act(self, obs, *args, **kwargs):
        p = self._policy
        self.batches.append(observation_batch(obs, p.layout, p.state_norm, p.low_dim_norm, p.config.encoder))
        return p.act(obs, *args, **kwargs)


def stack_batches(batches: list[dict]) -> dict[str, torch.Tensor]:
    """Batches of one observation each -> flat tensors: x0, low_dim (if any), image.<camera> (if any)."""
    out = {"x0": torch.cat([b["x0"] for b in batches])}
    if batches[0]["low_dim"] is not None:
        out["low_dim"] = torch.cat([b["low_dim"] for b in batches])
    for cam in batches[0]["images"]:
        out[f"image.{cam}"] = torch.cat([b["images"][cam] for b in batches])
    return out


def model_batch(states: dict[str, torch.Tensor], rows=slice(None)) -> dict:
    """Flat state tensors (stack_batches, + x1) -> the model's batch dict for the given rows."""
    batch = {"x0": states["x0"][rows], "low_dim": states["low_dim"][rows] if "low_dim" in states else None,
             "images": {k[len("image."):]: v[rows] for k, v in states.items() if k.startswith("image.")}}
    if "x1" in states:
        batch["x1"] = states["x1"][rows]
    return batch


@torch.no_grad()
def teacher_labels(teacher: PolicyModel, states: dict[str, torch.Tensor], nfe: int, chunk: int = 256) -> torch.Tensor:
    """The teacher's `nfe`-step ODE sample (normalized, (N, H, D)) from each state's own source: the expert's
    answer at the states the student visited (deterministic: the ODE draws no noise, eval mode crops the centre)."""
    teacher.eval()
    n = states["x0"].shape[0]
    out = [teacher.sample(model_batch(states, slice(i, i + chunk)), nfe=nfe, sampler="ode").sample
           for i in range(0, n, chunk)]
    return torch.cat(out)


def fine_tune(model: PolicyModel, states: dict[str, torch.Tensor], steps: int, batch_size: int, lr: float,
              weight_decay: float, generator: torch.Generator) -> list[float]:
    """`steps` AdamW steps of the distillation loss (Eq. 3 at lam = 0 with x1 the teacher's label:
    train/distill.py `one_step_targets`) on batches drawn with replacement from `states`; returns the losses."""
    model.train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    n = states["x0"].shape[0]
    losses = []
    with torch.random.fork_rng(devices=[]):
        # Dropout draws from torch's global generator: seeded from `generator`, so a round repeats exactly.
        torch.manual_seed(int(torch.randint(0, 2**62, (1,), generator=generator)))
        for _ in range(steps):
            rows = torch.randint(0, n, (batch_size,), generator=generator)
            batch = model_batch(states, rows)
            noise = model.draw_training_noise(batch_size, generator)
            noise.pop("history", None)  # the histories are the policy's own already: no augmentation
            batch["x1"], noise["lam"] = one_step_targets(batch["x0"], batch["x1"])
            loss = model(batch, noise)
            if not torch.isfinite(loss):
                raise FloatingPointError(f"on-policy fine-tuning: loss {loss.item()} (non-finite)")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(float(loss.item()))
    model.eval()
    return losses


def student_meta(teacher_meta: dict, teacher_dir: Path, cfg: OnPolicyConfig, rounds: list[dict],
                 total_steps: int) -> dict:
    """policy.json of the student: the teacher's record (layout, normalizers, data split: the student saw the
    teacher's demos) with 1 NFE, raw weights and what it was distilled from, on which rollout scenes."""
    meta = copy.deepcopy(teacher_meta)
    for key in ("format", "version", "created_utc", "versions", "export"):
        meta.pop(key, None)
    meta["policy_config"]["inference"]["nfe"] = 1
    meta["weights"] = {"kind": "raw"}
    meta["step"] = total_steps
    meta["train"] = {**(teacher_meta.get("train") or {}), "seed": cfg.seed, "batch_size": cfg.batch_size,
                     "steps": total_steps}
    meta["distilled"] = {
        "kind": "on_policy",
        "teacher": str(teacher_dir),
        "teacher_nfe": cfg.teacher_nfe,
        "teacher_step": teacher_meta.get("step"),
        "teacher_created_utc": teacher_meta.get("created_utc"),  # its identity when a resumed run finds it moved
        "rounds": len(rounds),
        "observations": rounds[-1]["observations"] if rounds else 0,
        # Scenes the student was trained on: evaluation/seeds.py refuses to evaluate it there.
        "rollout_seeds": [s for r in range(len(rounds)) for s in cfg.round_seeds(r)],
    }
    return meta


@dataclass
class OnPolicyResult:
    checkpoint: Path
    rounds: list[dict]
    wall_s: float


def read_rounds(out: str | Path) -> list[dict]:
    """The finished rounds' records of a run folder (rounds.jsonl; [] when none finished)."""
    path = Path(out) / ROUNDS_FILE
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _append_round(out: Path, record: dict) -> None:
    path = out / ROUNDS_FILE
    atomic_write_text(path, (path.read_text() if path.is_file() else "") + json.dumps(record) + "\n")


def _save_states(path: Path, states: dict[str, torch.Tensor]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    safetensors.torch.save_file({k: v.contiguous() for k, v in states.items()}, str(tmp))
    tmp.replace(path)


def distill_on_policy(cfg: OnPolicyConfig, out_dir: str | Path, spec=None, sim_config=None, bridge_config=None,
                      resume: bool = False, echo: Callable[[str], None] = print) -> OnPolicyResult:
    """Run the rounds of on-policy distillation into `out_dir` (module doc); returns the student. `spec`,
    `sim_config`, `bridge_config`: the cell of the rollouts (None: as tools/evaluate.py chooses). resume: go on
    after the last finished round (from round 0 when none finished); without it a folder with finished rounds is
    refused."""
    cfg.validate()
    out = Path(out_dir)
    start = time.perf_counter()
    teacher_dir = resolve_checkpoint_dir(cfg.teacher)
    teacher_meta = read_policy_meta(teacher_dir)
    method = teacher_meta["method"]
    if method.get("name") != "temporal" or method.get("jumps"):
        raise CheckpointError(f"{teacher_dir}: on-policy distillation needs a Temporal Policy teacher trained on "
                              f"the plain drift (method {method.get('name')!r}, shortcut jumps {method.get('jumps')})")
    spec, sim_config, bridge_config = resolve_cell(spec if spec is not None else checkpoint_sim_spec(teacher_meta),
                                                   sim_config, bridge_config)
    done = read_rounds(out)
    if done and not resume:
        raise ExistingRunError(f"{out} already holds {len(done)} finished rounds: continue it with resume "
                               "(--resume) or choose another output directory")
    if not resume:
        for part in ("states", "rollouts", "checkpoints"):  # no finished round: a half-written first one
            shutil.rmtree(out / part, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    config_text = yaml.safe_dump(to_dict(cfg), sort_keys=False)
    if done and (out / CONFIG_FILE).is_file():
        # More (or fewer) rounds go on from the same rounds; anything else would not. The teacher is compared by
        # identity below, not by path (a moved run folder resumes).
        keep = lambda d: {k: v for k, v in d.items() if k not in ("rounds", "teacher")}  # noqa: E731
        before = keep(yaml.safe_load((out / CONFIG_FILE).read_text()) or {})
        now = keep(yaml.safe_load(config_text))
        if before != now:
            diff = sorted(k for k in set(before) | set(now) if before.get(k) != now.get(k))
            raise ExistingRunError(f"{out}: its rounds were made with another configuration (differs in {diff}; "
                                   f"{out / CONFIG_FILE}); use a new output directory")
    atomic_write_text(out / CONFIG_FILE, config_text)

    teacher = load_policy(teacher_dir, spec, cfg.threads, "eager")
    # A resumed run's student is the checkpoint of its last finished round (one written after it is not).
    checkpoint = out / "checkpoints" / f"step_{len(done) * cfg.steps:07d}" if done else teacher_dir
    if done and not (checkpoint / "policy.json").is_file():
        raise CheckpointError(f"{out}: round {len(done) - 1} finished but its student {checkpoint} is missing")
    student = load_policy(checkpoint, spec, cfg.threads, "eager")
    if done and student.meta["distilled"].get("teacher_created_utc") != teacher_meta.get("created_utc"):
        raise ExistingRunError(f"{out}: its rounds were distilled from another teacher than {teacher_dir} (created "
                               f"{student.meta['distilled'].get('teacher_created_utc')}, this one "
                               f"{teacher_meta.get('created_utc')}); use a new output directory")
    parts = [read_tensors(out / "states" / f"round_{r:03d}.safetensors") for r in range(len(done))]
    rounds = list(done)
    if done:
        echo(f"resuming after round {len(done) - 1} ({rounds[-1]['observations']} observations)")
    for r in range(len(done), cfg.rounds):
        t0 = time.perf_counter()
        recorder = ObservationRecorder(student)
        rollout = evaluate(student.checkpoint_dir, cfg.rollout_config(r), spec, sim_config, bridge_config,
                           out / "rollouts" / f"round_{r:03d}", policy=recorder)
        if not recorder.batches:
            raise RuntimeError(f"round {r}: the rollouts recorded no observation")
        states = stack_batches(recorder.batches)
        t_label = time.perf_counter()
        states["x1"] = teacher_labels(teacher.model, states, cfg.teacher_nfe)
        _save_states(out / "states" / f"round_{r:03d}.safetensors", states)
        parts.append(states)
        data = {k: torch.cat([p[k] for p in parts]) for k in states}
        t_train = time.perf_counter()
        generator = torch.Generator().manual_seed(int(np.random.SeedSequence([cfg.seed, r]).generate_state(1)[0]))
        model = student.model
        losses = fine_tune(model, data, cfg.steps, cfg.batch_size, cfg.lr, cfg.weight_decay, generator)
        s = rollout["summary"]
        seeds = cfg.round_seeds(r)
        record = {"round": r, "rollout_seeds": [seeds[0], seeds[-1]],
                  "rollout_successes": s["successes"], "rollout_episodes": s["episodes"],
                  "rollout_phases": s["phase_reached_rate"], "new_observations": int(states["x0"].shape[0]),
                  "observations": int(data["x0"].shape[0]), "loss_first": losses[0],
                  "loss_last": float(np.mean(losses[-20:])), "rollout_s": t_label - t0,
                  "label_s": t_train - t_label, "train_s": time.perf_counter() - t_train}
        rounds.append(record)
        total_steps = (r + 1) * cfg.steps
        checkpoint = write_checkpoint(out / "checkpoints" / f"step_{total_steps:07d}",
                                      student_meta(teacher_meta, teacher_dir, cfg, rounds, total_steps),
                                      model.state_dict(), train_config_yaml=config_text)
        mark_latest(out / "checkpoints", checkpoint)
        _append_round(out, record)
        echo(f"round {r}: rollouts {s['successes']}/{s['episodes']} at 1 NFE, {record['new_observations']} new "
             f"observations ({record['observations']} in all), loss {record['loss_first']:.4f} -> "
             f"{record['loss_last']:.4f}, {time.perf_counter() - t0:.0f} s")
        # The next round rolls out the student as saved (the Policy's caches hold the old weights' terms).
        student = load_policy(checkpoint, spec, cfg.threads, "eager")
    return OnPolicyResult(checkpoint=Path(checkpoint), rounds=rounds, wall_s=time.perf_counter() - start)

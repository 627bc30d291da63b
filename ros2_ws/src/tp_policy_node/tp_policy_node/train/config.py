"""Training configuration: one frozen dataclass tree, loaded from YAML on top of a preset, saved beside the run.

A YAML file names only what differs from its preset:
```yaml
preset: cpu                 # cpu | paper | dp: network sizes and training defaults
data: {path: runs/data/sim_demos.hdf5}
policy: {method: {name: temporal, eps: 1.0}}
steps: 1500
```
For a genuine Robomimic file add `data.robomimic: {state_keys: [...], low_dim_keys: [...], camera_keys: [...]}`.
A state key `actions[a:b]` takes columns a..b-1 of the demos' `actions` (e.g. the commanded gripper).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from tp_policy_node.data.layout import RobomimicKeys
from tp_policy_node.data.normalizer import NormalizerConfig
from tp_policy_node.policy.config import PRESETS, PolicyConfig, preset
from tp_wam_bridge.config_io import ConfigError, from_dict, parse_yaml, read_mapping, to_dict


@dataclass(frozen=True)
class StillConfig:
    """Down-weighting of still windows: the operator's pauses and dwells make "still history -> still future"
    the most common pattern of teleop demos, and a policy that learns it copies its own still history closed
    loop. A training window is still when its whole future stays within `threshold` (normalized state units, every
    dimension, so a hand command in the future keeps the window) of the newest state; `keep_fraction` of
    those are kept (a seeded subset), the rest are not sampled. threshold 0 = off."""

    threshold: float = 0.0
    keep_fraction: float = 1.0

    def validate(self) -> None:
        if self.threshold < 0:
            raise ConfigError("threshold", f"must be >= 0, got {self.threshold}")
        if not 0 <= self.keep_fraction <= 1:
            raise ConfigError("keep_fraction", f"must be in [0, 1], got {self.keep_fraction}")


@dataclass(frozen=True)
class HistoryNoiseConfig:
    """Augmentation of the training windows' state history (x0; training only, in normalized state units): the
    policy's own history closed loop is not the demo's, and a model that saw only demo histories has never seen
    where to go from a state off the demo's path. `offset`: the std of one displacement per window and dimension
    added to every history row (the arm displaced from where the demo was; the target future stays the demo's,
    so the model learns to return to it); `jitter`: the std of independent noise per row and dimension (what the
    last-step velocity of a noisy history looks like). 0 = off."""

    offset: float = 0.0
    jitter: float = 0.0

    def validate(self) -> None:
        for key in ("offset", "jitter"):
            if not getattr(self, key) >= 0:
                raise ConfigError(key, f"must be >= 0, got {getattr(self, key)}")

    @property
    def enabled(self) -> bool:
        return self.offset > 0 or self.jitter > 0


@dataclass(frozen=True)
class DataConfig:
    path: str = ""  # the dataset HDF5 file
    robomimic: RobomimicKeys | None = None  # for a genuine Robomimic file: which obs keys are what
    valid_fraction: float = 0.1  # whole demos held out for validation / offline evaluation
    split_seed: int = 0
    use_file_splits: bool = True  # honour the file's /mask/train and /mask/valid when both exist
    max_demos: int | None = None  # use only the first N demos (data-efficiency studies)
    normalizer: NormalizerConfig = field(default_factory=NormalizerConfig)
    still: StillConfig = field(default_factory=StillConfig)  # training windows only; validation keeps all
    history_noise: HistoryNoiseConfig = field(default_factory=HistoryNoiseConfig)  # training windows only

    def validate(self) -> None:
        if not 0 <= self.valid_fraction < 1:
            raise ConfigError("valid_fraction", f"must be in [0, 1), got {self.valid_fraction}")


@dataclass(frozen=True)
class OptimConfig:
    lr: float = 1e-4
    betas: tuple[float, float] = (0.95, 0.999)
    eps: float = 1e-8
    weight_decay: float = 1e-6
    warmup_steps: int = 500
    grad_clip: float | None = 1.0  # max global gradient norm; None = no clipping

    def validate(self) -> None:
        if not self.lr > 0:
            raise ConfigError("lr", f"must be > 0, got {self.lr}")
        if self.warmup_steps < 0:
            raise ConfigError("warmup_steps", f"must be >= 0, got {self.warmup_steps}")


@dataclass(frozen=True)
class EMAConfig:
    enabled: bool = True
    power: float = 0.75
    inv_gamma: float = 1.0
    min_decay: float = 0.0
    max_decay: float = 0.9999
    update_after_step: int = 0


@dataclass(frozen=True)
class DistillConfig:
    """One-step distillation (train/distill.py): the run trains a student of `teacher` (a Temporal Policy
    checkpoint or run directory) whose single Euler step reproduces the teacher's `teacher_nfe`-step ODE sample."""

    teacher: str = ""
    teacher_nfe: int = 10

    def validate(self) -> None:
        if not self.teacher:
            raise ConfigError("teacher", "name the teacher checkpoint (or its run directory)")
        if self.teacher_nfe < 2:
            raise ConfigError("teacher_nfe", f"must be >= 2 (1 NFE is what the student learns), got {self.teacher_nfe}")


@dataclass(frozen=True)
class TrainConfig:
    data: DataConfig = field(default_factory=DataConfig)
    preset: str = "cpu"
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    ema: EMAConfig = field(default_factory=EMAConfig)
    batch_size: int = 64  # global batch (split across DDP processes)
    steps: int = 2000
    time_limit_s: float | None = None  # stop early (with a checkpoint) when training takes longer
    seed: int = 0
    log_every: int = 10
    val_every: int = 250
    val_batches: int = 4
    ckpt_every: int = 500
    keep_checkpoints: int = 2  # older step_* checkpoints are deleted
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    threads: int | None = None  # torch intra-op threads (None: torch's default)
    dtype: Literal["float32", "float64"] = "float32"  # float64: for numerical checks (e.g. DDP equivalence)
    progress: bool = True
    distill: DistillConfig | None = None  # set: train a one-step student of a teacher checkpoint (train/distill.py)

    def validate(self) -> None:
        if self.preset not in PRESETS:
            raise ConfigError("preset", f"unknown preset {self.preset!r} (choose from {', '.join(PRESETS)})")
        for key in ("batch_size", "steps", "log_every", "val_every", "ckpt_every", "val_batches"):
            if getattr(self, key) < 1:
                raise ConfigError(key, f"must be >= 1, got {getattr(self, key)}")


# Training defaults per preset (the networks come from policy.config.preset).
PRESET_TRAINING = {
    # History augmentation (data.history_noise) on `place`, the main job's data and 3000 x 256: offset 0 / 0.025 /
    # 0.05 / 0.1 placed 24 / 27 / 25 / 22 of 30 at 10 NFE; every augmented run grasped in 30 of 30 (docs/results.md).
    "cpu": {"batch_size": 64, "steps": 1500, "optim": {"lr": 1e-3, "warmup_steps": 100}, "val_every": 250,
            "ckpt_every": 500, "data": {"history_noise": {"offset": 0.025, "jitter": 0.005}}},
    "paper": {"batch_size": 128, "steps": 100_000, "optim": {"lr": 1e-4, "warmup_steps": 500}, "val_every": 2000,
              "ckpt_every": 5000},
    "dp": {"batch_size": 128, "steps": 100_000, "optim": {"lr": 1e-4, "warmup_steps": 500}, "val_every": 2000,
           "ckpt_every": 5000},
}


def deep_merge(base: dict, update: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def preset_dict(preset_name: str, method: str = "temporal") -> dict:
    if preset_name not in PRESETS:
        raise ConfigError("preset", f"unknown preset {preset_name!r} (choose from {', '.join(PRESETS)})")
    base = to_dict(TrainConfig(preset=preset_name, policy=preset(preset_name, method)))
    return deep_merge(base, PRESET_TRAINING[preset_name])


def build_train_config(user: dict | None = None, source: str | None = None) -> TrainConfig:
    """The preset named in `user` (default cpu) with `user`'s values on top, validated."""
    user = user or {}
    preset_name = user.get("preset", "cpu")
    method = ((user.get("policy") or {}).get("method") or {}).get("name", "temporal")
    if not isinstance(preset_name, str) or not isinstance(method, str):
        raise ConfigError("preset", "preset and policy.method.name must be strings", source)
    try:
        merged = deep_merge(preset_dict(preset_name, method), user)
    except ConfigError as exc:
        raise ConfigError(exc.key, exc.message, source) from None
    return from_dict(TrainConfig, merged, source=source)


def load_train_config(path: str | Path | None = None, overrides: dict | None = None) -> TrainConfig:
    user = read_mapping(path) if path else {}
    return build_train_config(deep_merge(user, overrides or {}), source=str(path) if path else None)


def set_items(data: dict, items: list[str]) -> dict:
    """data with each command line `--set KEY=VALUE` applied at its dotted key (the value parsed as YAML)."""
    for item in items:
        if "=" not in item:
            raise ConfigError(item, "--set expects KEY=VALUE")
        key, text = item.split("=", 1)
        set_dotted(data, key.strip(), parse_yaml(text))
    return data


def set_dotted(data: dict, dotted: str, value) -> dict:
    """data with data[a][b][c] = value for dotted = 'a.b.c' (for --set overrides)."""
    node = data
    keys = dotted.split(".")
    for key in keys[:-1]:
        node = node.setdefault(key, {})
        if not isinstance(node, dict):
            raise ConfigError(dotted, f"{key!r} is not a mapping")
    node[keys[-1]] = value
    return data

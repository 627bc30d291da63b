"""The training loop (nanoGPT-style: one plain loop, no framework).

Every source of randomness of a step is a function of (seed, step): which samples form the global batch (epoch
permutations seeded by (seed, epoch)), the method's noise, the random crops. Hence (1) a resumed run repeats
the uninterrupted run's loss curve exactly, and (2) DDP ranks build the same global batch and each takes its
slice, so their averaged gradients equal one process on the combined batch.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import yaml
from torch.nn.parallel import DistributedDataParallel

from tp_policy_node.checkpoint import (
    TRAIN_STATE_FILE,
    TRAIN_STATE_JSON,
    CheckpointError,
    load_state_strict,
    mark_latest,
    optimizer_from_records,
    optimizer_to_records,
    read_policy_meta,
    read_tensors,
    resolve_checkpoint_dir,
    write_checkpoint,
)
from tp_policy_node.data.dataset_file import DatasetError, DatasetFile
from tp_policy_node.data.layout import DataLayout
from tp_policy_node.data.normalizer import Normalizer
from tp_policy_node.data.sequence_dataset import WindowDataset
from tp_policy_node.data.task import dataset_task
from tp_policy_node.data.windows import demo_low_dim, demo_state
from tp_policy_node.policy.config import PolicyConfig
from tp_policy_node.policy.model import PolicyModel
from tp_policy_node.policy.processing import encoder_image_size
from tp_policy_node.train.config import TrainConfig
from tp_policy_node.train.distill import TeacherTargets, one_step_targets
from tp_policy_node.train.distributed import DistContext, all_reduce_mean, barrier, init_distributed
from tp_policy_node.train.ema import EMA
from tp_policy_node.train.logs import TrainLog
from tp_policy_node.train.schedule import cosine_with_warmup
from tp_wam_bridge.config_io import ConfigError, save_yaml, to_dict


def step_seed(seed: int, step: int, stream: int = 0) -> int:
    """A 63-bit seed for the randomness of one step (independent streams per purpose)."""
    return int(np.random.SeedSequence([seed, step, stream]).generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def history_perturbation(shape: tuple[int, int, int], offset: float, jitter: float,
                         generator: torch.Generator) -> torch.Tensor:
    """(B, H, D) noise for the state histories of a batch (data.history_noise): one offset per window and
    dimension on every row, plus independent jitter per row."""
    b, _, d = shape
    out = offset * torch.randn((b, 1, d), generator=generator) if offset > 0 else torch.zeros((b, 1, d))
    out = out.expand(shape).clone()
    if jitter > 0:
        out += jitter * torch.randn(shape, generator=generator)
    return out


def global_batch_positions(step: int, batch: int, num_samples: int, seed: int) -> np.ndarray:
    """Sample positions of the global batch of `step`: a stream of per-epoch permutations, cut into batches."""
    start = step * batch
    out = []
    pos = start
    while len(out) < batch:
        epoch, offset = divmod(pos, num_samples)
        perm = np.random.default_rng([seed, epoch, 1]).permutation(num_samples)
        take = min(batch - len(out), num_samples - offset)
        out.extend(perm[offset : offset + take].tolist())
        pos += take
    return np.asarray(out, dtype=np.int64)


def split_demos(names: list[str], dataset: DatasetFile, cfg) -> tuple[list[str], list[str]]:
    """Train / validation demo names: the file's masks if present (and allowed), else a seeded fraction."""
    if cfg.use_file_splits:
        try:
            train, valid = dataset.split("train"), dataset.split("valid")
        except DatasetError:
            pass  # the file has no such masks: split by fraction
        else:
            keep = set(names)
            return [n for n in train if n in keep], [n for n in valid if n in keep]
    n_valid = int(round(cfg.valid_fraction * len(names)))
    if cfg.valid_fraction > 0 and len(names) >= 2:
        n_valid = max(1, n_valid)
    n_valid = min(n_valid, len(names) - 1)
    order = np.random.default_rng(cfg.split_seed).permutation(len(names))
    valid = sorted((names[i] for i in order[:n_valid]), key=names.index)
    train = [n for n in names if n not in set(valid)]
    return train, valid


def dataset_layout(dataset: DatasetFile, cfg) -> tuple[DataLayout, object]:
    """(layout, cell spec or None) of a dataset file under a data config."""
    if cfg.robomimic is not None:
        return DataLayout.from_robomimic(cfg.robomimic, dataset), None
    if dataset.spec is None:
        raise ConfigError(
            "data.robomimic",
            f"{dataset.path} carries no cell spec (a Robomimic file?): name its state_keys, low_dim_keys and "
            "camera_keys under data.robomimic",
        )
    return DataLayout.from_spec(dataset.spec), dataset.spec


def needed_keys(layout: DataLayout) -> list[str]:
    return list(layout.state_keys) + list(layout.low_dim_keys) + [c.obs_key for c in layout.cameras]


@dataclass
class TrainResult:
    checkpoint: Path
    steps: int
    final_loss: float | None
    val_loss: float | None
    samples_per_s: float  # training throughput (optimizer steps only)
    wall_s: float


class Trainer:
    def __init__(self, config: TrainConfig, run_dir: str | Path, resume: bool = False, ctx: DistContext | None = None,
                 start_if_no_checkpoint: bool = False):
        """resume: continue from the newest checkpoint in run_dir; a run without one is refused (CheckpointError)
        unless start_if_no_checkpoint (train.py --resume-or-start), which starts at step 0 (`started_fresh`)."""
        self.config = config
        self.run_dir = Path(run_dir)
        self.ckpt_root = self.run_dir / "checkpoints"
        self.ctx = ctx or init_distributed(config.device)
        if config.threads:
            torch.set_num_threads(config.threads)
        self.resume_from = None
        self.started_fresh = False  # asked to resume, found no checkpoint, started at step 0
        if resume:
            if any(self.ckpt_root.glob("step_*")):
                self.resume_from = resolve_checkpoint_dir(self.run_dir)  # a damaged checkpoint is an error
            elif start_if_no_checkpoint:
                self.started_fresh = True
            else:
                raise CheckpointError(
                    f"{self.run_dir}: nothing to resume: no checkpoint under {self.ckpt_root} "
                    "(use --resume-or-start to start a new run there when none exists)"
                )
        elif any(self.ckpt_root.glob("step_*")):
            raise ValueError(
                f"{self.run_dir} already holds checkpoints: continue it with resume (--resume) or choose another "
                "output directory"
            )
        self._setup()

    # ------------------------------------------------------------------ setup
    def _setup(self) -> None:
        cfg = self.config
        torch.manual_seed(cfg.seed)
        resume_meta = read_policy_meta(self.resume_from) if self.resume_from else None
        self.teacher_dir, teacher_meta = None, None
        if cfg.distill is not None:
            self.teacher_dir = resolve_checkpoint_dir(cfg.distill.teacher)
            teacher_meta = read_policy_meta(self.teacher_dir)
        # A resumed run, and a student, keep the normalizers and the demo split they were made with.
        inherited = resume_meta or teacher_meta
        with DatasetFile(cfg.data.path) as ds:
            self.layout, self.spec = dataset_layout(ds, cfg.data)
            names = ds.demo_names[: cfg.data.max_demos] if cfg.data.max_demos else list(ds.demo_names)
            if inherited is not None:
                origin = self.resume_from if resume_meta is not None else self.teacher_dir
                problems = DataLayout.from_dict(inherited["layout"]).mismatch(self.layout)
                if problems:
                    what = "resume" if resume_meta is not None else "distill this teacher"
                    raise CheckpointError(f"{origin}: cannot {what} on this data: " + "; ".join(problems))
                train_names = inherited["dataset"]["train_demos"]
                valid_names = inherited["dataset"]["valid_demos"]
            else:
                train_names, valid_names = split_demos(names, ds, cfg.data)
            if not train_names:
                raise ValueError(f"{cfg.data.path}: no training demos")
            # One task per checkpoint: demos of different tasks are refused, naming two (TaskMismatchError).
            self.task = dataset_task(ds, list(train_names) + list(valid_names)) if ds.is_tp_format else None
            keys = needed_keys(self.layout)
            train_demos = [ds.load_demo(n, keys) for n in train_names]
            valid_demos = [ds.load_demo(n, keys) for n in valid_names]
        self.train_names, self.valid_names = list(train_names), list(valid_names)
        if inherited is not None:
            self.state_norm = Normalizer.from_dict(inherited["normalizers"]["state"])
            self.low_norm = Normalizer.from_dict(inherited["normalizers"]["low_dim"])
        else:
            self.state_norm = Normalizer.fit(
                np.concatenate([demo_state(d, self.layout) for d in train_demos]), cfg.data.normalizer,
                self.layout.state_names,
            )
            self.low_norm = Normalizer.fit(
                np.concatenate([demo_low_dim(d, self.layout) for d in train_demos]), cfg.data.normalizer,
                self.layout.low_dim_names,
            )
        sizes = encoder_image_size(self.layout, cfg.policy.encoder)
        self.train_set = WindowDataset(train_demos, self.layout, self.state_norm, self.low_norm, sizes)
        self.still_dropped = self._drop_still_windows(self.train_set)
        self.valid_set = (
            WindowDataset(valid_demos, self.layout, self.state_norm, self.low_norm, sizes) if valid_demos else None
        )
        self.dtype = torch.float64 if cfg.dtype == "float64" else torch.float32
        self.model = PolicyModel(cfg.policy, self.layout).to(self.ctx.device, self.dtype)
        self.param_counts = self.model.parameter_counts()
        self.teacher_targets: dict[str, TeacherTargets] = {}
        if teacher_meta is not None:
            self._setup_student(teacher_meta)
        o = cfg.optim
        # The fused implementation: one kernel for all parameters (measured 3x faster than the default on CPU).
        self.optimizer = torch.optim.AdamW(
            self.model.parameters(), lr=o.lr, betas=o.betas, eps=o.eps, weight_decay=o.weight_decay, fused=True
        )
        e = cfg.ema
        self.ema = (
            EMA(self.model, e.power, e.inv_gamma, e.min_decay, e.max_decay, e.update_after_step) if e.enabled else None
        )
        self.start_step = 0
        if self.resume_from is not None:
            self._load_resume(resume_meta)
        self.ddp = (
            DistributedDataParallel(self.model, device_ids=[self.ctx.device.index] if self.ctx.device.type == "cuda"
                                    else None)
            if self.ctx.enabled else None
        )

    def _setup_student(self, teacher_meta: dict) -> None:
        """Distillation: the student starts from the teacher's weights (same network: anything else but the
        inference settings is refused, naming both), and each window's target is the teacher's ODE sample."""
        cfg, path = self.config, self.teacher_dir
        teacher_cfg = PolicyConfig.from_dict(teacher_meta["policy_config"], source=f"{path}/policy.json")
        mine, theirs = cfg.policy.to_dict(), teacher_cfg.to_dict()
        mine.pop("inference"), theirs.pop("inference")
        if mine != theirs:
            diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
            raise CheckpointError(
                f"{path}: the student's policy config differs from the teacher's in {diff} "
                f"(student {[mine.get(k) for k in diff]} != teacher {[theirs.get(k) for k in diff]})"
            )
        teacher = PolicyModel(teacher_cfg, self.layout).to(self.ctx.device, self.dtype)
        load_state_strict(teacher, read_tensors(path / teacher_meta["weights"]["file"]), str(path))
        nfe = cfg.distill.teacher_nfe
        self.teacher_targets["train"] = TeacherTargets(teacher, self.train_set, nfe, self._to_model)
        if self.valid_set is not None:
            self.teacher_targets["valid"] = TeacherTargets(teacher, self.valid_set, nfe, self._to_model)
        if self.resume_from is None:
            self.model.load_state_dict(teacher.state_dict())
        self.teacher_record = {"teacher": str(path), "teacher_nfe": nfe, "teacher_step": teacher_meta.get("step")}

    def _distilled(self, split: str, positions: np.ndarray, batch: dict, noise: dict) -> None:
        """In a distillation run: the batch's x1 becomes the teacher's sample and every lam 0 (one_step_targets)."""
        targets = self.teacher_targets.get(split)
        if targets is None:
            return
        batch["x1"], noise["lam"] = one_step_targets(batch["x0"], targets(positions).to(batch["x0"]))

    def _drop_still_windows(self, dataset: WindowDataset) -> int:
        """Apply data.still to the training windows; returns how many were dropped."""
        still_cfg = self.config.data.still
        if still_cfg.threshold <= 0 or still_cfg.keep_fraction >= 1:
            return 0
        still = dataset.still_windows(still_cfg.threshold)
        draw = np.random.default_rng([self.config.data.split_seed, 17]).random(len(dataset))
        keep = ~still | (draw < still_cfg.keep_fraction)
        dataset.keep_only(keep)
        return int((~keep).sum())

    def _load_resume(self, meta: dict) -> None:
        path = self.resume_from
        tensors = read_tensors(path / TRAIN_STATE_FILE)
        record = json.loads((path / TRAIN_STATE_JSON).read_text())
        model_sd = {k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")}
        load_state_strict(self.model, model_sd, str(path / TRAIN_STATE_FILE))
        optimizer_from_records(self.optimizer, tensors, record["optimizer"])
        if self.ema is not None:
            if meta["weights"].get("kind") != "ema":
                raise CheckpointError(f"{path}: holds no EMA weights but this run uses EMA")
            load_state_strict(self.ema.model, read_tensors(path / meta["weights"]["file"]), str(path))
        self.start_step = int(record["step"])

    # ------------------------------------------------------------------ one step
    def _global_noise(self, step: int) -> tuple[np.ndarray, dict]:
        cfg = self.config
        positions = global_batch_positions(step, cfg.batch_size, len(self.train_set), cfg.seed)
        gen = torch.Generator().manual_seed(step_seed(cfg.seed, step))
        noise = self.model.draw_training_noise(cfg.batch_size, gen)
        hn = cfg.data.history_noise
        if hn.enabled:  # its own stream: switching it on leaves every other draw of the step as it was
            gen = torch.Generator().manual_seed(step_seed(cfg.seed, step, stream=3))
            shape = (cfg.batch_size, self.model.horizon, self.model.state_dim)
            noise["history"] = history_perturbation(shape, hn.offset, hn.jitter, gen)
        return positions, noise

    def _to_model(self, tree):
        """Move a batch / noise dict to the model's device, floating tensors to its dtype."""
        if isinstance(tree, dict):
            return {k: self._to_model(v) for k, v in tree.items()}
        if isinstance(tree, torch.Tensor):
            dtype = self.dtype if tree.is_floating_point() else None
            return tree.to(self.ctx.device, dtype=dtype)
        return tree

    def train_step(self, step: int) -> dict:
        """Optimizer step number `step` (0-based): returns its log record (loss is this rank's shard mean)."""
        cfg = self.config
        positions, noise = self._global_noise(step)
        shard = self.ctx.shard(cfg.batch_size)
        batch = self._to_model(self.train_set.batch(positions[shard]))
        noise = self._to_model({k: (v[shard] if v is not None else None) for k, v in noise.items()})
        if "history" in noise:
            batch["x0"] = batch["x0"] + noise.pop("history")
        self._distilled("train", positions[shard], batch, noise)
        lr = cfg.optim.lr * cosine_with_warmup(step, cfg.steps, cfg.optim.warmup_steps)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.model.train()
        loss = (self.ddp or self.model)(batch, noise)
        if not torch.isfinite(loss):
            raise FloatingPointError(
                f"step {step}: training loss is {loss.item()} (non-finite); check the data and the learning rate"
            )
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.optim.grad_clip:
            grad_norm = float(torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.optim.grad_clip))
        else:
            grad_norm = float(torch.nn.utils.clip_grad_norm_(self.model.parameters(), float("inf")))
        self.optimizer.step()
        decay = self.ema.update(self.model, step + 1) if self.ema is not None else None
        return {"step": step + 1, "loss": float(loss.item()), "lr": lr, "grad_norm": grad_norm, "ema_decay": decay}

    @torch.no_grad()
    def validation_loss(self) -> float | None:
        """Mean loss of the EMA (or raw) model on fixed validation windows with fixed noise."""
        if self.valid_set is None:
            return None
        cfg = self.config
        model = self.ema.model if self.ema is not None else self.model
        model.eval()
        n = len(self.valid_set)
        order = np.random.default_rng([cfg.seed, 99]).permutation(n)
        losses = []
        for i in range(cfg.val_batches):
            pos = order[(np.arange(cfg.batch_size) + i * cfg.batch_size) % n]
            gen = torch.Generator().manual_seed(step_seed(cfg.seed, i, stream=7))
            noise = model.draw_training_noise(len(pos), gen)
            noise["crop"] = None  # centre crop, as at inference
            batch, noise = self._to_model(self.valid_set.batch(pos)), self._to_model(noise)
            self._distilled("valid", pos, batch, noise)
            losses.append(float(model(batch, noise)))
        return float(np.mean(losses))

    # ------------------------------------------------------------------ checkpoints
    def policy_meta(self, step: int) -> dict:
        cfg = self.config
        policy_config = cfg.policy.to_dict()
        if self.teacher_targets and policy_config["inference"]["nfe"] is None:
            policy_config["inference"]["nfe"] = 1  # a student is made to run at one NFE
        return {
            "method": self.model.method.to_dict(),
            "policy_config": policy_config,
            "layout": self.layout.to_dict(),
            "cell_spec": self.spec.to_dict() if self.spec is not None else None,
            "task": self.task,  # the simulated cell's task of the demos (None: unknown, e.g. real recordings)
            "normalizers": {"state": self.state_norm.to_dict(), "low_dim": self.low_norm.to_dict()},
            "weights": {"kind": "ema" if self.ema is not None else "raw"},
            "parameter_counts": self.param_counts,
            "step": step,
            "dataset": {
                "path": str(cfg.data.path),
                "train_demos": self.train_names,
                "valid_demos": self.valid_names,
                "train_windows": len(self.train_set),
                "still_windows_dropped": self.still_dropped,
            },
            "train": {"preset": cfg.preset, "seed": cfg.seed, "batch_size": cfg.batch_size, "steps": cfg.steps},
            **({"distilled": self.teacher_record} if self.teacher_targets else {}),
        }

    def save_checkpoint(self, step: int) -> Path:
        weights = (self.ema.model if self.ema is not None else self.model).state_dict()
        opt_tensors, opt_record = optimizer_to_records(self.optimizer)
        train_tensors = {f"model.{k}": v for k, v in self.model.state_dict().items()} | opt_tensors
        path = write_checkpoint(
            self.ckpt_root / f"step_{step:07d}",
            self.policy_meta(step),
            weights,
            train_tensors,
            {"step": step, "optimizer": opt_record},
            yaml.safe_dump(to_dict(self.config), sort_keys=False),
        )
        mark_latest(self.ckpt_root, path)
        old = sorted(p for p in self.ckpt_root.glob("step_*") if p.is_dir() and p != path)
        for p in old[: max(0, len(old) - (self.config.keep_checkpoints - 1))]:
            shutil.rmtree(p, ignore_errors=True)
        return path

    # ------------------------------------------------------------------ the loop
    def run(self, stop_at: int | None = None) -> TrainResult:
        """Train to config.steps (or the time limit). `stop_at` ends the loop after that step without a final
        checkpoint, as an interruption would (tests resume from the last periodic checkpoint)."""
        from tqdm import tqdm

        cfg = self.config
        main = self.ctx.is_main
        if main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            save_yaml(cfg, self.run_dir / "train_config.yaml")
        log = TrainLog(self.run_dir, resume_step=self.start_step) if main else None
        bar = tqdm(total=cfg.steps, initial=self.start_step, disable=not (main and cfg.progress),
                   mininterval=1.0, dynamic_ncols=True, desc=f"{cfg.policy.method.name}")
        start = time.perf_counter()
        interval_s, train_s, tick_step = 0.0, 0.0, self.start_step  # optimizer-step time only (no val/ckpt)
        last_loss, val_loss, sps = None, None, 0.0
        ckpt = None
        step = self.start_step
        losses: list[float] = []
        while step < cfg.steps:
            step_start = time.perf_counter()
            rec = self.train_step(step)
            elapsed = time.perf_counter() - step_start
            interval_s += elapsed
            train_s += elapsed
            step = rec["step"]
            losses.append(rec["loss"])
            bar.update(1)
            stop = cfg.time_limit_s is not None and time.perf_counter() - start > cfg.time_limit_s
            if self.ctx.enabled:
                stop = all_reduce_mean(float(stop), self.ctx) > 0
            last = step == cfg.steps or stop
            if step % cfg.log_every == 0 or last:
                now = time.perf_counter()
                sps = cfg.batch_size * (step - tick_step) / max(interval_s, 1e-9)
                interval_s, tick_step = 0.0, step
                rec["loss"] = all_reduce_mean(float(np.mean(losses)), self.ctx)
                losses = []
                last_loss = rec["loss"]
                rec["samples_per_s"] = sps
                rec["elapsed_s"] = now - start
                if (step % cfg.val_every == 0 or last) and main:
                    val_loss = self.validation_loss()
                    rec["val_loss"] = val_loss
                if main:
                    log.append(rec)
                    bar.set_postfix(loss=f"{rec['loss']:.4f}", lr=f"{rec['lr']:.2e}", sps=f"{sps:.0f}", refresh=False)
            if step % cfg.ckpt_every == 0 or last:
                if main:
                    ckpt = self.save_checkpoint(step)
                    log.plot(self.run_dir / "loss.png", f"{cfg.policy.method.name} ({cfg.preset})")
                barrier(self.ctx)
            if stop or (stop_at is not None and step >= stop_at):
                break
        bar.close()
        wall = time.perf_counter() - start
        done = step - self.start_step
        if ckpt is None and main and stop_at is None:
            ckpt = self.save_checkpoint(step)
        return TrainResult(
            checkpoint=ckpt if ckpt is not None else self.ckpt_root,
            steps=step,
            final_loss=last_loss,
            val_loss=val_loss,
            samples_per_s=cfg.batch_size * done / train_s if train_s > 0 and done else 0.0,
            wall_s=wall,
        )

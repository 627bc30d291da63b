"""Checkpoints: a directory of safetensors weights + JSON, written atomically; loading never unpickles.

```
<ckpt>/policy.json              format, method, policy config, data layout, cell spec, normalizers, step,
                                parameter counts, library versions, dataset provenance (train/valid demos)
<ckpt>/weights.safetensors      the inference weights (EMA when training used it)
<ckpt>/train_state.safetensors  raw model weights + optimizer tensors, for resuming     (training checkpoints)
<ckpt>/train_state.json         step, optimizer hyper-parameters and scalar state         (training checkpoints)
<ckpt>/train_config.yaml        the training config that produced it
```
A checkpoint is written into `.<name>.<random>.partial` beside its target and renamed into place, so a crash
never leaves half a checkpoint. A run directory (`<run>/checkpoints/step_*/`, `<run>/checkpoints/LATEST`) is
accepted wherever a checkpoint is: it resolves to the latest one. A pickle (torch.save, .pt/.pth/.ckpt/.pkl,
or any file that starts like one) is refused with an explanation, never opened with pickle.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import tempfile
import time
import zipfile
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import safetensors
import safetensors.torch
import torch

from tp_wam_bridge.config_io import atomic_write_text, default_permissions

FORMAT_NAME = "tp-policy-checkpoint"
FORMAT_VERSION = 1
POLICY_JSON = "policy.json"
WEIGHTS_FILE = "weights.safetensors"
TRAIN_STATE_FILE = "train_state.safetensors"
TRAIN_STATE_JSON = "train_state.json"
TRAIN_CONFIG_FILE = "train_config.yaml"
LATEST_FILE = "LATEST"
PICKLE_SUFFIXES = (".pt", ".pth", ".ckpt", ".pkl", ".pickle", ".bin", ".tar", ".joblib")


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, a pickle, or does not fit the data/spec it is used with."""


def library_versions() -> dict:
    from tp_policy_node import __version__

    return {
        "tp_policy_node": __version__,
        "torch": torch.__version__,
        "numpy": np.__version__,
        "safetensors": safetensors.__version__,
        "python": platform.python_version(),
    }


def _looks_like_safetensors(head: bytes) -> bool:
    """A safetensors file: an 8-byte little-endian header length, then a JSON header."""
    if len(head) < 9:
        return False
    length = int.from_bytes(head[:8], "little")
    return 0 < length < 100_000_000 and head[8:9] == b"{"


def _pickle_reason(path: Path) -> str | None:
    """Why a file looks like a pickle, or None."""
    if path.suffix.lower() in PICKLE_SUFFIXES:
        return f"its suffix {path.suffix!r} is a torch.save/pickle format"
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError:
        return None
    if _looks_like_safetensors(head):
        return None
    if head[:1] == b"\x80" and head[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05"):
        return "it starts with a pickle protocol header"
    if head[:4] == b"PK\x03\x04":
        try:
            with zipfile.ZipFile(path) as z:
                if any(n.endswith("data.pkl") for n in z.namelist()):
                    return "it is a torch.save zip archive holding data.pkl"
        except zipfile.BadZipFile:
            return None
    return None


def _refuse_pickle(path: Path, reason: str) -> CheckpointError:
    return CheckpointError(
        f"{path}: refused, {reason}. Loading a pickle can run arbitrary code, so this library never unpickles: "
        f"a checkpoint is a directory with {POLICY_JSON} + {WEIGHTS_FILE} (safetensors), as written by tools/train.py"
    )


def resolve_checkpoint_dir(path: str | os.PathLike) -> Path:
    """The checkpoint directory `path` names: itself, its parent (a file inside it), or a run's latest."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: checkpoint does not exist")
    if path.is_file():
        reason = _pickle_reason(path)
        if reason:
            raise _refuse_pickle(path, reason)
        if path.name in (POLICY_JSON, WEIGHTS_FILE):
            path = path.parent
        else:
            raise CheckpointError(f"{path}: not a checkpoint (expected a directory holding {POLICY_JSON})")
    if (path / POLICY_JSON).is_file():
        return path
    runs = path / "checkpoints"
    if runs.is_dir():
        return latest_checkpoint(runs)
    if (path / LATEST_FILE).is_file() or any(path.glob("step_*")):
        return latest_checkpoint(path)
    for f in sorted(path.iterdir()):
        reason = _pickle_reason(f) if f.is_file() else None
        if reason:
            raise _refuse_pickle(f, reason)
    raise CheckpointError(f"{path}: no {POLICY_JSON} here (not a checkpoint or run directory)")


def latest_checkpoint(folder: Path) -> Path:
    """The newest checkpoint in a run's checkpoints folder (LATEST if valid, else the highest step)."""
    latest = folder / LATEST_FILE
    if latest.is_file():
        candidate = folder / latest.read_text().strip()
        if (candidate / POLICY_JSON).is_file():
            return candidate
    steps = sorted((p for p in folder.glob("step_*") if (p / POLICY_JSON).is_file()), key=lambda p: p.name)
    if not steps:
        raise CheckpointError(f"{folder}: no checkpoints")
    return steps[-1]


def read_policy_meta(ckpt_dir: Path) -> dict:
    path = Path(ckpt_dir) / POLICY_JSON
    try:
        meta = json.loads(path.read_text())
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: not valid JSON ({exc})") from None
    if meta.get("format") != FORMAT_NAME:
        raise CheckpointError(f"{path}: format {meta.get('format')!r} is not {FORMAT_NAME!r}")
    if meta.get("version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint version {meta.get('version')}, this code reads {FORMAT_VERSION}")
    for key in ("method", "policy_config", "layout", "normalizers", "weights"):
        if key not in meta:
            raise CheckpointError(f"{path}: lacks the {key!r} record")
    return meta


def read_tensors(path: Path) -> dict[str, torch.Tensor]:
    """Load a safetensors file (safe: no code runs)."""
    if not path.is_file():
        raise CheckpointError(f"{path}: missing")
    reason = _pickle_reason(path)
    if reason and path.suffix != ".safetensors":
        raise _refuse_pickle(path, reason)
    try:
        return safetensors.torch.load_file(str(path), device="cpu")
    except Exception as exc:  # safetensors raises its own error types for corrupt headers
        raise CheckpointError(f"{path}: not a readable safetensors file ({exc})") from None


def _contiguous(tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.detach().to("cpu").contiguous().clone() for k, v in tensors.items()}


def optimizer_to_records(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    """Split an optimizer's state_dict into safetensors tensors and JSON-able scalars."""
    sd = optimizer.state_dict()
    tensors, scalars = {}, {}
    for pid, state in sd["state"].items():
        for key, value in state.items():
            if isinstance(value, torch.Tensor):
                tensors[f"optim.{pid}.{key}"] = value
            else:
                scalars[f"{pid}.{key}"] = value
    groups = [{k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()} for g in sd["param_groups"]]
    return tensors, {"param_groups": groups, "scalars": scalars}


def optimizer_from_records(optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], record: dict) -> None:
    state: dict[int, dict] = {}
    for name, value in tensors.items():
        if not name.startswith("optim."):
            continue
        _, pid, key = name.split(".", 2)
        state.setdefault(int(pid), {})[key] = value
    for name, value in record.get("scalars", {}).items():
        pid, key = name.split(".", 1)
        state.setdefault(int(pid), {})[key] = value
    groups = []
    for g in record["param_groups"]:
        groups.append({k: (tuple(v) if k == "betas" else v) for k, v in g.items()})
    optimizer.load_state_dict({"state": state, "param_groups": groups})
    # Give every per-parameter state tensor its parameter's memory layout (channels-last convolutions): the fused
    # AdamW kernel walks parameter and state in the same order, so a layout mismatch would corrupt the update.
    for group in optimizer.param_groups:
        for param in group["params"]:
            for key, value in optimizer.state.get(param, {}).items():
                if isinstance(value, torch.Tensor) and value.shape == param.shape:
                    optimizer.state[param][key] = torch.empty_like(param, dtype=value.dtype).copy_(value)


def publish_dir(tmp: Path, target: Path) -> None:
    """Move a finished temporary folder into place: its files synced, usual permissions, an old `target`
    replaced in one rename (a reader sees the old folder or the new one, never half of either)."""
    for f in tmp.iterdir():
        with open(f, "rb") as fh:
            os.fsync(fh.fileno())
    default_permissions(tmp)
    old = None
    if target.exists():
        old = target.parent / f".{target.name}.old-{os.getpid()}-{time.monotonic_ns()}"
        os.replace(target, old)
    os.replace(tmp, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_checkpoint(
    ckpt_dir: str | os.PathLike,
    policy_meta: dict,
    weights: dict[str, torch.Tensor],
    train_tensors: dict[str, torch.Tensor] | None = None,
    train_meta: dict | None = None,
    train_config_yaml: str | None = None,
) -> Path:
    """Write a checkpoint directory atomically (replacing an existing one of the same name)."""
    target = Path(ckpt_dir)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".partial", dir=target.parent))
    try:
        meta = {"format": FORMAT_NAME, "version": FORMAT_VERSION, **policy_meta}
        meta.setdefault("created_utc", datetime.now(UTC).isoformat(timespec="seconds"))
        meta.setdefault("versions", library_versions())
        meta["weights"] = {**meta.get("weights", {}), "file": WEIGHTS_FILE}
        safetensors.torch.save_file(_contiguous(weights), str(tmp / WEIGHTS_FILE), metadata={"format": FORMAT_NAME})
        if train_tensors is not None:
            safetensors.torch.save_file(_contiguous(train_tensors), str(tmp / TRAIN_STATE_FILE))
            (tmp / TRAIN_STATE_JSON).write_text(json.dumps(train_meta or {}, indent=2) + "\n")
        if train_config_yaml is not None:
            (tmp / TRAIN_CONFIG_FILE).write_text(train_config_yaml)
        (tmp / POLICY_JSON).write_text(json.dumps(meta, indent=2) + "\n")
        publish_dir(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target


def mark_latest(run_ckpt_folder: Path, ckpt_dir: Path) -> None:
    atomic_write_text(Path(run_ckpt_folder) / LATEST_FILE, ckpt_dir.name + "\n")


def load_state_strict(module: torch.nn.Module, tensors: dict[str, torch.Tensor], where: str) -> None:
    """load_state_dict(strict) with the differences named in a CheckpointError instead of a RuntimeError."""
    own = module.state_dict()
    missing = [k for k in own if k not in tensors]
    unexpected = [k for k in tensors if k not in own]
    shapes = [f"{k}: checkpoint {tuple(tensors[k].shape)} vs model {tuple(v.shape)}"
              for k, v in own.items() if k in tensors and tuple(tensors[k].shape) != tuple(v.shape)]
    if missing or unexpected or shapes:
        parts = []
        if shapes:
            parts.append(f"shape mismatch {shapes[:5]}")
        if missing:
            parts.append(f"missing {missing[:5]}{' ...' if len(missing) > 5 else ''}")
        if unexpected:
            parts.append(f"unexpected {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}")
        raise CheckpointError(f"{where}: weights do not fit the model: " + "; ".join(parts))
    module.load_state_dict(tensors, strict=True)

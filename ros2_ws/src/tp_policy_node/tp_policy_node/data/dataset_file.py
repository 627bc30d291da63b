"""The dataset file: robomimic-style HDF5 on the policy grid (format: docs/dataset_format.md).

`DatasetWriter` writes demos one at a time into a temporary file beside the target and moves it into place
only when `close()` succeeds, so an interrupted or failed conversion never leaves a half-written dataset.
`DatasetFile` opens our files and genuine Robomimic files alike; which obs keys form the state vector is
read from the file's cell spec, or given by the caller for a Robomimic file.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.config_io import default_permissions

FORMAT_NAME = "tp-dataset"
FORMAT_VERSION = 1
_DEMO_RE = re.compile(r"^demo_(\d+)$")
_ACTION_RANGE_RE = re.compile(r"^actions\[(\d*):(\d*)\]$")


def action_range(key: str) -> tuple[int | None, int | None] | None:
    """(start, stop) of a key naming columns of a demo's `actions` by index range, e.g. 'actions[7:8]' (Python
    slice syntax, no step); None for an ordinary obs key. Such a key loads like an obs key (`load_demo`)."""
    m = _ACTION_RANGE_RE.match(key)
    if m is None:
        return None
    return tuple(int(x) if x else None for x in m.groups())


class DatasetError(ValueError):
    """A dataset file is missing, corrupt, or does not hold what was asked for."""


def state_obs_keys(spec: CellSpec) -> tuple[str, ...]:
    """The obs keys whose concatenation (in order) is the state/action vector s_t."""
    return tuple(f.key for f in spec.state)


class DatasetWriter:
    """Write a dataset file demo by demo; the file appears at `path` only after a successful close()."""

    def __init__(
        self,
        path: str | os.PathLike,
        spec: CellSpec,
        attrs: Mapping[str, Any] | None = None,
        image_compression: str | None = "lzf",
    ):
        self.path = Path(path)
        self.spec = spec
        self.image_compression = image_compression
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".partial", dir=self.path.parent)
        os.close(fd)
        self._tmp = Path(tmp)
        self._h5 = h5py.File(self._tmp, "w")
        self._data = self._h5.create_group("data")
        self._count = 0
        self._total = 0
        self._splits: dict[str, list[str]] = {}
        self._open_appender: DemoAppender | None = None
        a = self._data.attrs
        a["tp_format"] = FORMAT_NAME
        a["tp_format_version"] = FORMAT_VERSION
        a["rate_hz"] = float(spec.policy_rate_hz)
        a["cell_spec"] = spec.to_json()
        a["state_keys"] = json.dumps(list(state_obs_keys(spec)))
        a["state_names"] = json.dumps(list(spec.state_names))
        a["env_args"] = json.dumps({"env_name": spec.name, "type": "tp_wam_cell", "env_kwargs": {}})
        for key, value in (attrs or {}).items():
            a[key] = value if isinstance(value, (str, int, float, np.number)) else json.dumps(value)

    def set_attr(self, key: str, value: Any) -> None:
        """A dataset-level attribute (strings and numbers as they are, anything else as JSON)."""
        a = self._data.attrs
        a[key] = value if isinstance(value, (str, int, float, np.number)) else json.dumps(value)

    def add_demo(
        self,
        obs: Mapping[str, np.ndarray],
        timestamps_s: np.ndarray,
        provenance: Mapping[str, Any] | None = None,
        split: str | None = None,
    ) -> str:
        """Append one demo. `obs` must hold every state key (and may hold conditioning keys and images)."""
        if self._h5 is None:
            raise DatasetError("DatasetWriter is closed")
        if self._open_appender is not None:
            raise DatasetError("finish or discard the open demo before adding another")
        t = np.asarray(timestamps_s, dtype=np.float64).reshape(-1)
        n = t.size
        if n == 0:
            raise DatasetError("cannot write an empty demo")
        if np.any(np.diff(t) <= 0):
            raise DatasetError("demo timestamps must be strictly increasing")
        missing = [k for k in state_obs_keys(self.spec) if k not in obs]
        if missing:
            raise DatasetError(f"demo lacks state obs keys {missing}")
        for key, arr in obs.items():
            arr = np.asarray(arr)
            if arr.shape[0] != n:
                raise DatasetError(f"obs {key!r} has {arr.shape[0]} rows, timestamps have {n}")
            if arr.dtype != np.uint8 and not np.all(np.isfinite(arr)):
                raise DatasetError(f"obs {key!r} holds NaN or Inf")
        name = f"demo_{self._count}"
        g = self._data.create_group(name)
        g.attrs["num_samples"] = n
        g.attrs["provenance"] = json.dumps(dict(provenance or {}))
        g.create_dataset("timestamps", data=t)
        og = g.create_group("obs")
        for key, arr in obs.items():
            arr = np.asarray(arr)
            if arr.dtype == np.uint8 and arr.ndim == 4:
                og.create_dataset(
                    key, data=arr, chunks=(1,) + arr.shape[1:], compression=self.image_compression
                )
            else:
                og.create_dataset(key, data=arr.astype(np.float32))
        actions = np.concatenate([np.asarray(obs[k], np.float32).reshape(n, -1) for k in state_obs_keys(self.spec)], 1)
        g.create_dataset("actions", data=actions)
        self._register(name, n, split)
        return name

    def begin_demo(self, provenance: Mapping[str, Any] | None = None, split: str | None = None) -> "DemoAppender":
        """Start a demo that is written in blocks of rows, so a long demo never has to sit in memory whole.

        Same checks as `add_demo`; the demo counts only once `DemoAppender.finish()` succeeds, and one
        appender may be open at a time.
        """
        if self._h5 is None:
            raise DatasetError("DatasetWriter is closed")
        if self._open_appender is not None:
            raise DatasetError("finish or discard the open demo before starting another")
        self._open_appender = DemoAppender(self, f"demo_{self._count}", provenance, split)
        return self._open_appender

    def copy_demo(self, source: h5py.Group, provenance: Mapping[str, Any] | None = None,
                  split: str | None = None) -> str:
        """Append a demo group of another tp-dataset file as it is (compressed chunks copied, not re-encoded).

        Used to merge per-worker part files; the source must hold the state keys, actions and timestamps.
        """
        if self._h5 is None:
            raise DatasetError("DatasetWriter is closed")
        if self._open_appender is not None:
            raise DatasetError("finish or discard the open demo before copying one")
        missing = [k for k in state_obs_keys(self.spec) if "obs" not in source or k not in source["obs"]]
        if missing or "actions" not in source or "timestamps" not in source:
            lacks = missing or "actions/timestamps"
            raise DatasetError(f"{source.file.filename}:{source.name} is not a complete demo (lacks {lacks})")
        name = f"demo_{self._count}"
        self._data.copy(source, name)
        n = int(source["timestamps"].shape[0])
        g = self._data[name]
        g.attrs["num_samples"] = n
        if provenance is not None:
            g.attrs["provenance"] = json.dumps(dict(provenance))
        self._register(name, n, split)
        return name

    def _register(self, name: str, n: int, split: str | None) -> None:
        self._count += 1
        self._total += n
        if split:
            self._splits.setdefault(split, []).append(name)

    @property
    def num_demos(self) -> int:
        return self._count

    def close(self) -> Path:
        """Finish the file and move it into place; returns the final path."""
        if self._h5 is None:
            return self.path
        try:
            self._data.attrs["total"] = self._total
            if self._splits:
                mask = self._h5.create_group("mask")
                for split, names in self._splits.items():
                    mask.create_dataset(split, data=np.array(names, dtype="S"))
            self._h5.close()
            self._h5 = None
            default_permissions(self._tmp)
            os.replace(self._tmp, self.path)
        except BaseException:
            self.abort()
            raise
        return self.path

    def abort(self) -> None:
        """Discard everything written; the target path is left untouched."""
        if self._h5 is not None:
            try:
                self._h5.close()
            except Exception:
                pass
            self._h5 = None
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


class DemoAppender:
    """One demo being written block by block (from `DatasetWriter.begin_demo`); rows land in resizable datasets."""

    def __init__(self, writer: DatasetWriter, name: str, provenance: Mapping[str, Any] | None, split: str | None):
        self.writer = writer
        self.name = name
        self.provenance = dict(provenance or {})
        self.split = split
        self.num_samples = 0
        self._group = writer._data.create_group(name)
        self._obs = self._group.create_group("obs")
        self._shapes: dict[str, tuple] | None = None
        self._last_t = -np.inf
        self._closed = False

    def append(self, obs: Mapping[str, np.ndarray], timestamps_s: np.ndarray) -> None:
        """Append rows: every obs key of the first block, each with as many rows as `timestamps_s`."""
        if self._closed:
            raise DatasetError(f"{self.name} is finished or discarded")
        spec = self.writer.spec
        t = np.asarray(timestamps_s, dtype=np.float64).reshape(-1)
        n = t.size
        if n == 0:
            return
        if t[0] <= self._last_t or np.any(np.diff(t) <= 0):
            raise DatasetError(f"{self.name}: demo timestamps must be strictly increasing")
        arrays = {k: np.asarray(v) for k, v in obs.items()}
        if self._shapes is None:
            missing = [k for k in state_obs_keys(spec) if k not in arrays]
            if missing:
                raise DatasetError(f"demo lacks state obs keys {missing}")
            self._shapes = {k: a.shape[1:] for k, a in arrays.items()}
            self._create(arrays)
        if set(arrays) != set(self._shapes):
            raise DatasetError(
                f"{self.name}: block keys {sorted(arrays)} differ from the first block's {sorted(self._shapes)}"
            )
        for key, arr in arrays.items():
            if arr.shape[0] != n:
                raise DatasetError(f"obs {key!r} has {arr.shape[0]} rows, timestamps have {n}")
            if arr.shape[1:] != self._shapes[key]:
                raise DatasetError(f"obs {key!r} rows have shape {arr.shape[1:]}, earlier rows {self._shapes[key]}")
            if arr.dtype != np.uint8 and not np.all(np.isfinite(arr)):
                raise DatasetError(f"obs {key!r} holds NaN or Inf")
        actions = np.concatenate([arrays[k].astype(np.float32).reshape(n, -1) for k in state_obs_keys(spec)], 1)
        for ds, block in [(self._obs[k], a) for k, a in arrays.items()] + [
            (self._group["timestamps"], t), (self._group["actions"], actions)
        ]:
            ds.resize(self.num_samples + n, axis=0)
            ds[self.num_samples :] = block
        self.num_samples += n
        self._last_t = t[-1]

    def _create(self, arrays: Mapping[str, np.ndarray]) -> None:
        def make(group, key, shape, dtype, image):
            chunks = (1,) + shape if image else (max(1, min(1024, 65536 // max(1, int(np.prod(shape))))),) + shape
            group.create_dataset(key, shape=(0,) + shape, maxshape=(None,) + shape, dtype=dtype, chunks=chunks,
                                 compression=self.writer.image_compression if image else None)

        for key, arr in arrays.items():
            image = arr.dtype == np.uint8 and arr.ndim == 4
            make(self._obs, key, arr.shape[1:], np.uint8 if image else np.float32, image)
        make(self._group, "timestamps", (), np.float64, False)
        make(self._group, "actions", (self.writer.spec.state_dim,), np.float32, False)

    def finish(self, provenance: Mapping[str, Any] | None = None) -> str:
        """Close the demo (provenance updated with `provenance`) and count it; an empty demo is refused."""
        if self._closed:
            raise DatasetError(f"{self.name} is finished or discarded")
        if self.num_samples == 0:
            self.discard()
            raise DatasetError("cannot write an empty demo")
        self.provenance.update(provenance or {})
        self._group.attrs["num_samples"] = self.num_samples
        self._group.attrs["provenance"] = json.dumps(self.provenance)
        self._closed = True
        self.writer._open_appender = None
        self.writer._register(self.name, self.num_samples, self.split)
        return self.name

    def discard(self) -> None:
        """Drop the rows written so far; the demo number is reused by the next demo."""
        if self._closed:
            return
        del self.writer._data[self.name]
        self._closed = True
        self.writer._open_appender = None


@dataclass(frozen=True)
class DemoArrays:
    """One demo, loaded: obs arrays by key, timestamps, and its provenance record."""

    name: str
    obs: dict[str, np.ndarray]
    timestamps_s: np.ndarray | None
    provenance: dict

    def __len__(self) -> int:
        return len(next(iter(self.obs.values())))

    def state(self, keys: Sequence[str]) -> np.ndarray:
        """The state/action vector s_t (T, D): the obs `keys` concatenated in order."""
        return np.concatenate([self.obs[k].reshape(len(self), -1).astype(np.float64) for k in keys], axis=1)


class DatasetFile:
    """Read access to one of our dataset files or a genuine Robomimic HDF5 file."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.exists():
            raise DatasetError(f"{self.path}: dataset file does not exist")
        try:
            self._h5 = h5py.File(self.path, "r")
        except OSError as exc:
            raise DatasetError(f"{self.path}: not a readable HDF5 file ({exc})") from None
        if "data" not in self._h5:
            self.close()
            raise DatasetError(f"{self.path}: no 'data' group (not a robomimic-style dataset)")
        self._data = self._h5["data"]
        attrs = self._data.attrs
        self.is_tp_format = attrs.get("tp_format") == FORMAT_NAME
        self.spec: CellSpec | None = None
        if self.is_tp_format:
            version = int(attrs.get("tp_format_version", -1))
            if version != FORMAT_VERSION:
                raise DatasetError(f"{self.path}: dataset format version {version}, this code reads {FORMAT_VERSION}")
            self.spec = CellSpec.from_json(attrs["cell_spec"], source=f"{self.path}:/data.attrs[cell_spec]")
        self.rate_hz = float(attrs["rate_hz"]) if "rate_hz" in attrs else None
        demos = [k for k in self._data.keys() if _DEMO_RE.match(k)]
        self.demo_names = sorted(demos, key=lambda k: int(_DEMO_RE.match(k).group(1)))
        if not self.demo_names:
            raise DatasetError(f"{self.path}: no demo_N groups under /data")

    @property
    def attrs(self) -> dict:
        return {k: self._data.attrs[k] for k in self._data.attrs}

    def state_keys(self) -> tuple[str, ...]:
        if self.spec is None:
            raise DatasetError(f"{self.path}: a Robomimic file does not say which obs keys form the state; pass them")
        return state_obs_keys(self.spec)

    def obs_keys(self, demo: str | None = None) -> list[str]:
        return list(self._data[demo or self.demo_names[0]]["obs"].keys())

    def split(self, name: str) -> list[str]:
        """Demo names of a robomimic filter key (/mask/<name>), e.g. 'train' or 'valid'."""
        if "mask" not in self._h5 or name not in self._h5["mask"]:
            raise DatasetError(f"{self.path}: no split /mask/{name}")
        return [s.decode() if isinstance(s, bytes) else str(s) for s in self._h5["mask"][name][()]]

    def load_demo(self, name: str, keys: Sequence[str] | None = None) -> DemoArrays:
        """Load a demo's obs arrays (all keys, or just `keys`)."""
        if name not in self._data:
            raise DatasetError(f"{self.path}: no demo {name!r}")
        g = self._data[name]
        if "obs" not in g:
            raise DatasetError(f"{self.path}: {name} has no obs group")
        available = list(g["obs"].keys())
        wanted = list(keys) if keys is not None else available
        missing = [k for k in wanted if k not in g["obs"] and action_range(k) is None]
        if missing:
            raise DatasetError(f"{self.path}: {name} lacks obs keys {missing} (it has {available})")
        try:
            obs = {k: g["obs"][k][()] if k in g["obs"] else self._action_columns(g, name, k) for k in wanted}
        except OSError as exc:
            raise DatasetError(f"{self.path}: {name} is corrupt ({exc})") from None
        lengths = {k: len(v) for k, v in obs.items()}
        if len(set(lengths.values())) > 1:
            raise DatasetError(f"{self.path}: {name} obs keys have different lengths {lengths}")
        ts = g["timestamps"][()] if "timestamps" in g else None
        prov = json.loads(g.attrs["provenance"]) if "provenance" in g.attrs else {}
        return DemoArrays(name=name, obs=obs, timestamps_s=ts, provenance=prov)

    def _action_columns(self, g, name: str, key: str) -> np.ndarray:
        """The columns of the demo's `actions` that `key` ('actions[a:b]') names, (T, b - a)."""
        if "actions" not in g:
            raise DatasetError(f"{self.path}: {name} has no 'actions' dataset for {key!r}")
        width = int(np.prod(g["actions"].shape[1:]))
        start, stop = action_range(key)
        a = 0 if start is None else start
        b = width if stop is None else stop
        if not 0 <= a < b <= width:
            raise DatasetError(f"{self.path}: {name}: {key!r} names columns {a}..{b - 1} of 'actions', which has "
                               f"{width} columns (0..{width - 1})")
        return g["actions"][()].reshape(len(g["actions"]), -1)[:, a:b]

    def close(self) -> None:
        if getattr(self, "_h5", None) is not None:
            self._h5.close()
            self._h5 = None

    def __enter__(self) -> "DatasetFile":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

"""The inference object used by the policy node and closed-loop evaluation.

```python
policy = Policy.from_checkpoint(ckpt_dir, device="cpu")   # refuses pickles and mismatching specs
out = policy.act(obs)                                       # PolicyOutput: positions (H, D) float64, latency_s
chunk = policy.to_chunk(obs, out, sequence)                 # -> tp_wam_bridge.msgs.convert.ChunkData
```
One `act` = check the observation (shapes, NaN/Inf: ValueError naming what is wrong), normalize, run the
encoder once (only on frames not seen at the previous tick: `frame_cache`), integrate the method with the
hoisted field (FiLM time terms cached per lambda across calls), un-normalize. The wall time of every call is
recorded (`latency_summary`). `backend` (the policy parameter of the node, evaluate.py and bench_policy.py):
- `eager`: PyTorch (any device);
- `onnx`: the U-Net body and the image encoders in ONNX Runtime, fp32 (policy/runtime.py);
- `int8`: ONNX Runtime with the checkpoint's gated int8 graphs (policy/export.py: built into `<ckpt>/export/` at
  load or by tools/export_policy.py, rebuilt when the weights change); a checkpoint whose int8 export cannot be
  built or fails the accuracy gate runs `onnx` instead, with the reason logged and kept in `backend_reason`;
- `auto` (the default of the node and evaluate.py): the fastest that passes the gate, i.e. `int8` if it passed,
  else `onnx` (`eager` on a GPU).
`torch` and `onnxruntime` are accepted as the old names of `eager` and `onnx`.
"""

from __future__ import annotations

import logging
import os
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from tp_policy_node.checkpoint import (
    CheckpointError,
    load_state_strict,
    read_policy_meta,
    read_tensors,
    resolve_checkpoint_dir,
)
from tp_policy_node.data.layout import DataLayout
from tp_policy_node.data.normalizer import Normalizer
from tp_policy_node.data.observation import Observation
from tp_policy_node.policy.config import PolicyConfig
from tp_policy_node.policy.export import (
    BODY_INT8,
    ExportConfig,
    build_export,
    canonical_backend,
    encoder_file,
    read_export,
    weights_sha256,
    write_export,
)
from tp_policy_node.policy.model import PolicyModel
from tp_policy_node.policy.processing import chunk_positions, observation_batch
from tp_policy_node.policy.runtime import FrameFeatureCache, OnnxImageEncoder, OnnxUnetBody
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.config_io import ConfigError, from_dict
from tp_wam_bridge.msgs.convert import ChunkData

log = logging.getLogger(__name__)


@dataclass
class PolicyOutput:
    positions: np.ndarray  # (H, D) float64, un-normalized: the whole chunk x1 = s[t-o+1 .. t+d]
    stamp_s: float  # the observation's tick time
    latency_s: float  # wall time of the whole act() call
    encode_s: float  # of which: preprocessing + observation encoder
    nfe: int
    sampler: str
    noise_scale: float | None
    trajectory: list[np.ndarray] | None = None  # normalized integration trajectory x_0..x_N, (H, D) each


class Policy:
    def __init__(
        self,
        model: PolicyModel,
        state_norm: Normalizer,
        low_dim_norm: Normalizer,
        spec: CellSpec | None = None,
        meta: dict | None = None,
        device: str | torch.device = "cpu",
        backend: str = "eager",
        frame_cache: bool = True,
        threads: int | None = None,
        int8_graphs: dict[str, bytes] | None = None,
        backend_reason: str = "",
    ):
        backend = canonical_backend(backend)
        if backend == "auto":
            raise ValueError("backend 'auto' is resolved by Policy.from_checkpoint (it needs the checkpoint's export)")
        if backend == "int8" and not int8_graphs:
            raise ValueError("backend 'int8' needs the exported int8 graphs (Policy.from_checkpoint builds them)")
        if threads:
            torch.set_num_threads(threads)  # process-wide, as torch's thread pool is
        self.device = torch.device(device)
        if backend != "eager" and self.device.type != "cpu":
            raise ValueError(f"the {backend} backend runs on the CPU (ONNX Runtime); use backend='eager' on a GPU")
        self.model = model.to(self.device, torch.float32).eval()
        self.config: PolicyConfig = model.config
        self.layout: DataLayout = model.layout
        self.state_norm = state_norm
        self.low_dim_norm = low_dim_norm
        self._spec = spec
        self.meta = meta or {}
        self.checkpoint_dir: Path | None = None
        self._time_cache: dict = {}
        self.latencies_s: deque[float] = deque(maxlen=10_000)
        self.backend = backend
        self.backend_reason = backend_reason
        self.frame_cache = FrameFeatureCache(4 * model.layout.windows.obs_window) if frame_cache else None
        self._body = None
        self._image_encoders = dict(model.encoder.image_encoders.items())
        graphs = int8_graphs or {}
        self.precision = {"unet": "fp32", "encoders": "fp32"}
        if backend in ("onnx", "int8"):
            self._body = OnnxUnetBody(model.net, model.horizon, threads, model_bytes=graphs.get(BODY_INT8))
            for cam, enc in model.encoder.image_encoders.items():
                self._image_encoders[cam] = OnnxImageEncoder(enc, model.encoder.crop_hw[cam], threads,
                                                             model_bytes=graphs.get(encoder_file(cam)))
            cams = model.encoder.cameras
            self.precision = {"unet": "int8" if BODY_INT8 in graphs else "fp32",
                              "encoders": "int8" if cams and all(encoder_file(c) in graphs for c in cams) else "fp32"}

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_checkpoint(
        cls,
        ckpt_dir: str | os.PathLike,
        device: str | torch.device = "cpu",
        expected_spec: CellSpec | None = None,
        expected_layout: DataLayout | None = None,
        backend: str = "eager",
        frame_cache: bool = True,
        threads: int | None = None,
        data_path: str | None = None,
    ) -> "Policy":
        """Load a checkpoint directory (or a run directory: its latest checkpoint). Never unpickles.

        backend: eager | onnx | int8 | auto (module doc). int8 and auto read `<ckpt>/export/` if it was made from
        these weights, else build it (calibration on the checkpoint's dataset, or `data_path`) and write it there;
        when that fails, or the int8 graphs fail the accuracy gate, the policy runs onnx (fp32) and logs why.

        expected_spec / expected_layout: the cell or data the policy will run on; any difference in what the
        policy depends on (state columns, cameras and their sizes, low-dim keys, rate, windows) is refused with
        a CheckpointError naming it.
        """
        path = resolve_checkpoint_dir(ckpt_dir)
        meta = read_policy_meta(path)
        where = str(path / "policy.json")
        try:
            config = PolicyConfig.from_dict(meta["policy_config"], source=f"{where}:policy_config")
            layout = from_dict(DataLayout, meta["layout"], source=f"{where}:layout")
            spec = CellSpec.from_dict(meta["cell_spec"], source=f"{where}:cell_spec") if meta.get("cell_spec") else None
        except ConfigError as exc:
            raise CheckpointError(f"{path}: invalid record: {exc}") from None
        if expected_spec is not None:
            if spec is None:
                problems = layout.mismatch(DataLayout.from_spec(expected_spec))
            else:
                problems = spec.mismatch(expected_spec)
            if problems:
                trained = f" (trained on cell spec {spec.name!r}, {spec.observation_kind})" if spec is not None else ""
                raise CheckpointError(
                    f"{path}: checkpoint{trained} does not match cell spec {expected_spec.name!r} "
                    f"({expected_spec.observation_kind}) (checkpoint != expected): " + "; ".join(problems)
                )
        if expected_layout is not None:
            problems = layout.mismatch(expected_layout)
            if problems:
                raise CheckpointError(
                    f"{path}: checkpoint does not match the data (checkpoint != data): " + "; ".join(problems)
                )
        norms = meta["normalizers"]
        state_norm = Normalizer.from_dict(norms["state"])
        low_norm = Normalizer.from_dict(norms["low_dim"])
        if state_norm.dim != layout.state_dim or low_norm.dim != layout.low_dim_dim:
            raise CheckpointError(
                f"{path}: normalizers ({state_norm.dim}, {low_norm.dim} dims) do not fit the layout "
                f"({layout.state_dim} state, {layout.low_dim_dim} low-dim)"
            )
        model = PolicyModel(config, layout)
        weights = path / meta["weights"]["file"]
        load_state_strict(model, read_tensors(weights), str(path))
        backend = canonical_backend(backend)
        graphs, reason = None, ""
        if backend == "auto" and torch.device(device).type != "cpu":
            backend, reason = "eager", f"auto on {device}: eager (ONNX Runtime runs on the CPU)"
        elif backend in ("auto", "int8"):
            from tp_policy_node.policy.export import resolve_int8

            graphs, reason = resolve_int8(path, weights, model, meta, state_norm, low_norm, threads, data_path)
            if graphs is None:
                log.warning("%s: backend %s runs onnx (fp32): %s", path, backend, reason)
                backend = "onnx"
            else:
                backend = "int8"
        policy = cls(model, state_norm, low_norm, spec=spec, meta=meta, device=device, backend=backend,
                     frame_cache=frame_cache, threads=threads, int8_graphs=graphs, backend_reason=reason)
        policy.checkpoint_dir = path
        return policy

    # ------------------------------------------------------------------ properties
    @property
    def spec(self) -> CellSpec | None:
        """The checkpoint's cell spec (None for a policy trained on a Robomimic file)."""
        return self._spec

    @property
    def method(self) -> str:
        return self.model.method.name

    @property
    def execute_steps(self) -> int:
        return self.config.execute_steps or self.layout.windows.execute

    def execution_rows(self) -> slice:
        """Rows of `PolicyOutput.positions` a receding-horizon controller executes: x1[o .. o+K-1]."""
        o = self.layout.windows.overlap
        return slice(o, o + self.execute_steps)

    # ------------------------------------------------------------------ inference
    def act(
        self,
        obs: Observation,
        nfe: int | None = None,
        sampler: str | None = None,
        noise_scale: float | None = None,
        generator: torch.Generator | int | None = None,
        return_trajectory: bool = False,
    ) -> PolicyOutput:
        """One policy step: observation window in, un-normalized chunk (H, D) out."""
        start = time.perf_counter()
        inf = self.config.inference
        nfe = nfe if nfe is not None else inf.nfe
        sampler = sampler if sampler is not None else inf.sampler
        noise_scale = noise_scale if noise_scale is not None else inf.noise_scale
        if isinstance(generator, int):
            generator = torch.Generator().manual_seed(generator)
        batch = observation_batch(
            obs, self.layout, self.state_norm, self.low_dim_norm, self.config.encoder, self.device
        )
        with torch.inference_mode():
            x0 = self.model.source(batch)
            cond = self.encode(batch)
            encoded = time.perf_counter()
            field = self.model.make_field(x0, cond, self._time_cache, body=self._body)
            result = self.model.method.sample(field, x0, nfe, sampler, noise_scale, generator, return_trajectory)
        positions = chunk_positions(result.sample[0], self.state_norm, inf.clamp_margin, inf.snap_levels)
        if not np.all(np.isfinite(positions)):
            raise RuntimeError(f"policy produced a non-finite chunk at t={obs.stamp_s:.3f} s; refusing to return it")
        latency = time.perf_counter() - start
        self.latencies_s.append(latency)
        traj = None
        if result.trajectory is not None:
            traj = [x[0].to("cpu", torch.float64).numpy() for x in result.trajectory]
        return PolicyOutput(
            positions=positions,
            stamp_s=float(obs.stamp_s),
            latency_s=latency,
            encode_s=encoded - start,
            nfe=result.nfe,
            sampler=result.sampler,
            noise_scale=noise_scale,
            trajectory=traj,
        )

    def encode(self, batch: dict) -> torch.Tensor | None:
        """The conditioning vector of a batch of one, encoding only frames the cache does not hold."""
        enc = self.model.encoder
        feats = {}
        for cam in enc.cameras:
            frames = batch["images"][cam]  # (1, To, h, w, 3) uint8
            if self.frame_cache is None:
                x = enc.prepare_frames(cam, frames)
                feats[cam] = self._image_encoders[cam](x).reshape(1, frames.shape[1], -1)
                continue
            pixels = frames[0].cpu().numpy()
            keys = [FrameFeatureCache.digest(f) for f in pixels]
            found = [self.frame_cache.get(cam, k) for k in keys]
            missing = [i for i, f in enumerate(found) if f is None]
            if missing:
                x = enc.prepare_frames(cam, frames[:, missing])
                new = self._image_encoders[cam](x).to(self.device)
                for j, i in enumerate(missing):
                    found[i] = new[j]
                    self.frame_cache.put(cam, keys[i], new[j])
            feats[cam] = torch.stack(found)[None]
        return enc.assemble(feats, batch.get("low_dim"), self.model.state_cond(batch))

    def reset(self) -> None:
        """Forget cached frame features (e.g. between episodes; correctness never depends on it)."""
        if self.frame_cache is not None:
            self.frame_cache.clear()

    def to_chunk(self, obs: Observation, out: PolicyOutput, sequence: int) -> ChunkData:
        """The chunk message payload: rows for t-o+1 .. t+d, the first future row at index o."""
        return ChunkData(
            stamp_s=float(obs.stamp_s),
            joint_names=tuple(self.layout.state_names),
            positions=np.asarray(out.positions, dtype=np.float64),
            step_period_s=self.layout.period_s,
            first_future_index=self.layout.windows.overlap,
            execute_steps=self.execute_steps,
            sequence=int(sequence),
            inference_latency_s=float(out.latency_s),
        )

    def latency_summary(self) -> dict:
        """Median / p95 / max of the recorded act() wall times [ms]."""
        if not self.latencies_s:
            return {"count": 0}
        ms = np.asarray(self.latencies_s) * 1e3
        return {
            "count": int(ms.size),
            "median_ms": float(np.median(ms)),
            "p95_ms": float(np.percentile(ms, 95)),
            "max_ms": float(ms.max()),
        }


def export_policy(ckpt_dir, data_path: str | None = None, config: ExportConfig | None = None,
                  threads: int | None = None, force: bool = False) -> dict:
    """Build `<ckpt>/export/` for a checkpoint (unless current and not `force`); -> its record."""
    policy = Policy.from_checkpoint(ckpt_dir, backend="eager")
    path = policy.checkpoint_dir
    weights = path / policy.meta["weights"]["file"]
    if not force:
        record, _ = read_export(path, weights)
        if record is not None:
            return record
    record, files = build_export(policy.model, policy.meta, policy.state_norm, policy.low_dim_norm,
                                 weights_sha256(weights), config, data_path, threads)
    write_export(path, record, files)
    return record

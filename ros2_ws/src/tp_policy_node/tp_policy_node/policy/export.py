"""Exported inference graphs of a checkpoint: int8 U-Net body and image encoders, calibrated and gated.

    record = export_policy("runs/train/tp")        # tools/export_policy.py CKPT; also done at load (backend auto|int8)
    record["gate"]["int8"]["passed"]

The safetensors weights stay the source of truth. `<ckpt>/export/` holds what is derived from them:
```
<ckpt>/export/export.json             weights_sha256 (of weights.safetensors), versions, calibration provenance,
                                      the accuracy gate's numbers per candidate, the selected parts
<ckpt>/export/unet_body.int8.onnx     the U-Net's convolutional body (FiLM terms as an input), int8 QDQ
<ckpt>/export/encoder.<cam>.int8.onnx each camera's ResNet, int8 QDQ (only when the gate keeps it)
```
Each graph also carries that hash in its ONNX metadata (`tp_weights_sha256`). The folder is written into
`.export.<random>.partial` and renamed into place; it is rebuilt whenever the hash of weights.safetensors differs
from the one it (or any of its graphs) records. The graphs are ONNX protobufs read by ONNX Runtime: nothing
is ever unpickled.

Quantization (ONNX Runtime's static quantization, QDQ format): weights int8 symmetric per output channel with
a 7-bit range (`reduce_range`: on AVX2 without VNNI, MLAS's u8 x s8 kernel adds pairs of products in int16
(VPMADDUBSW), which saturates with full-range weights: measured 22 % instead of 7.8 % chunk error on the trained
cpu-preset checkpoint), activations uint8 per tensor, their ranges calibrated (min/max) on real inputs: the
training demos' windows; the U-Net's inputs recorded along the sampler's own integration at 1, 2, 4 and 10 NFE,
the ResNets' inputs the windows' centre-cropped frames. GroupNorm, Mish, FiLM and the spatial softmax stay fp32.

The gate (`chunk_gate`): on held-out windows (the checkpoint's validation demos), the candidate's normalized chunk
differs from the fp32 eager chunk by at most `gate_fraction` (1 %) of each dimension's normalized spread at the
95th percentile, at every NFE of GATE_NFE (1 and 10), with the same noise (same generator seed). Candidates,
fastest first: int8 U-Net + int8 encoders, int8 U-Net + fp32 encoders, fp32 U-Net + int8 encoders; the first that
passes is selected and only its graphs are kept. When none passes, backend int8 runs the fp32 ONNX graphs and
says why (`resolve_int8`). Measured on the trained cpu-preset checkpoint (docs/benchmarks.md): the int8 U-Net
misses the gate (6.6 % at 1 NFE, 3.4 % at 10), the int8 encoders pass (0.33 %).
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import tempfile
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

from tp_policy_node.checkpoint import publish_dir
from tp_policy_node.policy.model import PolicyModel
from tp_policy_node.policy.runtime import image_encoder_onnx, unet_body_onnx

log = logging.getLogger(__name__)

EXPORT_DIR = "export"
EXPORT_JSON = "export.json"
EXPORT_FORMAT = "tp-policy-export"
EXPORT_VERSION = 1
BODY_INT8 = "unet_body.int8.onnx"
GATE_FRACTION = 0.01  # of each dimension's normalized spread (normalized units: 1 = one spread)
GATE_PERCENTILE = 95.0
GATE_NFE = (1, 10)
CALIBRATION_NFE = (1, 2, 4, 10)

# The policy parameter `backend`: eager (PyTorch), onnx (ONNX Runtime fp32), int8 (ONNX Runtime, gated int8),
# auto (the fastest that passed the gate: int8, else onnx).
BACKENDS = ("auto", "eager", "onnx", "int8")
ALIASES = {"torch": "eager", "onnxruntime": "onnx"}


def encoder_file(cam: str) -> str:
    return f"encoder.{cam}.int8.onnx"


def canonical_backend(name: str) -> str:
    name = ALIASES.get(name, name)
    if name not in BACKENDS:
        raise ValueError(f"unknown policy backend {name!r} (choose from {' | '.join(BACKENDS)})")
    return name


HASH_KEY = "tp_weights_sha256"  # ONNX metadata_props entry: each exported graph names the weights it came from


def stamp_graph(data: bytes, digest: str) -> bytes:
    """The graph with the weights' sha256 in its metadata (checked again at load: `read_export`)."""
    import onnx

    model = onnx.load_from_string(data)
    onnx.helper.set_model_props(model, {HASH_KEY: digest, "producer": "tp_policy_node.policy.export"})
    return model.SerializeToString()


def graph_digest(path: Path) -> str | None:
    import onnx

    model = onnx.load(str(path), load_external_data=False)
    return next((p.value for p in model.metadata_props if p.key == HASH_KEY), None)


def weights_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclass(frozen=True)
class ExportConfig:
    calib_windows: int = 32  # training windows whose inputs calibrate the activation ranges
    gate_windows: int = 48  # held-out windows the gate compares on
    seed: int = 0  # window choice and the gate's noise
    reduce_range: bool = True  # 7-bit weights: no int16 saturation in AVX2's u8 x s8 kernels (see module doc)
    quantize_encoder: bool = True
    # The gate's bound, in normalized units (1 = one spread). Loosening it is the user's explicit, recorded choice.
    gate_fraction: float = GATE_FRACTION

    def validate(self) -> None:
        if not 0 < self.gate_fraction < 1:
            raise ValueError(f"gate_fraction must be in (0, 1), got {self.gate_fraction}")
        if self.calib_windows < 1 or self.gate_windows < 1:
            raise ValueError("calib_windows and gate_windows must be >= 1")


class ExportError(RuntimeError):
    """The export could not be built (no calibration data, a graph that does not quantize, ...)."""


# ------------------------------------------------------------------------------------------ calibration data
def dataset_windows(meta: dict, model: PolicyModel, state_norm, low_norm, data_path: str | None = None):
    """(train WindowDataset, held-out WindowDataset, provenance) from the dataset the checkpoint names."""
    from tp_policy_node.data.dataset_file import DatasetError, DatasetFile
    from tp_policy_node.data.sequence_dataset import WindowDataset
    from tp_policy_node.policy.processing import encoder_image_size
    from tp_policy_node.train.trainer import needed_keys

    record = meta.get("dataset") or {}
    path = data_path or record.get("path")
    if not path:
        raise ExportError("the checkpoint names no dataset to calibrate on (pass one: tools/export_policy.py --data)")
    if not Path(path).is_file():
        raise ExportError(f"calibration dataset {path} is not there (pass another: tools/export_policy.py --data)")
    layout = model.layout
    sizes = encoder_image_size(layout, model.config.encoder)
    try:
        with DatasetFile(path) as ds:
            names = list(ds.demo_names)
            train = [n for n in record.get("train_demos", []) if n in names] or names
            valid = [n for n in record.get("valid_demos", []) if n in names]
            note = "validation demos"
            if not valid:  # no held-out split recorded: hold out the last training demo (said in the record)
                if len(train) < 2:
                    raise ExportError(f"{path}: needs at least 2 demos to calibrate on one and gate on another")
                train, valid, note = train[:-1], train[-1:], "last training demo (no validation split recorded)"
            keys = needed_keys(layout)
            train_demos = [ds.load_demo(n, keys) for n in train]
            valid_demos = [ds.load_demo(n, keys) for n in valid]
    except DatasetError as exc:
        raise ExportError(f"calibration dataset: {exc}") from None
    train_set = WindowDataset(train_demos, layout, state_norm, low_norm, sizes)
    valid_set = WindowDataset(valid_demos, layout, state_norm, low_norm, sizes)
    provenance = {"path": str(path), "calibration_demos": train, "gate_demos": valid, "gate_windows_from": note}
    return train_set, valid_set, provenance


def _pick(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    return np.sort(rng.choice(n, size=min(k, n), replace=False))


@torch.no_grad()
def calibration_inputs(model: PolicyModel, batch: dict) -> tuple[list[dict], dict[str, list[dict]]]:
    """Real inputs of the U-Net body (recorded along the sampler's integration at CALIBRATION_NFE) and of each
    camera's ResNet (the batch's centre-cropped frames), as ONNX feeds."""
    enc = model.encoder
    images = {cam: [{"image": enc.prepare_frames(cam, batch["images"][cam]).numpy()}] for cam in enc.cameras}
    x0 = model.source(batch)
    cond = model.encode(batch)
    body_feeds: list[dict] = []
    eager = model.net.forward_with_film

    def record(x, source, film):
        feed = {"x": x.numpy().copy(), "film": torch.cat(film, dim=1).expand(x.shape[0], -1).numpy().copy()}
        if source is not None:
            feed["source"] = source.numpy().copy()
        body_feeds.append(feed)
        return eager(x, source, film)

    for nfe in CALIBRATION_NFE:
        field = model.make_field(x0, cond, {}, body=record)
        model.method.sample(field, x0, nfe, None, None, torch.Generator().manual_seed(nfe))
    return body_feeds, images


def quantize_graph(fp32: bytes, feeds: list[dict], workdir: Path, reduce_range: bool) -> bytes:
    """Static int8 QDQ quantization of an ONNX graph with activation ranges calibrated on `feeds`."""
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self):
            self._it = iter(feeds)

        def get_next(self):
            return next(self._it, None)

    src, pre, out = workdir / "fp32.onnx", workdir / "pre.onnx", workdir / "int8.onnx"
    src.write_bytes(fp32)
    quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
    quantize_static(
        str(pre), str(out), Reader(), quant_format=QuantFormat.QDQ, per_channel=True, reduce_range=reduce_range,
        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, op_types_to_quantize=["Conv", "ConvTranspose",
                                                                                             "MatMul", "Gemm"],
        calibrate_method=CalibrationMethod.MinMax, extra_options={"WeightSymmetric": True},
    )
    data = out.read_bytes()
    for f in workdir.iterdir():
        f.unlink()
    return data


# ------------------------------------------------------------------------------------------ the gate
@torch.no_grad()
def encode_windows(model: PolicyModel, batch: dict, encoders=None) -> torch.Tensor | None:
    """The conditioning vectors of a batch of windows, with the given per-camera encoders (None: eager)."""
    if not encoders:
        return model.encode(batch)
    enc = model.encoder
    feats = {}
    for cam in enc.cameras:
        frames = batch["images"][cam]
        fn = encoders.get(cam, enc.image_encoders[cam])
        feats[cam] = fn(enc.prepare_frames(cam, frames)).reshape(frames.shape[0], frames.shape[1], -1)
    return enc.assemble(feats, batch.get("low_dim"), model.state_cond(batch))


@torch.no_grad()
def sample_chunks(model: PolicyModel, batch: dict, nfe: int, seed: int, body=None, encoders=None,
                  cond: torch.Tensor | None = None) -> np.ndarray:
    """Normalized chunks (B, H, D) of a batch of windows, with the given body / per-camera encoders (None: eager)
    or a precomputed conditioning `cond`."""
    x0 = model.source(batch)
    cond = encode_windows(model, batch, encoders) if cond is None else cond
    field = model.make_field(x0, cond, {}, body=body)
    result = model.method.sample(field, x0, nfe, None, None, torch.Generator().manual_seed(seed))
    return result.sample.double().numpy()


def chunk_gate(reference: dict[int, np.ndarray], candidate: dict[int, np.ndarray],
               fraction: float | None = None) -> dict:
    """Per NFE and dimension, the 95th percentile over windows and rows of |candidate - reference| (normalized);
    passed when every one is <= fraction (default GATE_FRACTION)."""
    fraction = GATE_FRACTION if fraction is None else fraction
    out = {"fraction": fraction, "percentile": GATE_PERCENTILE, "p95_by_nfe": {}, "passed": True}
    worst = 0.0
    for nfe, ref in reference.items():
        err = np.abs(candidate[nfe] - ref).reshape(-1, ref.shape[-1])
        p95 = np.percentile(err, GATE_PERCENTILE, axis=0)
        out["p95_by_nfe"][str(nfe)] = [float(v) for v in p95]
        worst = max(worst, float(p95.max()))
    out["worst_p95"] = worst
    out["passed"] = bool(worst <= fraction)
    return out


# ------------------------------------------------------------------------------------------ export
def export_dir(ckpt_dir: Path) -> Path:
    return Path(ckpt_dir) / EXPORT_DIR


def read_export(ckpt_dir: Path, weights_path: Path) -> tuple[dict | None, str]:
    """(record, '') when `<ckpt>/export` is current for the weights, else (None, why not)."""
    path = export_dir(ckpt_dir) / EXPORT_JSON
    if not path.is_file():
        return None, f"no {EXPORT_DIR}/{EXPORT_JSON} yet"
    try:
        record = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        return None, f"{path}: unreadable ({exc})"
    if record.get("format") != EXPORT_FORMAT or record.get("version") != EXPORT_VERSION:
        return None, f"{path}: format {record.get('format')!r} v{record.get('version')} is not this code's"
    digest = weights_sha256(weights_path)
    if record.get("weights_sha256") != digest:
        return None, f"{path}: made from other weights (sha256 {str(record.get('weights_sha256'))[:12]}..., " \
                     f"{weights_path.name} is {digest[:12]}...)"
    for name in record.get("files", []):
        graph = export_dir(ckpt_dir) / name
        if not graph.is_file():
            return None, f"{path}: lists {name}, which is missing"
        if graph_digest(graph) != digest:
            return None, f"{graph}: made from other weights than {weights_path.name} (its {HASH_KEY} differs)"
    return record, ""


def build_export(model: PolicyModel, meta: dict, state_norm, low_norm, weights_digest: str,
                 config: ExportConfig | None = None, data_path: str | None = None,
                 threads: int | None = None) -> tuple[dict, dict[str, bytes]]:
    """Calibrate, quantize and gate; -> (record, {file name: graph bytes}). Raises ExportError."""
    import onnx
    import onnxruntime

    from tp_policy_node.policy.runtime import OnnxImageEncoder, OnnxUnetBody

    cfg = config or ExportConfig()
    cfg.validate()
    start = time.perf_counter()
    model = model.eval()
    train_set, valid_set, provenance = dataset_windows(meta, model, state_norm, low_norm, data_path)
    rng = np.random.default_rng(cfg.seed)
    calib = train_set.batch(_pick(len(train_set), cfg.calib_windows, rng))
    gate = valid_set.batch(_pick(len(valid_set), cfg.gate_windows, rng))
    body_feeds, image_feeds = calibration_inputs(model, calib)
    horizon = model.horizon
    files: dict[str, bytes] = {}
    with tempfile.TemporaryDirectory(prefix="tp_quant_") as tmp:
        files[BODY_INT8] = quantize_graph(unet_body_onnx(model.net, horizon), body_feeds, Path(tmp), cfg.reduce_range)
        enc = model.encoder
        if cfg.quantize_encoder:
            for cam in enc.cameras:
                fp32 = image_encoder_onnx(enc.image_encoders[cam], enc.crop_hw[cam])
                files[encoder_file(cam)] = quantize_graph(fp32, image_feeds[cam], Path(tmp), cfg.reduce_range)
    body = OnnxUnetBody(model.net, horizon, threads, model_bytes=files[BODY_INT8])
    encoders_int8 = {cam: OnnxImageEncoder(model.encoder.image_encoders[cam], model.encoder.crop_hw[cam], threads,
                                           model_bytes=files[encoder_file(cam)])
                     for cam in model.encoder.cameras if encoder_file(cam) in files}
    cond_fp32 = encode_windows(model, gate)
    cond_int8 = encode_windows(model, gate, encoders_int8) if encoders_int8 else None
    reference = {n: sample_chunks(model, gate, n, cfg.seed, cond=cond_fp32) for n in GATE_NFE}
    # Fastest first: the U-Net is ~80 % of the paper preset's step, the encoders ~20 % (docs/benchmarks.md).
    candidates = []
    if encoders_int8:
        candidates.append(("int8 U-Net + int8 encoders", {"unet": "int8", "encoders": "int8"}, body, cond_int8))
    candidates.append(("int8 U-Net + fp32 encoders", {"unet": "int8", "encoders": "fp32"}, body, cond_fp32))
    if encoders_int8:
        candidates.append(("fp32 U-Net + int8 encoders", {"unet": "fp32", "encoders": "int8"}, None, cond_int8))
    gates, selected = [], None
    for label, parts, cand_body, cand_cond in candidates:
        got = {n: sample_chunks(model, gate, n, cfg.seed, body=cand_body, cond=cand_cond) for n in GATE_NFE}
        result = {"candidate": label, "parts": parts, **chunk_gate(reference, got, cfg.gate_fraction)}
        gates.append(result)
        if result["passed"]:
            selected = parts
            break
    if selected is None:
        files = {}
        reason = "; ".join(f"{g['candidate']}: 95th-percentile error {g['worst_p95']:.4f} > {cfg.gate_fraction}"
                           for g in gates)
    else:
        keep = ({BODY_INT8} if selected["unet"] == "int8" else set()) | (
            {encoder_file(c) for c in model.encoder.cameras} if selected["encoders"] == "int8" else set())
        files = {k: stamp_graph(v, weights_digest) for k, v in files.items() if k in keep}
        reason = ""
    record = {
        "format": EXPORT_FORMAT,
        "version": EXPORT_VERSION,
        "weights_sha256": weights_digest,
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "versions": {"onnx": onnx.__version__, "onnxruntime": onnxruntime.__version__, "torch": torch.__version__},
        "quantization": {"tool": "onnxruntime.quantization.quantize_static", "format": "QDQ",
                         "weights": "int8 symmetric per output channel" + (", 7-bit range" if cfg.reduce_range
                                                                            else ""),
                         "activations": "uint8 per tensor, min/max calibrated", "reduce_range": cfg.reduce_range},
        "calibration": {**provenance, "calib_windows": len(calib["x0"]), "gate_windows": len(gate["x0"]),
                        "body_feeds": len(body_feeds), "nfe": list(CALIBRATION_NFE), "seed": cfg.seed},
        "gate": {"nfe": list(GATE_NFE), "fraction": cfg.gate_fraction, "percentile": GATE_PERCENTILE,
                 "candidates": gates},
        "int8": {"passed": selected is not None, "parts": selected, "reason": reason},
        "files": sorted(files),
        "build_s": round(time.perf_counter() - start, 2),
    }
    return record, files


def write_export(ckpt_dir: Path, record: dict, files: dict[str, bytes]) -> Path:
    """Write `<ckpt>/export/` atomically (a temporary folder beside it, renamed into place)."""
    target = export_dir(ckpt_dir)
    tmp = Path(tempfile.mkdtemp(prefix=f".{EXPORT_DIR}.", suffix=".partial", dir=ckpt_dir))
    try:
        for name, data in files.items():
            (tmp / name).write_bytes(data)
        (tmp / EXPORT_JSON).write_text(json.dumps(record, indent=2) + "\n")
        publish_dir(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target


def load_int8_graphs(ckpt_dir: Path, record: dict) -> dict[str, bytes]:
    return {name: (export_dir(ckpt_dir) / name).read_bytes() for name in record.get("files", [])}


def resolve_int8(ckpt_dir: Path, weights: Path, model: PolicyModel, meta: dict, state_norm, low_norm,
                 threads: int | None = None, data_path: str | None = None,
                 config: ExportConfig | None = None) -> tuple[dict[str, bytes] | None, str]:
    """The int8 graphs to run (None: run fp32) and why, building and writing the export when it is not current."""
    record, why = read_export(ckpt_dir, weights)
    files = None
    if record is None:
        try:
            record, files = build_export(model, meta, state_norm, low_norm, weights_sha256(weights), config,
                                         data_path, threads)
        except Exception as exc:  # noqa: BLE001 - any failure of the export means fp32, said with its reason
            return None, f"the int8 export could not be built ({why}): {type(exc).__name__}: {exc}"
        try:
            write_export(ckpt_dir, record, files)
        except OSError as exc:  # a read-only checkpoint folder: the graphs are used from memory this time
            log.warning("%s: int8 export not saved (%s); it is rebuilt at the next load", ckpt_dir, exc)
    if not record["int8"]["passed"]:
        return None, f"int8 failed the accuracy gate: {record['int8']['reason']}"
    parts = record["int8"]["parts"]
    worst = next(g["worst_p95"] for g in record["gate"]["candidates"] if g["passed"])
    reason = (f"{parts['unet']} U-Net, {parts['encoders']} encoders: gate passed (worst 95th-percentile error "
              f"{worst:.4f} <= {record['gate']['fraction']} at NFE {', '.join(map(str, GATE_NFE))})")
    return (files if files is not None else load_int8_graphs(ckpt_dir, record)), reason

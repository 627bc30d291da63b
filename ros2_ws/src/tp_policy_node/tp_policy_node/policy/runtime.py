"""Inference accelerators for the policy step, all exact up to float rounding (measured: tools/bench_policy.py).

- `FrameFeatureCache`: the image encoder embeds every frame on its own, so a frame seen at the previous tick
  (the observation window slides by one frame per tick) need not be encoded again. Frames are keyed by a hash of
  their bytes, so a reused feature is the feature of bit-identical pixels (computed in a batch of another size,
so equal up to the convolution kernels' rounding, ~1e-7).
- `OnnxUnetBody` / `OnnxImageEncoder`: the U-Net's convolutional body and the per-camera ResNets exported to
  ONNX (in memory, at load) and run by ONNX Runtime, which pre-packs the convolution weights once (PyTorch's
  eager CPU convolution re-lays them out on every call at batch 1).
"""

from __future__ import annotations

import hashlib
import io
import os
import warnings
from collections import OrderedDict

import numpy as np
import torch
from torch import nn

from tp_policy_node.models.unet1d import ConditionalUnet1D


class FrameFeatureCache:
    """Per-camera LRU of frame digest -> feature (feature_dim,) tensor."""

    def __init__(self, capacity_per_camera: int = 8):
        self.capacity = capacity_per_camera
        self._store: dict[str, OrderedDict] = {}
        self.hits = 0
        self.misses = 0

    @staticmethod
    def digest(frame: np.ndarray) -> bytes:
        return hashlib.blake2b(np.ascontiguousarray(frame).data, digest_size=16).digest()

    def get(self, cam: str, key: bytes) -> torch.Tensor | None:
        store = self._store.get(cam)
        if store is None or key not in store:
            self.misses += 1
            return None
        store.move_to_end(key)
        self.hits += 1
        return store[key]

    def put(self, cam: str, key: bytes, feature: torch.Tensor) -> None:
        store = self._store.setdefault(cam, OrderedDict())
        store[key] = feature
        store.move_to_end(key)
        while len(store) > self.capacity:
            store.popitem(last=False)

    def clear(self) -> None:
        self._store.clear()


SPIN = os.environ.get("TP_ORT_SPIN", "0") == "1"


def _session(model_bytes: bytes, threads: int | None):
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.intra_op_num_threads = threads or torch.get_num_threads()
    options.inter_op_num_threads = 1
    # ONNX Runtime's idle workers spin by default; between two runs the policy's torch ops then compete with
    # them for the same cores (measured: 60 ms instead of 1 ms for the FiLM terms on 2 cores).
    options.add_session_config_entry("session.intra_op.allow_spinning", "1" if SPIN else "0")
    return ort.InferenceSession(model_bytes, options, providers=["CPUExecutionProvider"])


def _export(module: nn.Module, args: tuple, names: list[str], dynamic: dict | None = None) -> bytes:
    buffer = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer warnings about shape checks that are constant at export
        torch.onnx.export(module, args, buffer, input_names=names, output_names=["out"], dynamo=False,
                          opset_version=17, dynamic_axes=dynamic)
    return buffer.getvalue()


class _Body(nn.Module):
    def __init__(self, net: ConditionalUnet1D, source: bool):
        super().__init__()
        self.net, self.source = net, source
        self.sizes = [b.film_time.out_features for b in net.film_blocks()]

    def forward(self, x, *rest):
        src, film = (rest[0], rest[1]) if self.source else (None, rest[0])
        return self.net.forward_with_film(x, src, list(torch.split(film, self.sizes, dim=1)))


def unet_body_onnx(net: ConditionalUnet1D, horizon: int) -> bytes:
    """The U-Net's convolutional body as ONNX: inputs x (B, H, D), [source (B, H, D),] film (B, sum 2C); any B."""
    body = _Body(net, net.source_dim > 0).eval()
    x = torch.zeros(2, horizon, net.sample_dim)
    film = torch.zeros(2, sum(body.sizes))
    args = (x, torch.zeros(2, horizon, net.source_dim), film) if body.source else (x, film)
    names = ["x", "source", "film"] if body.source else ["x", "film"]
    return _export(body, args, names, {n: {0: "b"} for n in [*names, "out"]})


def image_encoder_onnx(encoder: nn.Module, crop_hw: tuple[int, int]) -> bytes:
    """A camera's ResNet as ONNX: (N, 3, h, w) float crops in [0, 1] -> (N, feature_dim); any N."""
    return _export(encoder.eval(), (torch.zeros(2, 3, *crop_hw),), ["image"], {"image": {0: "n"}, "out": {0: "n"}})


class OnnxUnetBody:
    """Drop-in for ConditionalUnet1D.forward_with_film at a fixed chunk length: the fp32 graph exported at
    construction, or `model_bytes` (e.g. the int8 graph of policy/export.py)."""

    def __init__(self, net: ConditionalUnet1D, horizon: int, threads: int | None = None,
                 model_bytes: bytes | None = None):
        self.net = net
        self.uses_source = net.source_dim > 0
        self.session = _session(model_bytes or unet_body_onnx(net, horizon), threads)

    def __call__(self, x: torch.Tensor, source: torch.Tensor | None, film: list[torch.Tensor]) -> torch.Tensor:
        flat = torch.cat([f.expand(x.shape[0], -1) for f in film], dim=1)
        feeds = {"x": x.detach().float().numpy(), "film": flat.detach().float().numpy()}
        if self.uses_source:
            feeds["source"] = source.detach().float().numpy()
        return torch.from_numpy(self.session.run(None, feeds)[0])


class OnnxImageEncoder:
    """Drop-in for a camera's ResNetImageEncoder on (N, 3, h, w) float crops, any N (fp32 graph exported at
    construction, or `model_bytes`)."""

    def __init__(self, encoder: nn.Module, crop_hw: tuple[int, int], threads: int | None = None,
                 model_bytes: bytes | None = None):
        self.session = _session(model_bytes or image_encoder_onnx(encoder, crop_hw), threads)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self.session.run(None, {"image": x.detach().float().contiguous().numpy()})[0])

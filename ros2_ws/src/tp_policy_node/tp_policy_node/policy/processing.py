"""Pre- and post-processing between raw arrays and the network's tensors (LeRobot's processor split).

The same functions serve training (data/sequence_dataset.py) and inference (policy/policy.py), so the network
sees identically prepared inputs in both: states normalized by the shared state normalizer, low-dim
conditioning by its own normalizer, images resized with OpenCV's area interpolation to the encoder's input size
and kept uint8 until the encoder.
"""

from __future__ import annotations

import numpy as np
import torch

from tp_policy_node.data.images import resize_frames
from tp_policy_node.data.layout import DataLayout
from tp_policy_node.data.normalizer import Normalizer
from tp_policy_node.data.observation import Observation
from tp_policy_node.policy.config import EncoderConfig


def _check_camera_names(layout: DataLayout, encoder: EncoderConfig) -> None:
    unknown = sorted(set(encoder.cameras) - {c.name for c in layout.cameras})
    if unknown:
        raise ValueError(f"policy.encoder.cameras names {unknown}, which the policy's cameras "
                         f"{[c.name for c in layout.cameras]} do not include")


def encoder_image_size(layout: DataLayout, encoder: EncoderConfig) -> dict[str, tuple[int, int]]:
    """The (h, w) each camera's frames have when they reach the encoder: the camera's own `resize`
    (`encoder.cameras`), else the encoder's, else as stored."""
    _check_camera_names(layout, encoder)
    sizes = {}
    for c in layout.cameras:
        own = encoder.cameras.get(c.name)
        resize = own.resize if own is not None and own.resize else encoder.resize
        sizes[c.name] = tuple(resize) if resize else (c.height, c.width)
    return sizes


def encoder_crop_size(layout: DataLayout, encoder: EncoderConfig) -> dict[str, tuple[int, int] | None]:
    """The (h, w) of each camera's random (training) / centre (inference) crop, or None for no crop: a camera
    listed in `encoder.cameras` has its own (None there = no crop), the others the encoder's."""
    _check_camera_names(layout, encoder)
    crops = {}
    for c in layout.cameras:
        own = encoder.cameras.get(c.name)
        crop = own.crop if own is not None else encoder.crop
        crops[c.name] = tuple(crop) if crop else None
    return crops


def check_observation(obs: Observation, layout: DataLayout) -> None:
    """Refuse an observation that does not fit the policy, naming what is wrong (NaN/Inf included)."""
    w = layout.windows
    where = f"observation at t={obs.stamp_s:.3f} s"
    sh = np.shape(obs.state_history)
    if sh != (w.horizon, layout.state_dim):
        raise ValueError(
            f"{where}: state_history has shape {sh}, the policy needs (H, D) = ({w.horizon}, {layout.state_dim}) "
            f"for state columns {list(layout.state_names)}"
        )
    ld = np.shape(obs.low_dim)
    if layout.low_dim_dim and ld != (w.obs_window, layout.low_dim_dim):
        raise ValueError(
            f"{where}: low_dim has shape {ld}, the policy needs (To, L) = ({w.obs_window}, {layout.low_dim_dim})"
        )
    extra = sorted(set(obs.images) - {cam.name for cam in layout.cameras})
    if extra:
        raise ValueError(f"{where}: cameras {extra} are not the policy's (it reads {[c.name for c in layout.cameras]}):"
                         " a misspelled or another cell's camera")
    for cam in layout.cameras:
        if cam.name not in obs.images:
            raise ValueError(f"{where}: camera {cam.name!r} is missing (got {sorted(obs.images)})")
        img = np.asarray(obs.images[cam.name])
        want = (w.obs_window, cam.height, cam.width, 3)
        if img.shape != want or img.dtype != np.uint8:
            raise ValueError(
                f"{where}: camera {cam.name!r} images are {img.shape} {img.dtype}, the policy needs {want} uint8"
            )
    obs.check_finite()
    if not np.isfinite(obs.stamp_s):
        raise ValueError(f"observation stamp {obs.stamp_s} is not finite")


def observation_batch(
    obs: Observation,
    layout: DataLayout,
    state_norm: Normalizer,
    low_dim_norm: Normalizer,
    encoder: EncoderConfig,
    device: torch.device | str = "cpu",
) -> dict:
    """One checked Observation -> a batch of one (the keys WindowDataset.batch produces, minus x1)."""
    check_observation(obs, layout)
    sizes = encoder_image_size(layout, encoder)
    x0 = state_norm.normalize(np.asarray(obs.state_history, dtype=np.float64)).astype(np.float32)
    batch = {"x0": torch.from_numpy(x0)[None].to(device)}
    if layout.low_dim_dim:
        low = low_dim_norm.normalize(np.asarray(obs.low_dim, dtype=np.float64)).astype(np.float32)
        batch["low_dim"] = torch.from_numpy(low)[None].to(device)
    else:
        batch["low_dim"] = None
    batch["images"] = {
        cam.name: torch.from_numpy(resize_frames(obs.images[cam.name], sizes[cam.name]))[None].to(device)
        for cam in layout.cameras
    }
    return batch


def chunk_positions(
    x1_normalized: torch.Tensor, state_norm: Normalizer, clamp_margin: float | None = None, snap: bool = False
) -> np.ndarray:
    """Network output (H, D) normalized -> joint-space chunk (H, D) float64 in the state's units, clamped to the
    training data's range widened by `clamp_margin` x that range per dimension (None: not clamped), and with
    `snap` every discrete dimension on its nearest level (`snap_to_levels`)."""
    chunk = state_norm.unnormalize(x1_normalized.detach().to("cpu", torch.float64).numpy())
    chunk = clamp_to_range(chunk, state_norm, clamp_margin)
    return snap_to_levels(chunk, state_norm) if snap else chunk


def snap_to_levels(chunk: np.ndarray, state_norm: Normalizer) -> np.ndarray:
    """Every value of a discrete dimension (one the demos only ever gave a few values) moved to the nearest of them.

    The hand's command is a button (open -1.5, stop 0, close 1.2 rad/s in the simulated demos); where the demos
    differ in when it was pressed, a generated chunk can hold a blend (0.4 rad/s: one Euler step from the source
    returns the conditional mean), a command no operator gave: the fingers then close a third as fast as taught,
    and the arm lifts before the grasp holds. Snapping decides for the nearer level, as policies with a binary
    gripper threshold their gripper action. Dimensions with many values (the joints) are left alone."""
    if state_norm.levels is None:
        return chunk
    out = np.array(chunk, dtype=np.float64, copy=True)
    for d, levels in enumerate(state_norm.levels):
        if levels is None:
            continue
        values = np.asarray(levels)
        out[..., d] = values[np.abs(out[..., d, None] - values).argmin(axis=-1)]
    return out


def clamp_to_range(chunk: np.ndarray, state_norm: Normalizer, margin: float | None) -> np.ndarray:
    """Clamp every row to [low - margin (high - low), high + margin (high - low)] of the training states.

    A learned chunk that leaves the demos' range extrapolates: measured on `place`, a policy asked for wam_j6 at
    -1.7..-1.9 rad where the demos never went below -1.48 (its limit is -1.60); the bridge rightly refused those
    chunks and held the arm, and the policy, seeing itself held, kept asking: 23 % of its chunks refused. The
    demos' range is what the policy knows; beyond it nothing it outputs is learned."""
    if margin is None or state_norm.low is None:
        return chunk
    width = state_norm.high - state_norm.low
    return np.clip(chunk, state_norm.low - margin * width, state_norm.high + margin * width)

"""The observation encoder: one image encoder per camera (a ResNet-18 or a shallow keypoint trunk, both GroupNorm
and a spatial softmax) + low-dim features.

Input per step: images {camera: (B, To, h, w, 3) uint8} at the encoder's input size (the dataset and the policy
resize with the same function, policy/processing.py), the low-dim window (B, To, L) normalized, and optionally
the last S normalized states (B, S, D) for baselines that condition on the history. Output: one flat
conditioning vector c = concat over the To frames of [camera features..., low-dim] (+ states), as Diffusion
Policy flattens its observation features over time; optionally (`cond_hidden`) an MLP maps that vector to the
FiLM input, as a state-only FiLM-MLP passes its low-dim observation through an encoder first. Random crop in
training (offsets drawn by the trainer, so DDP ranks and resumed runs crop alike), centre crop at inference.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from tp_policy_node.models.conv_keypoints import ConvKeypointEncoder
from tp_policy_node.models.resnet import ResNetImageEncoder


class ObservationEncoder(nn.Module):
    def __init__(
        self,
        cameras: Sequence[str],
        image_hw: dict[str, tuple[int, int]],
        crop_hw: tuple[int, int] | dict[str, tuple[int, int] | None] | None,
        obs_window: int,
        low_dim: int,
        state_cond_dim: int = 0,
        width: int = 64,
        stages: int = 4,
        num_keypoints: int = 32,
        feature_dim: int = 64,
        cond_hidden: Sequence[int] = (),
        trunk: str = "resnet18",
        conv_channels: Sequence[int] = (16, 32, 32),
        conv_strides: Sequence[int] = (2, 1, 1),
        shift_px: int = 0,
        camera_dropout: float = 0.0,
    ):
        super().__init__()
        self.cameras = tuple(cameras)
        self.image_hw = {cam: tuple(image_hw[cam]) for cam in self.cameras}
        crops = crop_hw if isinstance(crop_hw, dict) else {cam: crop_hw for cam in self.cameras}
        self.crop_hw = {cam: tuple(crops.get(cam) or self.image_hw[cam]) for cam in self.cameras}
        for cam in self.cameras:
            (h, w), (ch, cw) = self.image_hw[cam], self.crop_hw[cam]
            if ch > h or cw > w:
                raise ValueError(f"encoder crop {ch}x{cw} is larger than camera {cam!r}'s input images {h}x{w}")
        self.shift_px = int(shift_px)
        self.camera_dropout = float(camera_dropout)
        self.obs_window = obs_window
        self.low_dim = low_dim
        self.state_cond_dim = state_cond_dim
        def image_encoder() -> nn.Module:
            if trunk == "conv":
                return ConvKeypointEncoder(conv_channels, conv_strides, num_keypoints, feature_dim)
            if trunk == "resnet18":
                return ResNetImageEncoder(width, stages, num_keypoints, feature_dim)
            raise ValueError(f"unknown image trunk {trunk!r} (resnet18 | conv)")

        self.image_encoders = nn.ModuleDict({cam: image_encoder() for cam in self.cameras})
        self.feature_dim = feature_dim
        self.raw_dim = obs_window * (len(self.cameras) * feature_dim + low_dim) + state_cond_dim
        layers: list[nn.Module] = []
        width = self.raw_dim
        for hidden in cond_hidden if self.raw_dim else ():
            layers += [nn.Linear(width, hidden), nn.LayerNorm(hidden), nn.Mish()]
            width = hidden
        self.cond_mlp = nn.Sequential(*layers) if layers else None
        self.out_dim = width

    def crop_range(self, cam: str) -> tuple[int, int]:
        """Largest valid crop offset (rows, cols) of a camera (in the frame padded by `shift_px`)."""
        (h, w), (ch, cw) = self.image_hw[cam], self.crop_hw[cam]
        return h - ch + 2 * self.shift_px, w - cw + 2 * self.shift_px

    def _crop(self, cam: str, frames: torch.Tensor, offsets: torch.Tensor | None) -> torch.Tensor:
        """frames (B, To, 3, h, w) -> (B, To, 3, ch, cw); offsets (B, 2) or None for the centre crop. Under a
        random shift (DrQ, Yarats et al. 2021) training frames are first padded by `shift_px` (edge pixels
        repeated), so a crop of the whole frame's size moves it by up to `shift_px`; inference takes the centre
        crop of the unpadded frame."""
        ch, cw = self.crop_hw[cam]
        h, w = frames.shape[-2:]
        if offsets is None:
            top, left = (h - ch) // 2, (w - cw) // 2
            return frames[..., top : top + ch, left : left + cw]
        if self.shift_px:
            b, t = frames.shape[:2]
            frames = F.pad(frames.reshape(b * t, *frames.shape[2:]), (self.shift_px,) * 4, mode="replicate")
            frames = frames.reshape(b, t, *frames.shape[1:])
        corners = offsets.to("cpu").tolist()  # one transfer, not one per sample on a GPU
        rows = [frames[b, :, :, y : y + ch, x : x + cw] for b, (y, x) in enumerate(corners)]
        return torch.stack(rows)

    def prepare_frames(self, cam: str, frames: torch.Tensor, offsets: torch.Tensor | None = None) -> torch.Tensor:
        """uint8 frames (B, To, h, w, 3) -> cropped float (B * To, 3, ch, cw) in [0, 1], the ResNet's input."""
        if tuple(frames.shape[2:4]) != self.image_hw[cam]:
            raise ValueError(f"camera {cam!r}: encoder expects {self.image_hw[cam]} images, got {tuple(frames.shape)}")
        dtype = next(self.parameters()).dtype
        x = frames.permute(0, 1, 4, 2, 3).to(dtype) / 255.0
        x = self._crop(cam, x, offsets)
        return x.reshape(-1, *x.shape[2:])

    def camera_features(self, images: dict[str, torch.Tensor], crop_offsets: torch.Tensor | None = None) -> dict:
        """Per-camera, per-frame features {camera: (B, To, feature_dim)}; each frame is encoded on its own."""
        feats = {}
        for i, cam in enumerate(self.cameras):
            if cam not in images:
                raise ValueError(f"observation encoder: camera {cam!r} missing (got {sorted(images)})")
            frames = images[cam]
            x = self.prepare_frames(cam, frames, None if crop_offsets is None else crop_offsets[:, i])
            feats[cam] = self.image_encoders[cam](x).reshape(frames.shape[0], frames.shape[1], -1)
        return feats

    def _dropped(self, features: torch.Tensor) -> torch.Tensor:
        """Modality dropout (training only): a sample's features of this camera (B, To, F), all its frames, are
        zeroed with probability `camera_dropout`; not rescaled: zero means "this view is missing"."""
        if not (self.training and self.camera_dropout > 0):
            return features
        keep = torch.rand(features.shape[0], 1, 1, device=features.device) >= self.camera_dropout
        return features * keep.to(features.dtype)

    def assemble(
        self, features: dict[str, torch.Tensor], low_dim: torch.Tensor | None, state_cond: torch.Tensor | None
    ) -> torch.Tensor | None:
        """The conditioning vector from per-frame camera features, the low-dim window and the newest states."""
        if self.out_dim == 0:
            return None
        parts = [self._dropped(features[cam]) for cam in self.cameras]
        if self.low_dim:
            parts.append(low_dim)
        cond = []
        if parts:
            cond.append(torch.cat(parts, dim=-1).reshape(parts[0].shape[0], -1))
        if self.state_cond_dim:
            cond.append(state_cond.reshape(state_cond.shape[0], -1))
        vector = torch.cat(cond, dim=-1)
        return vector if self.cond_mlp is None else self.cond_mlp(vector)

    def forward(
        self,
        images: dict[str, torch.Tensor],
        low_dim: torch.Tensor | None,
        state_cond: torch.Tensor | None = None,
        crop_offsets: torch.Tensor | None = None,
    ) -> torch.Tensor | None:
        """-> (B, out_dim), or None when there is nothing to condition on."""
        if self.out_dim == 0:
            return None
        return self.assemble(self.camera_features(images, crop_offsets), low_dim, state_cond)

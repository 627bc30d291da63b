"""Training windows held in memory, gathered into batches with vectorized indexing.

`WindowDataset` precomputes, for every sample tick of every demo (data/windows.py), the global row indices of
its source, target and observation windows into concatenated per-dataset arrays: normalized states (float32),
normalized low-dim conditioning, and images already resized to the encoder's input size (uint8). A batch is
then a handful of fancy-indexing operations, cheap enough for the training loop's main thread on 2 cores.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from tp_policy_node.data.dataset_file import DemoArrays
from tp_policy_node.data.images import resize_frames
from tp_policy_node.data.layout import DataLayout
from tp_policy_node.data.normalizer import Normalizer
from tp_policy_node.data.windows import (
    demo_low_dim,
    demo_state,
    obs_indices,
    sample_ticks,
    source_indices,
    target_indices,
)


class WindowDataset:
    def __init__(
        self,
        demos: Sequence[DemoArrays],
        layout: DataLayout,
        state_norm: Normalizer,
        low_dim_norm: Normalizer,
        image_sizes: dict[str, tuple[int, int]] | None = None,
    ):
        if not demos:
            raise ValueError("WindowDataset needs at least one demo")
        w = layout.windows
        self.layout = layout
        states, lows, src, tgt, obs, ticks = [], [], [], [], [], []
        images: dict[str, list[np.ndarray]] = {c.name: [] for c in layout.cameras}
        offset = 0
        for di, demo in enumerate(demos):
            n = len(demo)
            states.append(state_norm.normalize(demo_state(demo, layout)).astype(np.float32))
            lows.append(low_dim_norm.normalize(demo_low_dim(demo, layout)).astype(np.float32))
            for cam in layout.cameras:
                if cam.obs_key not in demo.obs:
                    raise ValueError(f"{demo.name} has no image stream {cam.obs_key!r} (camera {cam.name!r})")
                frames = demo.obs[cam.obs_key]
                if frames.shape[1:] != (cam.height, cam.width, 3):
                    raise ValueError(
                        f"{demo.name}: {cam.obs_key} frames are {frames.shape[1:]}, expected "
                        f"({cam.height}, {cam.width}, 3) from the layout"
                    )
                size = (image_sizes or {}).get(cam.name, (cam.height, cam.width))
                images[cam.name].append(resize_frames(frames, size))
            for t in sample_ticks(n, w):
                src.append(source_indices(int(t), n, w) + offset)
                tgt.append(target_indices(int(t), n, w) + offset)
                obs.append(obs_indices(int(t), n, w) + offset)
                ticks.append((di, int(t)))
            offset += n
        if not ticks:
            raise ValueError(
                f"no training windows: every demo is shorter than the windows allow (H = {w.horizon}, "
                f"d = {w.shift}, max_pad_before = {w.max_pad_before}, max_pad_after = {w.max_pad_after})"
            )
        self.states = np.concatenate(states)
        self.low_dim = np.concatenate(lows)
        self.images = {cam: np.concatenate(frames) for cam, frames in images.items()}
        self.src_idx = np.stack(src)
        self.tgt_idx = np.stack(tgt)
        self.obs_idx = np.stack(obs)
        self.ticks = np.asarray(ticks, dtype=np.int64)  # (N, 2): demo position, tick
        self.demo_names = [d.name for d in demos]

    def __len__(self) -> int:
        return len(self.src_idx)

    def batch(self, positions: np.ndarray, device: torch.device | str = "cpu") -> dict:
        """Samples at `positions` -> {x0 (B,H,D), x1 (B,H,D), low_dim (B,To,L) | None, images {cam: (B,To,h,w,3)}}."""
        positions = np.asarray(positions, dtype=np.int64)
        out = {
            "x0": torch.from_numpy(self.states[self.src_idx[positions]]).to(device),
            "x1": torch.from_numpy(self.states[self.tgt_idx[positions]]).to(device),
            "low_dim": (
                torch.from_numpy(self.low_dim[self.obs_idx[positions]]).to(device) if self.layout.low_dim_dim else None
            ),
            "images": {
                cam: torch.from_numpy(arr[self.obs_idx[positions]]).to(device) for cam, arr in self.images.items()
            },
        }
        return out

    def still_windows(self, threshold: float) -> np.ndarray:
        """(N,) bool: windows whose whole future stays within `threshold` (normalized units, every dimension,
        hand commands included) of the newest known state: a still history followed by a still future."""
        o = self.layout.windows.overlap
        newest = self.states[self.src_idx[:, -1]][:, None, :]
        future = self.states[self.tgt_idx[:, o:]]
        return np.abs(future - newest).max(axis=(1, 2)) < threshold

    def keep_only(self, keep: np.ndarray) -> None:
        """Drop the windows where `keep` (N,) is False (the arrays they index stay: other windows share rows)."""
        keep = np.asarray(keep, dtype=bool)
        if keep.shape != (len(self),) or not keep.any():
            raise ValueError(f"keep mask of shape {keep.shape} for {len(self)} windows keeps nothing or mismatches")
        self.src_idx, self.tgt_idx, self.obs_idx = self.src_idx[keep], self.tgt_idx[keep], self.obs_idx[keep]
        self.ticks = self.ticks[keep]

    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """All (x0, x1) pairs, normalized: (N, H, D) each (static coupling cost)."""
        return self.states[self.src_idx], self.states[self.tgt_idx]

"""Image resizing shared by the training windows and the live policy (no train/serve skew)."""

from __future__ import annotations

import cv2
import numpy as np


def resize_frames(frames: np.ndarray, size_hw: tuple[int, int]) -> np.ndarray:
    """(N, h, w, 3) uint8 -> (N, H', W', 3) uint8 with area interpolation (a no-op at the same size)."""
    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"images must be (N, h, w, 3) uint8, got {frames.shape} {frames.dtype}")
    h, w = size_hw
    if frames.shape[1:3] == (h, w):
        return np.ascontiguousarray(frames)
    out = np.empty((frames.shape[0], h, w, 3), dtype=np.uint8)
    for i, frame in enumerate(frames):
        out[i] = cv2.resize(frame, (w, h), interpolation=cv2.INTER_AREA)
    return out

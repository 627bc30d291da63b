"""Camera output of evaluation episodes: mp4 videos (OpenCV) and frames kept for a report's contact sheet.

`FrameRecorder` is a lockstep observer that renders the cameras itself from the runner's snapshots (at the
cameras' own rates), so recording never changes what the policy sees. Videos show all cameras side by side at
native size, subsampled to `fps`, with the simulated time and the task phase written in a corner; the file is
written under a temporary name and renamed when complete.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from tp_wam_bridge.sim.lockstep import RunObserver
from tp_wam_bridge.sim.render import RenderSnapshot


class VideoError(RuntimeError):
    pass


class Mp4Writer:
    """Frames (uint8 RGB, one size) -> an mp4 file (codec mp4v), atomically."""

    def __init__(self, path: str | os.PathLike, fps: float):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix or '.mp4'}")
        self.fps = float(fps)
        self._writer: cv2.VideoWriter | None = None
        self._size: tuple[int, int] | None = None
        self.frames = 0

    def write(self, rgb: np.ndarray) -> None:
        h, w = rgb.shape[:2]
        if self._writer is None:
            self._size = (w, h)
            self._writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
            if not self._writer.isOpened():
                raise VideoError(f"OpenCV cannot write mp4 video {self._tmp} (no mp4v encoder in this build?)")
        if (w, h) != self._size:
            raise VideoError(f"{self.path}: frame size {(w, h)} differs from the first frame's {self._size}")
        self._writer.write(cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self) -> Path | None:
        if self._writer is None:
            return None
        self._writer.release()
        self._writer = None
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        self._tmp.unlink(missing_ok=True)


def side_by_side(frames: list[np.ndarray]) -> np.ndarray:
    """Frames of possibly different heights, left to right, padded to the tallest with black."""
    h = max(f.shape[0] for f in frames)
    padded = [np.pad(f, ((0, h - f.shape[0]), (0, 0), (0, 0))) for f in frames]
    return np.concatenate(padded, axis=1)


def label(rgb: np.ndarray, text: str) -> np.ndarray:
    out = np.ascontiguousarray(rgb).copy()
    cv2.putText(out, text, (6, out.shape[0] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (6, out.shape[0] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out


class FrameRecorder(RunObserver):
    """Renders every camera for a video and/or keeps the frames nearest to chosen times (contact sheet)."""

    wants_snapshots = True

    def __init__(self, cell, video_path: str | os.PathLike | None = None, fps: float = 15.0,
                 keep_times_s: tuple[float, ...] = (), status=None):
        self.cell = cell
        self.cameras = [c.name for c in cell.spec.cameras]
        self.writer = Mp4Writer(video_path, fps) if video_path is not None else None
        self.period_s = 1.0 / fps
        self._next_video_s = -np.inf
        self._keep = sorted(keep_times_s)
        self.kept: list[tuple[float, dict[str, np.ndarray]]] = []  # (t, {camera: rgb})
        self.status = status  # () -> short text for the video's corner (e.g. the task phase)

    def on_frame(self, cameras: list[str], t_s: float, snapshot: RenderSnapshot) -> None:
        video_due = self.writer is not None and t_s >= self._next_video_s - 1e-9
        keep_due = bool(self._keep) and t_s >= self._keep[0] - 1e-9
        if not (video_due or keep_due) or set(cameras) != set(self.cameras):
            return
        frames = {name: self.cell.render(name, snapshot) for name in self.cameras}
        if video_due:
            self._next_video_s = t_s + self.period_s
            text = f"t={t_s:5.2f}s" + (f"  {self.status()}" if self.status else "")
            self.writer.write(label(side_by_side([frames[n] for n in self.cameras]), text))
        if keep_due:
            while self._keep and t_s >= self._keep[0] - 1e-9:
                self._keep.pop(0)
            self.kept.append((t_s, frames))

    def close(self) -> Path | None:
        return self.writer.close() if self.writer is not None else None

    def abort(self) -> None:
        if self.writer is not None:
            self.writer.abort()


def contact_sheet(kept: list[tuple[float, dict[str, np.ndarray]]], title: str = "", width_px: int = 200) -> np.ndarray:
    """Kept frames as one image: a column per time, a row per camera, each frame labelled with its time."""
    if not kept:
        raise ValueError("no frames to put on a contact sheet")
    cameras = list(kept[0][1])
    rows = []
    for cam in cameras:
        tiles = []
        for t, frames in kept:
            rgb = frames[cam]
            h = int(round(rgb.shape[0] * width_px / rgb.shape[1]))
            tile = cv2.resize(rgb, (width_px, h), interpolation=cv2.INTER_AREA)
            tiles.append(label(tile, f"{cam} t={t:.1f}s"))
        rows.append(side_by_side(tiles))
    sheet = np.concatenate(rows, axis=0)
    if title:
        bar = np.full((24, sheet.shape[1], 3), 255, dtype=np.uint8)
        cv2.putText(bar, title, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        sheet = np.concatenate([bar, sheet], axis=0)
    return sheet


def write_png(path: str | os.PathLike, rgb: np.ndarray) -> Path:
    """An RGB image as PNG, written under a temporary name and renamed into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.partial.png")
    if not cv2.imwrite(str(tmp), cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)):
        raise VideoError(f"OpenCV could not write {tmp}")
    os.replace(tmp, path)
    return path

"""What a camera policy's keypoints know about the scene: a probe from the image encoder's spatial-softmax
keypoints (beside the proprioception) to the simulator's true scene state, fitted on some demos and scored on
the others.

The policy's loss cannot say whether its encoder localizes the objects: a camera and a privileged policy on the
same bags reach the same training loss (docs/results.md, `hang` with cameras) and still differ by 20 of 30
hangs. The probe asks the encoder directly, as linear/MLP probes ask a representation (Alain & Bengio 2016):
its keypoints of each frame, alone or with the joints, tool pose and hand, predict the scene's values (the mug's
position, the handle's direction, the peg); the held-out error, in the values' own units beside the task's
tolerance, says how well the features localize each one. Proprioception alone is the floor every camera row is
read against: once the arm moves toward the mug, the joints already say where the operator saw it.

Folds are by demo (a demo's frames are never split between fitting and scoring). The encoder itself was trained
on most of these demos; the probe's targets never were in its training, so that reuse flatters the probe little.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from tp_policy_node.models.obs_encoder import ObservationEncoder


def frame_keypoints(encoder: ObservationEncoder, cam: str, frames: np.ndarray, batch: int = 256) -> np.ndarray:
    """The spatial-softmax keypoints of every frame of one camera: uint8 (N, h, w, 3) -> (N, 2K) float32 in [-1, 1],
    the centre crop the policy takes at inference (ObservationEncoder.prepare_frames)."""
    image_encoder = encoder.image_encoders[cam]
    out = []
    with torch.inference_mode():
        for start in range(0, len(frames), batch):
            chunk = torch.from_numpy(np.ascontiguousarray(frames[start : start + batch]))[:, None]
            out.append(image_encoder.keypoints(encoder.prepare_frames(cam, chunk)).float().numpy())
    return np.concatenate(out) if out else np.zeros((0, 2 * image_encoder.pool.num_keypoints), np.float32)


@dataclass(frozen=True)
class ProbeConfig:
    hidden: tuple[int, ...] = (256, 256)  # () is a linear probe
    steps: int = 2000
    batch_size: int = 512
    lr: float = 1e-3
    weight_decay: float = 1e-4
    seed: int = 0


class Probe:
    """An MLP (or linear) map from standardized features to standardized targets, fitted by Adam on MSE."""

    def __init__(self, x: np.ndarray, y: np.ndarray, config: ProbeConfig):
        if len(x) != len(y) or len(x) == 0:
            raise ValueError(f"probe: {len(x)} feature rows for {len(y)} target rows")
        self.x_mean, self.x_std = x.mean(0), x.std(0) + 1e-6
        self.y_mean, self.y_std = y.mean(0), y.std(0) + 1e-6
        gen = torch.Generator().manual_seed(config.seed)
        torch.manual_seed(config.seed)
        layers: list[nn.Module] = []
        width = x.shape[1]
        for hidden in config.hidden:
            layers += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        layers.append(nn.Linear(width, y.shape[1]))
        self.net = nn.Sequential(*layers)
        xs = torch.from_numpy(((x - self.x_mean) / self.x_std).astype(np.float32))
        ys = torch.from_numpy(((y - self.y_mean) / self.y_std).astype(np.float32))
        opt = torch.optim.AdamW(self.net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, config.steps)
        for _ in range(config.steps):
            idx = torch.randint(0, len(xs), (min(config.batch_size, len(xs)),), generator=gen)
            loss = nn.functional.mse_loss(self.net(xs[idx]), ys[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
        self.net.eval()

    def __call__(self, x: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            z = self.net(torch.from_numpy(((x - self.x_mean) / self.x_std).astype(np.float32))).numpy()
        return z * self.y_std + self.y_mean


def demo_folds(groups: np.ndarray, folds: int, seed: int = 0) -> list[np.ndarray]:
    """The demos (group ids) split into `folds` disjoint sets, shuffled by `seed`."""
    demos = np.unique(groups)
    if folds < 2 or folds > len(demos):
        raise ValueError(f"probe: {folds} folds for {len(demos)} demos (need 2 <= folds <= demos)")
    return np.array_split(np.random.default_rng(seed).permutation(demos), folds)


def held_out_predictions(x: np.ndarray, y: np.ndarray, groups: np.ndarray, folds: Sequence[np.ndarray],
                         config: ProbeConfig) -> np.ndarray:
    """Every row predicted by a probe fitted on the other folds' demos (N, D)."""
    pred = np.full(y.shape, np.nan)
    for held in folds:
        test = np.isin(groups, held)
        pred[test] = Probe(x[~test], y[~test], config)(x[test])
    return pred


def mean_predictions(y: np.ndarray, groups: np.ndarray, folds: Sequence[np.ndarray],
                     within: np.ndarray | None = None) -> np.ndarray:
    """The uninformed reference: every held-out row predicted by the mean of the other folds' rows (N, D), over the
    rows `within` selects (a moment of the demos: the first frames' mean is the start pose) when given."""
    within = np.ones(len(y), bool) if within is None else within
    pred = np.full(y.shape, np.nan)
    for held in folds:
        test = np.isin(groups, held)
        pred[test] = y[~test & within].mean(0)
    return pred


def angle_error_rad(pred_xy: np.ndarray, true_xy: np.ndarray) -> np.ndarray:
    """Angle between predicted and true planar directions (N, 2) -> (N,) in [0, pi]."""
    a = np.arctan2(pred_xy[:, 1], pred_xy[:, 0]) - np.arctan2(true_xy[:, 1], true_xy[:, 0])
    return np.abs((a + np.pi) % (2 * np.pi) - np.pi)

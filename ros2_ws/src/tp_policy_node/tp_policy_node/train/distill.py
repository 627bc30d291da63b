"""One-step distillation of Temporal Policy (beyond the paper): a student whose single Euler step lands where the
teacher's N-step probability-flow ODE does.

Why: Temporal Policy's source is the state history, a point given the observation, so its one Euler step
x0 + b(x0, 0) is the conditional mean E[x1 | x0, c] (Eq. 3 at lam = 0). Where the demos' futures differ in *when*
something happens (the hand's button on `place`), the mean commands a fraction of it (docs/results.md "One NFE").
The N-step ODE from the same x0 is a deterministic map that commits to one future; a student trained to reach it in
one step keeps that commitment at the cost of one network evaluation (knowledge distillation of a deterministic
sampler, Luhman & Luhman 2021, "Knowledge Distillation in Iterative Generative Models for Improved Sampling Speed").

The loss is the method's own (Eq. 3) at lam = 0 with x1 replaced by the teacher's sample: there x_lam = x0 and the
target u = x1 - x0, so the student's drift at the source is regressed onto (teacher sample - x0), and the student's
1-NFE Euler step x0 + b(x0, 0) is its prediction of the teacher's sample (`one_step_targets`). The student starts
from the teacher's weights, on the teacher's data split and normalizers; it is meant to run at 1 NFE (its
checkpoint says so: `policy.inference.nfe = 1`, `distilled` in policy.json).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from tp_policy_node.data.sequence_dataset import WindowDataset
from tp_policy_node.policy.model import PolicyModel


def one_step_targets(x0: torch.Tensor, teacher_x1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(x1, lam) that turn Eq. 3 into the distillation loss: x1 = the teacher's sample, lam = 0 for every row."""
    return teacher_x1, torch.zeros(x0.shape[0], dtype=x0.dtype, device=x0.device)


class TeacherTargets:
    """The teacher's N-step ODE sample for every window of a dataset, computed on first use and cached.

    Exact: a window's source x0 and observation are fixed (the teacher runs in eval mode: no dropout, centre crop)
    and the ODE sampler draws no noise, so each window has one target; it is computed once, not once per epoch.
    """

    def __init__(self, teacher: PolicyModel, dataset: WindowDataset, nfe: int, to_model: Callable[[dict], dict],
                 chunk: int = 512):
        if teacher.method.name != "temporal" or teacher.method.jumps:
            raise ValueError("distillation: the teacher must be a Temporal Policy trained on the plain drift "
                             f"(method {teacher.method.name!r}, shortcut jumps {teacher.method.jumps})")
        self.teacher = teacher.eval()
        self.dataset, self.nfe = dataset, int(nfe)
        self.to_model, self.chunk = to_model, int(chunk)  # to_model: a batch onto the student's device and dtype
        n = len(dataset)
        self.targets = torch.zeros((n, teacher.horizon, teacher.state_dim), dtype=next(teacher.parameters()).dtype)
        self.known = np.zeros(n, dtype=bool)

    @torch.no_grad()
    def _fill(self, positions: np.ndarray) -> None:
        todo = np.unique(positions[~self.known[positions]])
        for start in range(0, len(todo), self.chunk):
            part = todo[start : start + self.chunk]
            out = self.teacher.sample(self.to_model(self.dataset.batch(part)), nfe=self.nfe, sampler="ode")
            self.targets[torch.as_tensor(part)] = out.sample.to("cpu", self.targets.dtype)
            self.known[part] = True

    def __call__(self, positions: np.ndarray) -> torch.Tensor:
        """The teacher's samples (B, H, D), normalized, for these window positions of the dataset."""
        positions = np.asarray(positions, dtype=np.int64)
        self._fill(positions)
        return self.targets[torch.as_tensor(positions)]

    @property
    def filled(self) -> int:
        return int(self.known.sum())

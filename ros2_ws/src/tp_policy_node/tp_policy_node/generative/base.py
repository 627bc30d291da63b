"""The common interface of the generative methods, so policy, trainer and benchmarks treat them alike.

A method knows (1) how to turn a training pair (x0 = state history, x1 = target chunk, both normalized) plus
noise into the network's input, its time in [0, 1] and its regression target, and (2) how to integrate a
learned field into a sample. The network is reached only through a `Field`: a callable (x, lam) -> output
with lam a Python float, so the policy can hoist the observation encoder and cache FiLM terms per grid point
without the method knowing.

NFE (the number of network evaluations) is an inference-time argument of `sample`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import torch

# field(x, lam) -> the network's output at sample x (B, H, D) and scalar time lam in [0, 1]. A network trained for
# jumps (Temporal Policy's shortcut option) also takes `step`, the jump size d (0.0: the instantaneous drift).
Field = Callable[..., torch.Tensor]


@dataclass
class TrainingExample:
    """What the network sees in one training step and what it must output."""

    sample: torch.Tensor  # (B, H, D) the network's generated-sample input
    time: torch.Tensor  # (B,) in [0, 1]
    target: torch.Tensor  # (B, H, D) regression target
    # Shortcut training only (generative/temporal.py): the jump size d asked of each row (0: the drift) and which
    # rows take the self-consistency target instead of `target`.
    step: torch.Tensor | None = None  # (B,)
    bootstrap: torch.Tensor | None = None  # (B,) bool


@dataclass
class SampleResult:
    sample: torch.Tensor  # (B, H, D) the generated chunk (normalized)
    trajectory: list[torch.Tensor] | None  # integration trajectory x_0 .. x_N (each (B, H, D)) if requested
    nfe: int  # network evaluations actually spent
    sampler: str


class GenerativeMethod(ABC):
    """One generative method (see temporal.py, cfm.py, ddpm.py)."""

    name: str = ""
    uses_history_source: bool = False  # True: the network gets x0 as extra input channels
    jumps: bool = False  # True: the network also takes a jump size (Temporal Policy's shortcut training)
    samplers: tuple[str, ...] = ()
    default_sampler: str = ""
    default_nfe: int = 10

    @abstractmethod
    def draw_training_noise(self, batch: int, shape: tuple[int, int], generator: torch.Generator) -> dict:
        """All the randomness one training step needs for `batch` samples of chunk `shape` (H, D)."""

    @abstractmethod
    def training_example(self, x0: torch.Tensor, x1: torch.Tensor, noise: dict) -> TrainingExample:
        """Network input, time and target for pairs (x0, x1) with the noise from draw_training_noise."""

    @abstractmethod
    def sample(
        self,
        field: Field,
        x0: torch.Tensor,
        nfe: int | None = None,
        sampler: str | None = None,
        noise_scale: float | None = None,
        generator: torch.Generator | None = None,
        return_trajectory: bool = False,
    ) -> SampleResult:
        """Integrate the learned field from the method's source to a sample; x0 is the (normalized) history."""

    def check_sampler(self, sampler: str | None) -> str:
        sampler = sampler or self.default_sampler
        if sampler not in self.samplers:
            raise ValueError(f"{self.name}: unknown sampler {sampler!r} (choose from {', '.join(self.samplers)})")
        return sampler

    @staticmethod
    def check_nfe(nfe: int) -> int:
        if isinstance(nfe, bool) or not isinstance(nfe, int) or nfe < 1:
            raise ValueError(f"nfe must be a positive integer, got {nfe!r}")
        return nfe

    def to_dict(self) -> dict:
        """The method's parameters, stored in checkpoints."""
        return {"name": self.name}


def randn(shape, generator: torch.Generator | None, like: torch.Tensor) -> torch.Tensor:
    """Standard normal noise drawn on the CPU generator (reproducible across devices), moved to `like`."""
    return torch.randn(shape, generator=generator, dtype=like.dtype).to(like.device)


def lambda_grid(steps: int) -> list[float]:
    """The N + 1 grid points lambda_k = k / N, k = 0..N (method.md: never linspace(0, 1, N))."""
    return [k / steps for k in range(steps + 1)]

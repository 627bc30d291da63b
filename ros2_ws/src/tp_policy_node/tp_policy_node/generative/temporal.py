"""Temporal Policy: the stochastic interpolant from the state history x0 to the target chunk x1 (paper Sec. III).

Every equation of the paper used here is one function below, named after what it computes:
- `interpolant`          x_lam = (1 - lam) x0 + lam x1 + eps (1 - lam) sqrt(lam) z          (Eq. 1, Alg. 1 l.5)
- `drift_target`         u = (x1 - x0) - eps sqrt(lam) z                                   (Eq. 3, Alg. 1 l.6)
- `gamma`                gamma_lam = eps (1 - lam)                                         (Sec. III-C)
- `score_from_drift`     grad log p = (lam b - (x - x0)) / (eps^2 lam (1 - lam))           (Eq. 5)
- `modified_drift`       b~ = b + (g^2 - gamma^2) / 2 * score                             (Eq. 6)
- `modified_drift_scaled` Eq. 6 for g = s * gamma with the score's 1 / (eps^2 (1 - lam)) cancelled:
                         b~ = b + (s^2 - 1) (1 - lam) / (2 lam) * (lam b - (x - x0)), and b~ = b at lam = 0.
The samplers use only the last form: it never divides by (1 - lam) (so lam = 1 is safe, Heun evaluates there)
and takes the limit along the path at lam = 0 (b, NOT b / 2: method.md explains why b / 2 is a bug).
Sampling is Alg. 2 on the grid lam_k = k / N, k = 0..N: Euler for g = 0, Euler-Maruyama for g > 0 returning
the last mean (no noise on the final step), Heun as a second-order ODE option (beyond the paper).

Beyond the paper, shortcut training (Frans et al., "One Step Diffusion via Shortcut Models", 2024) for few NFE:
- `ode_velocity`         the probability-flow ODE's velocity (Eq. 6, g = 0) for per-row lam, b at lam = 0
- `shortcut_target`      u(x, lam, d) = (u(x, lam, d/2) + u(x', lam + d/2, d/2)) / 2, x' = x + d/2 u(x, lam, d/2)
The source x0 is a point given the observation, so one Euler step of the drift from it returns the network's
conditional mean of x1 - x0, a blend wherever the demos' futures differ (when the hand closes, when a pause
ends); the multi-step ODE instead follows one of them. A network that also takes the jump size d learns, by the
self-consistency above, to jump as the ODE's own steps would, and the ODE sampler then spends N = 1, 2, 4, ..
NFE (d = 1/N, any trained size) on jumps of d instead of Euler steps of the drift.
`lambda_zero_fraction` (also beyond the paper) trains a share of each batch at lam = 0 exactly instead of
lam ~ U(0, 1): there x_lam = x0 and the target is x1 - x0, the one step a 1-NFE policy takes.
"""

from __future__ import annotations

import math

import torch

from tp_policy_node.generative.base import (
    Field,
    GenerativeMethod,
    SampleResult,
    TrainingExample,
    lambda_grid,
    randn,
)

SOURCES = ("history", "velocity_projected", "aligned")


def interpolant(x0: torch.Tensor, x1: torch.Tensor, lam: torch.Tensor, z: torch.Tensor, eps: float) -> torch.Tensor:
    """Eq. 1 with w_lam = sqrt(lam) z (Alg. 1 line 5): x_lam = (1 - lam) x0 + lam x1 + eps (1 - lam) sqrt(lam) z."""
    lam = _bcast(lam, x0)
    return (1 - lam) * x0 + lam * x1 + eps * (1 - lam) * lam.sqrt() * z


def drift_target(x0: torch.Tensor, x1: torch.Tensor, lam: torch.Tensor, z: torch.Tensor, eps: float) -> torch.Tensor:
    """The regression target of Eq. 3 (Alg. 1 line 6): u = (x1 - x0) - eps sqrt(lam) z."""
    return (x1 - x0) - eps * _bcast(lam, x0).sqrt() * z


def gamma(lam: float | torch.Tensor, eps: float):
    """The interpolant's noise coefficient gamma_lam = eps (1 - lam)."""
    return eps * (1 - lam)


def score_from_drift(b: torch.Tensor, x: torch.Tensor, x0: torch.Tensor, lam: float, eps: float) -> torch.Tensor:
    """Eq. 5: grad_x log p_lam(x | x0) = (lam b - (x - x0)) / (eps^2 lam (1 - lam)); defined for 0 < lam < 1."""
    if not 0.0 < lam < 1.0 or eps <= 0:
        raise ValueError(f"the score is defined for 0 < lam < 1 and eps > 0 (got lam = {lam}, eps = {eps})")
    return (lam * b - (x - x0)) / (eps**2 * lam * (1 - lam))


def modified_drift(
    b: torch.Tensor, x: torch.Tensor, x0: torch.Tensor, lam: float, eps: float, g: float
) -> torch.Tensor:
    """Eq. 6 for any diffusion coefficient g: b~ = b + (g^2 - gamma^2) / 2 * score (0 < lam < 1)."""
    return b + (g**2 - gamma(lam, eps) ** 2) / 2 * score_from_drift(b, x, x0, lam, eps)


def modified_drift_scaled(b: torch.Tensor, x: torch.Tensor, x0: torch.Tensor, lam: float, s: float) -> torch.Tensor:
    """Eq. 6 for g = s * gamma, in closed form: b + (s^2 - 1) (1 - lam) / (2 lam) (lam b - (x - x0)).

    (g^2 - gamma^2) / 2 * score = (s^2 - 1) eps^2 (1 - lam)^2 / 2 * (lam b - (x - x0)) / (eps^2 lam (1 - lam)):
    eps and one (1 - lam) cancel, so nothing is divided by (1 - lam) and lam = 1 gives b exactly. At lam = 0
    the path leaves x0 with x - x0 = lam b + o(lam), so the correction vanishes and b~ = b (method.md).
    s = 0 is the probability-flow ODE, s = 1 (g = gamma) leaves b unchanged.
    """
    if lam <= 0.0 or s == 1.0:
        return b
    return b + ((s * s - 1.0) * (1.0 - lam) / (2.0 * lam)) * (lam * b - (x - x0))


def ode_velocity(b: torch.Tensor, x: torch.Tensor, x0: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """The probability-flow ODE's velocity, Eq. 6 with g = 0 (`modified_drift_scaled` with s = 0), for a
    per-row lam (B,): b - (1 - lam) / (2 lam) (lam b - (x - x0)), and b where lam = 0."""
    lam_b = _bcast(lam, x)
    corrected = b - (1 - lam_b) / (2 * lam_b.clamp_min(1e-12)) * (lam_b * b - (x - x0))
    return torch.where(lam_b > 0, corrected, b)


def shortcut_target(
    field, x: torch.Tensor, x0: torch.Tensor, lam: torch.Tensor, step: torch.Tensor, finest: torch.Tensor
) -> torch.Tensor:
    """Shortcut models' self-consistency target for a jump of size d = `step` from (x, lam), rows (B,):
    u(x, lam, d) = (u(x, lam, d/2) + u(x', lam + d/2, d/2)) / 2 with x' = x + d/2 u(x, lam, d/2).

    `field(x, lam, step)` takes per-row tensors. Where `finest` is set the half jumps are the probability-flow
    ODE's own Euler steps (the drift, step 0, through `ode_velocity`): the anchor every coarser jump builds on.
    """
    half = step / 2
    half_in = torch.where(finest, torch.zeros_like(half), half)
    finest_b = finest.reshape(finest.shape + (1,) * (x.ndim - 1))

    def velocity(xx: torch.Tensor, ll: torch.Tensor) -> torch.Tensor:
        out = field(xx, ll, half_in)
        return torch.where(finest_b, ode_velocity(out, xx, x0, ll), out)

    v_first = velocity(x, lam)
    v_second = velocity(x + _bcast(half, x) * v_first, lam + half)
    return 0.5 * (v_first + v_second)


def shortcut_step_sizes(levels: int) -> list[float]:
    """The jump sizes shortcut training teaches: d = 1, 1/2, ..., 2^-(levels - 1)."""
    return [2.0**-k for k in range(levels)]


def velocity_projected_source(history: torch.Tensor, shift_steps: int) -> torch.Tensor:
    """Beyond the paper (its future work): shift the history window forward by `shift_steps` at the current
    velocity (last difference), so the flow starts closer to x1. history: (B, H, D)."""
    if history.shape[1] < 2:
        return history
    velocity = history[:, -1:] - history[:, -2:-1]
    return history + shift_steps * velocity


def time_aligned_source(history: torch.Tensor, shift_steps: int) -> torch.Tensor:
    """Beyond the paper: the history window moved onto the target's time steps. x1 covers s[t-H+1+d .. t+d]; row
    i of this source is the known state at that same time, s[t-H+1+d+i], for the rows up to now, and the newest
    state s_t held for the future rows. The flow then starts where each row of x1 already is (the overlap rows
    exactly, the near future nearly), instead of d steps back in time. history: (B, H, D)."""
    h = history.shape[1]
    d = min(max(int(shift_steps), 0), h)
    if d == 0:
        return history
    held = history[:, -1:].expand(-1, d, -1)
    return torch.cat([history[:, d:], held], dim=1)


class TemporalInterpolant(GenerativeMethod):
    """Temporal Policy's generative method. eps: the training noise scale (paper's epsilon)."""

    name = "temporal"
    uses_history_source = True
    samplers = ("ode", "sde", "heun")
    default_sampler = "ode"
    default_nfe = 10

    def __init__(
        self,
        eps: float = 1.0,
        source: str = "history",
        shift_steps: int = 0,
        shortcut_levels: int = 0,
        shortcut_fraction: float = 0.25,
        lambda_zero_fraction: float = 0.0,
    ):
        if not eps >= 0 or not math.isfinite(eps):
            raise ValueError(f"temporal: eps must be a finite number >= 0, got {eps}")
        if source not in SOURCES:
            raise ValueError(f"temporal: unknown source {source!r} (choose from {', '.join(SOURCES)})")
        if isinstance(shortcut_levels, bool) or not isinstance(shortcut_levels, int) or not 0 <= shortcut_levels <= 8:
            raise ValueError(f"temporal: shortcut_levels must be an integer in 0..8, got {shortcut_levels!r}")
        if shortcut_levels and not 0.0 < shortcut_fraction < 1.0:
            raise ValueError(f"temporal: shortcut_fraction must lie in (0, 1), got {shortcut_fraction}")
        if not 0.0 <= lambda_zero_fraction < 1.0:
            raise ValueError(f"temporal: lambda_zero_fraction must lie in [0, 1), got {lambda_zero_fraction}")
        self.eps = float(eps)
        self.lambda_zero_fraction = float(lambda_zero_fraction)
        self.source_kind = source
        self.shift_steps = int(shift_steps)
        self.shortcut_levels = shortcut_levels
        self.shortcut_fraction = float(shortcut_fraction)

    @property
    def jumps(self) -> bool:
        """True when the network takes a jump size (shortcut training)."""
        return self.shortcut_levels > 0

    def to_dict(self) -> dict:
        out = {"name": self.name, "eps": self.eps, "source": self.source_kind, "shift_steps": self.shift_steps}
        if self.jumps:
            out.update(shortcut_levels=self.shortcut_levels, shortcut_fraction=self.shortcut_fraction)
        if self.lambda_zero_fraction:
            out["lambda_zero_fraction"] = self.lambda_zero_fraction
        return out

    def jump_size(self, nfe: int) -> float | None:
        """The trained jump size d = 1 / nfe the ODE sampler takes at this NFE, or None (Euler on the drift)."""
        if not self.jumps:
            return None
        d = 1.0 / nfe
        return d if d in shortcut_step_sizes(self.shortcut_levels) else None

    def source(self, history: torch.Tensor) -> torch.Tensor:
        """The generative source x0 made from the normalized state history (B, H, D)."""
        if self.source_kind == "velocity_projected":
            return velocity_projected_source(history, self.shift_steps)
        if self.source_kind == "aligned":
            return time_aligned_source(history, self.shift_steps)
        return history

    # ------------------------------------------------------------------ training
    def draw_training_noise(self, batch: int, shape: tuple[int, int], generator: torch.Generator) -> dict:
        noise = {"lam": torch.rand(batch, generator=generator), "z": torch.randn((batch, *shape), generator=generator)}
        if self.jumps:
            noise["level"] = torch.randint(0, self.shortcut_levels, (batch,), generator=generator)
            noise["bootstrap"] = torch.rand(batch, generator=generator) < self.shortcut_fraction
        if self.lambda_zero_fraction:  # drawn last: switched off, every other draw of the step is as it was
            at_source = torch.rand(batch, generator=generator) < self.lambda_zero_fraction
            noise["lam"] = torch.where(at_source, torch.zeros_like(noise["lam"]), noise["lam"])
        return noise

    def training_example(self, x0: torch.Tensor, x1: torch.Tensor, noise: dict) -> TrainingExample:
        """Eq. 1 and Eq. 3 for every row. With shortcut training a `shortcut_fraction` of the rows instead asks
        for a jump of d = 2^-level from a time on that jump's grid (lam = floor(lam / d) d: d = 1 starts at the
        source); the model replaces their target by `shortcut_target` (it needs the network)."""
        lam = noise["lam"].to(x0)
        z = noise["z"].to(x0)
        if not self.jumps:
            return TrainingExample(
                sample=interpolant(x0, x1, lam, z, self.eps), time=lam, target=drift_target(x0, x1, lam, z, self.eps)
            )
        level = noise["level"].to(x0.device)
        bootstrap = noise["bootstrap"].to(x0.device)
        d = torch.pow(2.0, -level.to(x0.dtype))
        lam = torch.where(bootstrap, torch.floor(lam / d) * d, lam)
        return TrainingExample(
            sample=interpolant(x0, x1, lam, z, self.eps),
            time=lam,
            target=drift_target(x0, x1, lam, z, self.eps),
            step=torch.where(bootstrap, d, torch.zeros_like(d)),
            bootstrap=bootstrap,
        )

    def bootstrap_target(self, field, example: TrainingExample, x0: torch.Tensor) -> torch.Tensor:
        """The self-consistency target of the example's bootstrap rows (`shortcut_target`)."""
        rows = example.bootstrap
        step = example.step[rows]
        finest = step == shortcut_step_sizes(self.shortcut_levels)[-1]  # powers of 2: compared exactly
        return shortcut_target(field, example.sample[rows], x0[rows], example.time[rows], step, finest)

    # ------------------------------------------------------------------ inference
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
        sampler = self.check_sampler(sampler)
        nfe = self.check_nfe(self.default_nfe if nfe is None else nfe)
        if sampler == "ode":
            s = 0.0
        elif sampler == "sde":
            s = 1.0 if noise_scale is None else float(noise_scale)
        else:
            s = 0.0 if noise_scale is None else float(noise_scale)
            if s != 0.0:
                raise ValueError("temporal: the Heun sampler integrates the ODE only; use sampler 'sde' for noise")
        if not s >= 0 or not math.isfinite(s):
            raise ValueError(f"temporal: noise_scale must be a finite number >= 0, got {noise_scale}")
        x = x0.clone()
        traj = [x] if return_trajectory else None
        jump = self.jump_size(nfe) if sampler == "ode" else None
        if jump is not None:
            for k in range(nfe):
                x = x + jump * field(x, k * jump, step=jump)
                if traj is not None:
                    traj.append(x)
            return SampleResult(sample=x, trajectory=traj, nfe=nfe, sampler=sampler)
        if sampler == "heun":
            heun_steps, euler_tail = divmod(nfe, 2)
            steps = heun_steps + euler_tail
        else:
            steps = nfe
        grid = lambda_grid(steps)
        for k in range(steps):
            lam, lam_next = grid[k], grid[k + 1]
            dlam = lam_next - lam
            drift = modified_drift_scaled(field(x, lam), x, x0, lam, s)
            x_next = x + drift * dlam
            if sampler == "heun" and k < heun_steps:
                drift_next = modified_drift_scaled(field(x_next, lam_next), x_next, x0, lam_next, s)
                x_next = x + 0.5 * (drift + drift_next) * dlam
            if s > 0.0 and self.eps > 0.0 and k < steps - 1:
                x_next = x_next + s * gamma(lam, self.eps) * math.sqrt(dlam) * randn(x.shape, generator, x)
            x = x_next
            if traj is not None:
                traj.append(x)
        return SampleResult(sample=x, trajectory=traj, nfe=nfe, sampler=sampler)


def _bcast(lam: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    lam = torch.as_tensor(lam, dtype=like.dtype, device=like.device)
    return lam.reshape(lam.shape + (1,) * (like.ndim - lam.ndim))

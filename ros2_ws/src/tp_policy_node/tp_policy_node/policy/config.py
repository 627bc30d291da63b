"""Policy configuration (frozen dataclasses, YAML via config_io) and the three presets.

Presets (parameter counts printed by tools/train.py and tools/bench_policy.py):
- `cpu`   : the recipe measured closed loop at the CPU budget (issue 17, docs/results.md "Learning at the CPU
            budget"): the FiLM-MLP drift network (width 512, 3 blocks, dropout 0.1; `unet` keeps the small
            32/64/128 U-Net, 1.6M, as the alternative), a 2-layer conditioning encoder (256/256), and for Temporal
            Policy the time-aligned source with eps 0.1; per camera a shallow keypoint encoder (three convolutions,
            total stride 4, spatial softmax over 32 keypoints; models/conv_keypoints.py) on the frames at their
            stored policy size, randomly shifted by up to 4 px in training (issue 29: the narrow ResNet-18 on
            44x44 crops, stride 32, gave its keypoints a 2x2 map).
- `paper` : the paper's ~17M-parameter U-Net (down_dims 256/512, kernel 5, time embedding 128 -> 16.9M with two
            cameras) with a full-width ResNet-18 per camera at 96x96, crop 84x84.
- `dp`    : Diffusion Policy's default U-Net (down_dims 512/1024/2048, kernel 5, time embedding 128 -> 255M),
            the size of the paper's DP and CFM baselines.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from tp_wam_bridge.config_io import ConfigError, from_dict, to_dict

MethodName = Literal["temporal", "cfm", "ddpm"]
PRESETS = ("cpu", "paper", "dp")


@dataclass(frozen=True)
class MethodConfig:
    name: MethodName = "temporal"
    eps: float = 1.0  # Temporal Policy's training noise scale epsilon (the paper does not state it)
    source: Literal["history", "velocity_projected", "aligned"] = "history"  # the last two: beyond the paper
    ddpm_train_steps: int = 100
    # DDPM/DDIM clip the predicted clean sample, as Diffusion Policy's scheduler does (clip_sample=True). Its data
    # lie in [-1, 1]; ours are standardized with every spread >= range_fraction x range (0.2), so every training
    # value lies within +-5. Unclipped, the first step's x1 = (x - sqrt(1 - abar) eps) / sqrt(abar) divides the
    # noise predictor's error by sqrt(abar_99) ~ 1e-3: samples of a 1500-step model reached +-600 (measured).
    ddpm_clip_sample: float | None = 5.0
    # Temporal Policy only, beyond the paper: shortcut training (generative/temporal.py) teaches the network jumps
    # of d = 1, 1/2, .., 2^-(levels - 1) by self-consistency on `shortcut_fraction` of each batch, and the ODE
    # sampler takes them at NFE = 1, 2, .., 2^(levels - 1). 0 = off (the paper's plain drift).
    shortcut_levels: int = 0
    shortcut_fraction: float = 0.25
    # Temporal Policy only, beyond the paper (which draws lam ~ U(0, 1)): this fraction of each batch is trained at
    # lam = 0 exactly, where x_lam is the source and the target is x1 - x0: the one Euler step a 1-NFE policy takes,
    # which U(0, 1) trains only through its neighbours. 0 = off.
    lambda_zero_fraction: float = 0.0

    def validate(self) -> None:
        if self.eps < 0:
            raise ConfigError("eps", f"must be >= 0, got {self.eps}")
        if isinstance(self.shortcut_levels, bool) or not isinstance(self.shortcut_levels, int) \
                or not 0 <= self.shortcut_levels <= 8:
            raise ConfigError("shortcut_levels", f"must be an integer in 0..8, got {self.shortcut_levels!r}")
        if not 0.0 < self.shortcut_fraction < 1.0:
            raise ConfigError("shortcut_fraction", f"must lie in (0, 1), got {self.shortcut_fraction}")
        if not 0.0 <= self.lambda_zero_fraction < 1.0:
            raise ConfigError("lambda_zero_fraction", f"must lie in [0, 1), got {self.lambda_zero_fraction}")
        if self.ddpm_train_steps < 1:
            raise ConfigError("ddpm_train_steps", f"must be >= 1, got {self.ddpm_train_steps}")


@dataclass(frozen=True)
class UNetConfig:
    down_dims: tuple[int, ...] = (256, 512)
    kernel_size: int = 5
    n_groups: int = 8
    time_embed_dim: int = 128
    time_scale: float = 1000.0  # lambda is multiplied by this before the sinusoidal embedding

    def validate(self) -> None:
        if not self.down_dims:
            raise ConfigError("down_dims", "name at least one level")
        for d in self.down_dims:
            if d % self.n_groups:
                raise ConfigError("down_dims", f"{d} is not a multiple of n_groups = {self.n_groups}")
        if self.kernel_size % 2 == 0:
            raise ConfigError("kernel_size", f"must be odd, got {self.kernel_size}")


@dataclass(frozen=True)
class FiLMMLPConfig:
    """The drift network when `network: film_mlp` (models/film_mlp.py)."""

    width: int = 512
    blocks: int = 3
    time_embed_dim: int = 64
    dropout: float = 0.0

    def validate(self) -> None:
        if self.width < 1 or self.blocks < 1:
            raise ConfigError("width", f"width and blocks must be >= 1, got {self.width}, {self.blocks}")
        if self.time_embed_dim % 2:
            raise ConfigError("time_embed_dim", f"must be even, got {self.time_embed_dim}")
        if not 0 <= self.dropout < 1:
            raise ConfigError("dropout", f"must be in [0, 1), got {self.dropout}")


@dataclass(frozen=True)
class CameraEncoderConfig:
    """One camera's input size, overriding the encoder-wide `resize` and `crop` (a detailed third-person view
    beside a coarse wrist view)."""

    resize: tuple[int, int] | None = None  # (h, w); None = as stored
    crop: tuple[int, int] | None = None  # (h, w); None = no crop


@dataclass(frozen=True)
class EncoderConfig:
    # `resnet18`: ResNet-18-shaped trunk, total stride 32 (models/resnet.py); `conv`: a shallow keypoint trunk at
    # nearly the input's resolution (models/conv_keypoints.py), the one that learns on CPU cores.
    trunk: Literal["resnet18", "conv"] = "resnet18"
    width: int = 64  # ResNet-18 base width (64 = the real ResNet-18)
    stages: int = 4
    conv_channels: tuple[int, ...] = (16, 32, 32)  # `conv` trunk: channels per layer (5x5, then 3x3 kernels)
    conv_strides: tuple[int, ...] = (2, 1, 1)  # `conv` trunk: stride per layer
    num_keypoints: int = 32
    feature_dim: int = 64  # per camera and frame
    resize: tuple[int, int] | None = None  # (h, w) the policy images are resized to first; None = as stored
    crop: tuple[int, int] | None = (84, 84)  # (h, w) random crop in training, centre crop at inference; None = none
    cameras: dict[str, CameraEncoderConfig] = field(default_factory=dict)  # per camera: its own resize and crop
    # Random shift in training (DrQ): frames padded by this many pixels before the random crop (of the whole
    # frame's size when `crop` is None: a shift of up to this many pixels); inference takes the centre crop of the
    # unpadded frame. 0 = off.
    shift_px: int = 0
    # Modality dropout in training: each sample's features of a camera (all frames of its window) are zeroed with
    # this probability, independently per camera, so the policy cannot lean on one view for what the joints and
    # the hand already say (e.g. when to let go). Inference always sees every camera. 0 = off.
    camera_dropout: float = 0.0
    # Hidden widths of an MLP (Linear-LayerNorm-Mish per layer) that maps the assembled conditioning vector (camera
    # features, low-dim, states) to the FiLM input; () = the vector enters FiLM raw, as in Diffusion Policy.
    cond_hidden: tuple[int, ...] = ()

    def validate(self) -> None:
        if self.width < 1 or not 1 <= self.stages <= 4:
            raise ConfigError("width", f"width must be >= 1 and stages 1..4, got {self.width}, {self.stages}")
        if self.shift_px < 0:
            raise ConfigError("shift_px", f"must be >= 0, got {self.shift_px}")
        if not 0.0 <= self.camera_dropout < 1.0:
            raise ConfigError("camera_dropout", f"must be in [0, 1), got {self.camera_dropout}")
        if (not self.conv_channels or len(self.conv_channels) != len(self.conv_strides)
                or min(self.conv_channels) < 1 or min(self.conv_strides) < 1):
            raise ConfigError("conv_channels", f"conv_channels {list(self.conv_channels)} and conv_strides "
                              f"{list(self.conv_strides)} must pair up, each >= 1")
        if any(h < 1 for h in self.cond_hidden):
            raise ConfigError("cond_hidden", f"every width must be >= 1, got {list(self.cond_hidden)}")


@dataclass(frozen=True)
class InferenceConfig:
    nfe: int | None = None  # None: the method's default (10 for temporal/cfm, 100 for ddpm)
    sampler: str | None = None  # temporal: ode | sde | heun; cfm: ode | heun; ddpm: ddpm | ddim
    noise_scale: float | None = None  # temporal sde: g = noise_scale * gamma (default 1)
    # Chunks are clamped to the training states' range widened by this fraction of it per dimension (None: off);
    # see policy/processing.py clamp_to_range. Checkpoints without a stored range are not clamped.
    clamp_margin: float | None = 0.05
    # Chunk values of a discrete dimension (the hand's open / stop / close command) are moved to the nearest value
    # the demos used (policy/processing.py snap_to_levels); checkpoints without stored levels are not snapped.
    # Off by default: it helps a policy whose chunks commit to one future (shortcut jumps) and hurts one whose
    # chunk is a conditional mean (1-NFE Euler of the plain drift): measured in docs/results.md.
    snap_levels: bool = False

    def validate(self) -> None:
        if self.clamp_margin is not None and not self.clamp_margin >= 0:
            raise ConfigError("clamp_margin", f"must be >= 0 or null, got {self.clamp_margin}")


@dataclass(frozen=True)
class PolicyConfig:
    method: MethodConfig = field(default_factory=MethodConfig)
    network: Literal["unet", "film_mlp"] = "unet"  # the drift / noise network: `unet` or `film_mlp` below
    unet: UNetConfig = field(default_factory=UNetConfig)
    film_mlp: FiLMMLPConfig = field(default_factory=FiLMMLPConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    inference: InferenceConfig = field(default_factory=InferenceConfig)
    # How many of the newest normalized states enter the conditioning vector. None: 0 for temporal (it sees the
    # history as its source x0), the observation window for the baselines (as Diffusion Policy conditions on them).
    state_cond_steps: int | None = None
    execute_steps: int | None = None  # K; None: the windows' execute value

    def resolved_state_cond_steps(self, obs_window: int) -> int:
        if self.state_cond_steps is not None:
            return self.state_cond_steps
        return 0 if self.method.name == "temporal" else obs_window

    def to_dict(self) -> dict:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict, source: str | None = None) -> "PolicyConfig":
        return from_dict(cls, data, source=source)


def preset(name: str, method: str = "temporal") -> PolicyConfig:
    """The named preset for a method."""
    method_cfg = MethodConfig(name=method)  # type: ignore[arg-type]
    if name == "cpu":
        if method == "temporal":
            # Measured on `place` (privileged, 40 demos, 20 held-out scenes each): the history source 5-10 %
            # success, the aligned source 40-50 % (U-Net / FiLM-MLP); eps 1.0 -> 0.1 cut the offline error 40 %.
            method_cfg = MethodConfig(name=method, eps=0.1, source="aligned")
        return PolicyConfig(
            method=method_cfg,
            network="film_mlp",
            unet=UNetConfig(down_dims=(32, 64, 128), kernel_size=5, time_embed_dim=64),
            film_mlp=FiLMMLPConfig(width=512, blocks=3, time_embed_dim=64, dropout=0.1),
            encoder=EncoderConfig(trunk="conv", conv_channels=(16, 32, 32), conv_strides=(2, 2, 1), num_keypoints=32,
                                  feature_dim=64, resize=None, crop=None, shift_px=4, cond_hidden=(256, 256)),
        )
    if name == "paper":
        return PolicyConfig(
            method=method_cfg,
            unet=UNetConfig(down_dims=(256, 512), kernel_size=5, time_embed_dim=128),
            encoder=EncoderConfig(width=64, crop=(84, 84)),
        )
    if name == "dp":
        return PolicyConfig(
            method=method_cfg,
            unet=UNetConfig(down_dims=(512, 1024, 2048), kernel_size=5, time_embed_dim=128),
            encoder=EncoderConfig(width=64, crop=(84, 84)),
        )
    raise ConfigError("preset", f"unknown preset {name!r} (choose from {', '.join(PRESETS)})")

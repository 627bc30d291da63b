"""The policy network: observation encoder + drift network (U-Net or FiLM-MLP) + generative method.

`forward(batch, noise)` is the training loss (so DDP can wrap the module); `encode` runs the observation encoder
once; `make_field` returns the network as a Field (x, lam) -> output with the observation's FiLM terms computed
once, the lambda-dependent FiLM terms cached per grid point and only the network's body run per NFE;
`sample` composes them. `plain_field` is the eager reference path (full forward per NFE) for benchmarks/tests.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from tp_policy_node.data.layout import DataLayout
from tp_policy_node.generative.base import Field, GenerativeMethod, SampleResult
from tp_policy_node.generative.registry import make_method
from tp_policy_node.models.film_mlp import FiLMMLP
from tp_policy_node.models.obs_encoder import ObservationEncoder
from tp_policy_node.models.unet1d import ConditionalUnet1D
from tp_policy_node.policy.config import PolicyConfig
from tp_policy_node.policy.processing import encoder_crop_size, encoder_image_size


def build_method(config: PolicyConfig, layout: DataLayout) -> GenerativeMethod:
    m = config.method
    if m.name == "temporal":
        return make_method(
            "temporal", eps=m.eps, source=m.source, shift_steps=layout.windows.shift,
            shortcut_levels=m.shortcut_levels, shortcut_fraction=m.shortcut_fraction,
            lambda_zero_fraction=m.lambda_zero_fraction,
        )
    if m.name == "cfm":
        return make_method("cfm")
    return make_method("ddpm", num_train_steps=m.ddpm_train_steps, clip_sample=m.ddpm_clip_sample)


class PolicyModel(nn.Module):
    def __init__(self, config: PolicyConfig, layout: DataLayout):
        super().__init__()
        self.config = config
        self.layout = layout
        self.method = build_method(config, layout)
        w = layout.windows
        d = layout.state_dim
        self.horizon, self.state_dim = w.horizon, d
        self.state_cond_steps = config.resolved_state_cond_steps(w.obs_window)
        if self.state_cond_steps > w.horizon:
            raise ValueError(f"state_cond_steps {self.state_cond_steps} > horizon {w.horizon}")
        enc = config.encoder
        self.encoder = ObservationEncoder(
            cameras=[c.name for c in layout.cameras],
            image_hw=encoder_image_size(layout, enc),
            crop_hw=encoder_crop_size(layout, enc),
            obs_window=w.obs_window,
            low_dim=layout.low_dim_dim,
            state_cond_dim=self.state_cond_steps * d,
            width=enc.width,
            stages=enc.stages,
            num_keypoints=enc.num_keypoints,
            feature_dim=enc.feature_dim,
            cond_hidden=enc.cond_hidden,
            trunk=enc.trunk,
            conv_channels=enc.conv_channels,
            conv_strides=enc.conv_strides,
            shift_px=enc.shift_px,
            camera_dropout=enc.camera_dropout,
        )
        source_dim = d if self.method.uses_history_source else 0
        jumps = self.method.jumps
        if config.network == "film_mlp":
            m = config.film_mlp
            self.net = FiLMMLP(
                horizon=w.horizon, sample_dim=d, source_dim=source_dim, obs_dim=self.encoder.out_dim,
                width=m.width, blocks=m.blocks, time_embed_dim=m.time_embed_dim,
                time_scale=config.unet.time_scale, dropout=m.dropout, step_embedding=jumps,
            )
        else:
            u = config.unet
            self.net = ConditionalUnet1D(
                sample_dim=d,
                source_dim=source_dim,
                obs_dim=self.encoder.out_dim,
                time_embed_dim=u.time_embed_dim,
                down_dims=u.down_dims,
                kernel_size=u.kernel_size,
                n_groups=u.n_groups,
                time_scale=u.time_scale,
                step_embedding=jumps,
            )

    # ------------------------------------------------------------------ parts
    def parameter_counts(self) -> dict[str, int]:
        enc = sum(p.numel() for p in self.encoder.parameters())
        net = sum(p.numel() for p in self.net.parameters())
        return {"unet": net, "encoder": enc, "total": enc + net}

    def source(self, batch: dict) -> torch.Tensor:
        """The method's x0 input: the (possibly projected) normalized history for Temporal Policy."""
        x0 = batch["x0"]
        return self.method.source(x0) if self.method.uses_history_source else x0

    def state_cond(self, batch: dict) -> torch.Tensor | None:
        return batch["x0"][:, -self.state_cond_steps :] if self.state_cond_steps else None

    def encode(self, batch: dict, crop_offsets: torch.Tensor | None = None) -> torch.Tensor | None:
        return self.encoder(batch.get("images") or {}, batch.get("low_dim"), self.state_cond(batch), crop_offsets)

    def draw_crop_offsets(self, batch: int, generator: torch.Generator) -> torch.Tensor | None:
        """Random-crop offsets (B, cameras, 2) for a training batch, or None without cameras."""
        cams = self.encoder.cameras
        if not cams:
            return None
        cols = []
        for cam in cams:
            rh, rw = self.encoder.crop_range(cam)
            cols.append(
                torch.stack(
                    [torch.randint(0, rh + 1, (batch,), generator=generator),
                     torch.randint(0, rw + 1, (batch,), generator=generator)],
                    dim=-1,
                )
            )
        return torch.stack(cols, dim=1)

    def draw_training_noise(self, batch: int, generator: torch.Generator) -> dict:
        noise = self.method.draw_training_noise(batch, (self.horizon, self.state_dim), generator)
        noise["crop"] = self.draw_crop_offsets(batch, generator)
        return noise

    # ------------------------------------------------------------------ training
    def forward(self, batch: dict, noise: dict) -> torch.Tensor:
        """The training loss: mean squared error of the network against the method's target. With shortcut
        training the bootstrap rows' target comes from the network itself (no gradient through it)."""
        x0 = self.source(batch)
        cond = self.encode(batch, noise.get("crop"))
        ex = self.method.training_example(x0, batch["x1"], noise)
        source = x0 if self.method.uses_history_source else None
        pred = self.net(ex.sample, ex.time, source, cond, step=ex.step)
        target = ex.target
        if ex.bootstrap is not None and bool(ex.bootstrap.any()):
            rows = ex.bootstrap
            src = None if source is None else source[rows]
            obs = None if cond is None else cond[rows].detach()
            with torch.no_grad():
                boot = self.method.bootstrap_target(lambda x, lam, step: self.net(x, lam, src, obs, step=step), ex, x0)
            target = target.clone()
            target[rows] = boot
        return F.mse_loss(pred, target)

    # ------------------------------------------------------------------ inference
    def make_field(
        self, x0: torch.Tensor, cond: torch.Tensor | None, time_cache: dict | None = None, body=None
    ) -> Field:
        """The network as a Field with hoisted conditioning: obs FiLM terms once, time FiLM terms per lambda
        from `time_cache` (filled on first use; valid while the weights do not change). `body` replaces the
        U-Net's convolutional body (same signature as forward_with_film), e.g. an ONNX Runtime session."""
        body = body or self.net.forward_with_film
        obs_terms = self.net.obs_film(cond)
        source = x0 if self.method.uses_history_source else None
        cache = {} if time_cache is None else time_cache
        device = x0.device

        def field(x: torch.Tensor, lam: float, step: float = 0.0) -> torch.Tensor:
            key = (float(lam), float(step))
            terms = cache.get(key)
            if terms is None:
                lam_t = torch.full((1,), key[0], device=device, dtype=x.dtype)
                terms = self.net.time_film(lam_t, torch.full_like(lam_t, key[1]))
                cache[key] = terms
            return body(x, source, self.net.combine_film(terms, obs_terms))

        return field

    def plain_field(self, x0: torch.Tensor, cond: torch.Tensor | None) -> Field:
        """The network as a Field, eager and unhoisted: a full forward (time embedding + FiLM) per call."""
        source = x0 if self.method.uses_history_source else None

        def field(x: torch.Tensor, lam: float, step: float = 0.0) -> torch.Tensor:
            lam_t = torch.full((x.shape[0],), float(lam), device=x.device, dtype=x.dtype)
            return self.net(x, lam_t, source, cond, step=torch.full_like(lam_t, float(step)))

        return field

    @torch.no_grad()
    def sample(
        self,
        batch: dict,
        nfe: int | None = None,
        sampler: str | None = None,
        noise_scale: float | None = None,
        generator: torch.Generator | None = None,
        return_trajectory: bool = False,
        time_cache: dict | None = None,
    ) -> SampleResult:
        x0 = self.source(batch)
        cond = self.encode(batch)
        field = self.make_field(x0, cond, time_cache)
        return self.method.sample(field, x0, nfe, sampler, noise_scale, generator, return_trajectory)

#!/usr/bin/env python3
"""Training throughput of the camera policy: samples per second of one optimizer step per encoder recipe.

    python tools/bench_train.py                  # the cell_sim cameras, batch 256, 1 and 2 threads
    python tools/bench_train.py --threads 2 --steps 8

Each row builds the policy of a preset (the drift network and the conditioning encoder as the preset has them)
with one camera-encoder recipe on the spec's cameras, and times full training steps (encode both cameras' frames
of the observation window with the random crop / shift, the method's loss, backward, AdamW) on a synthetic batch
of the policy's own input shapes: what tools/train.py spends per step apart from indexing the cached frames.
Printed per row: the image size each encoder sees, its spatial-softmax map, its parameters, samples/s. Run it
alone on the machine; compare rows within one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import torch

from tp_policy_node.data.layout import DataLayout
from tp_policy_node.policy.config import EncoderConfig, PolicyConfig, preset
from tp_policy_node.policy.model import PolicyModel
from tp_wam_bridge.cell_spec import CellSpec, load_cell_spec

# The cpu preset's camera encoder until issue 29: a ResNet-18-shaped trunk of width 16 on the whole frame at
# 96x96 (the spec's old policy size), resized to 48x48 and cropped to 44x44.
OLD_CPU_ENCODER = EncoderConfig(width=16, stages=4, num_keypoints=32, feature_dim=64, resize=(48, 48), crop=(44, 44),
                                cond_hidden=(256, 256))


def whole_frames_96(spec: CellSpec) -> CellSpec:
    """The spec as it was before its region of interest: every camera's whole frame at 96x96."""
    d = spec.to_dict()
    for cam in d["cameras"]:
        cam.update(policy_width=96, policy_height=96, policy_roi=None)
    return CellSpec.from_dict(d)


def recipes(spec: CellSpec) -> list[tuple[str, PolicyConfig, CellSpec]]:
    cpu = preset("cpu")
    paper = preset("paper")
    return [
        ("cpu preset before (ResNet-18 w16, whole frame 96 -> 48 -> crop 44)",
         dataclasses.replace(cpu, encoder=OLD_CPU_ENCODER), whole_frames_96(spec)),
        ("cpu preset now (conv keypoints, front region 108x72, wrist 64x48, shift 4)", cpu, spec),
        ("paper encoder (ResNet-18 w64, crop 84) with the cpu drift net",
         dataclasses.replace(cpu, encoder=paper.encoder), whole_frames_96(spec)),
    ]


def feature_maps(model: PolicyModel) -> dict[str, tuple[int, int]]:
    maps = {}
    with torch.no_grad():
        for cam, enc in model.encoder.image_encoders.items():
            h, w = model.encoder.crop_hw[cam]
            maps[cam] = tuple(enc.trunk(torch.zeros(1, 3, h, w)).shape[-2:])
    return maps


def bench(config: PolicyConfig, spec: CellSpec, batch: int, steps: int) -> tuple[float, PolicyModel]:
    layout = DataLayout.from_spec(spec)
    model = PolicyModel(config, layout)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    w = layout.windows
    gen = torch.Generator().manual_seed(0)
    data = {
        "x0": torch.randn(batch, w.horizon, layout.state_dim),
        "x1": torch.randn(batch, w.horizon, layout.state_dim),
        "low_dim": torch.randn(batch, w.obs_window, layout.low_dim_dim) if layout.low_dim_dim else None,
        "images": {c.name: torch.randint(0, 256, (batch, w.obs_window, *model.encoder.image_hw[c.name], 3),
                                         dtype=torch.uint8, generator=gen) for c in layout.cameras},
    }

    def step():
        loss = model(data, model.draw_training_noise(batch, gen))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    step()  # warm-up
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return batch * steps / (time.perf_counter() - t0), model


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--spec", default="cell_sim", help="cell spec with cameras (default cell_sim)")
    parser.add_argument("--batch", type=int, default=256, help="samples per training step (default 256)")
    parser.add_argument("--steps", type=int, default=6, help="timed steps per row (default 6)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts (default 1 2)")
    args = parser.parse_args(argv)
    spec = load_cell_spec(args.spec)
    if not spec.policy_cameras:
        print(f"bench_train.py: spec {spec.name!r} has no policy cameras", file=sys.stderr)
        return 2
    print(f"batch {args.batch}, {args.steps} timed steps per row, torch {torch.__version__}")
    print("| recipe | threads | encoder input (h x w) | spatial-softmax map | encoder params | samples/s |")
    print("|---|---|---|---|---|---|")
    for threads in args.threads:
        torch.set_num_threads(threads)
        for name, config, rspec in recipes(spec):
            rate, model = bench(config, rspec, args.batch, args.steps)
            sizes = ", ".join(f"{c} {h}x{w}" for c, (h, w) in model.encoder.crop_hw.items())
            maps = ", ".join(f"{c} {h}x{w}" for c, (h, w) in feature_maps(model).items())
            params = sum(p.numel() for p in model.encoder.image_encoders.parameters())
            print(f"| {name} | {threads} | {sizes} | {maps} | {params / 1e6:.2f}M | {rate:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

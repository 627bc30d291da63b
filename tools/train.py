#!/usr/bin/env python3
"""Train a Temporal Policy (or a CFM / DDPM baseline) on a dataset file.

    python tools/train.py --data runs/data/sim.hdf5 --out runs/train/tp            # cpu preset, Temporal Policy
    python tools/train.py --data ... --out ... --method cfm --steps 3000
    python tools/train.py --config my_train.yaml --out runs/train/x --set policy.method.eps=0.5
    python tools/train.py --data ... --out ... --resume                            # continue the run exactly
    python tools/train.py --data ... --out ... --resume-or-start                   # continue, or start if none
    python tools/train.py --config <teacher>/train_config.yaml --out runs/train/tp_1step --steps 1000 \
        --set distill.teacher=<teacher run> --set optim.lr=0.0003   # a one-step student (train/distill.py)
    torchrun --nproc-per-node 4 tools/train.py --preset paper --data ... --out ...  # multi-GPU / multi-node DDP

The config is tp_policy_node.train.config.TrainConfig: a preset (cpu | paper | dp) with the YAML's and the flags'
values on top; it is saved as <out>/train_config.yaml and inside every checkpoint. Checkpoints go to
<out>/checkpoints/step_*/ (safetensors + JSON); <out>/log.jsonl, log.csv and loss.png follow the run. The
network's parameter counts are printed first; a JSON summary is the last line of output.
"""

from __future__ import annotations

import argparse
import json
import sys

import yaml

from tp_policy_node.checkpoint import CheckpointError
from tp_policy_node.data.dataset_file import DatasetError
from tp_policy_node.train.config import load_train_config, set_dotted, set_items
from tp_policy_node.train.distributed import init_distributed, shutdown
from tp_policy_node.train.trainer import Trainer
from tp_wam_bridge.config_io import ConfigError, to_dict


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", help="training config YAML (values on top of its preset)")
    p.add_argument("--data", help="dataset HDF5 file (data.path)")
    p.add_argument("--out", required=True, help="run directory (checkpoints, logs, plots)")
    p.add_argument("--preset", choices=["cpu", "paper", "dp"], help="network/training preset (default: cpu)")
    p.add_argument("--method", choices=["temporal", "cfm", "ddpm"], help="generative method (default: temporal)")
    p.add_argument("--steps", type=int, help="optimizer steps")
    p.add_argument("--batch-size", type=int, help="global batch size")
    p.add_argument("--seed", type=int)
    p.add_argument("--device", help="auto | cpu | cuda | cuda:N")
    p.add_argument("--threads", type=int, help="torch intra-op threads")
    p.add_argument("--time-limit-s", type=float, help="stop early (with a checkpoint) after this long")
    p.add_argument("--resume", action="store_true",
                   help="continue from the latest checkpoint in --out; refused (exit 2) when --out has none")
    p.add_argument("--resume-or-start", action="store_true",
                   help="continue from the latest checkpoint in --out, or start at step 0 when there is none (said)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config key, e.g. --set policy.method.eps=0.5 (value parsed as YAML)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    return p.parse_args(argv)


def overrides_from(args: argparse.Namespace) -> dict:
    over: dict = {}
    simple = {"data.path": args.data, "preset": args.preset, "policy.method.name": args.method,
              "steps": args.steps, "batch_size": args.batch_size, "seed": args.seed, "device": args.device,
              "threads": args.threads, "time_limit_s": args.time_limit_s}
    for key, value in simple.items():
        if value is not None:
            set_dotted(over, key, value)
    if args.no_progress:
        over["progress"] = False
    return set_items(over, args.set)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        config = load_train_config(args.config, overrides_from(args))
    except ConfigError as exc:
        print(f"train.py: config error: {exc}", file=sys.stderr)
        return 2
    if args.print_config:
        print(yaml.safe_dump(to_dict(config), sort_keys=False))
        return 0
    if not config.data.path:
        print("train.py: no dataset: give --data or data.path in the config", file=sys.stderr)
        return 2
    ctx = init_distributed(config.device)
    try:
        try:
            trainer = Trainer(config, args.out, resume=args.resume or args.resume_or_start, ctx=ctx,
                              start_if_no_checkpoint=args.resume_or_start)
        except (DatasetError, CheckpointError) as exc:  # a missing / corrupt dataset or checkpoint: say which
            print(f"train.py: {exc}", file=sys.stderr)
            return 2
        if ctx.is_main:
            counts = trainer.param_counts
            print(
                f"{config.policy.method.name} / preset {config.preset}: parameters {config.policy.network} "
                f"{counts['unet'] / 1e6:.2f}M, "
                f"encoder {counts['encoder'] / 1e6:.2f}M, total {counts['total'] / 1e6:.2f}M; "
                f"{len(trainer.train_set)} training windows from {len(trainer.train_names)} demos, "
                f"{len(trainer.valid_names)} validation demos"
                + (f"; resuming at step {trainer.start_step}" if trainer.start_step else "")
                + (f"; no checkpoint in {args.out} to resume: starting at step 0" if trainer.started_fresh else ""),
                flush=True,
            )
        result = trainer.run()
        if ctx.is_main:
            print(json.dumps({
                "checkpoint": str(result.checkpoint), "steps": result.steps, "loss": result.final_loss,
                "val_loss": result.val_loss, "samples_per_s": round(result.samples_per_s, 1),
                "wall_s": round(result.wall_s, 1), "parameters": trainer.param_counts,
            }))
    finally:
        shutdown(ctx)
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Trace the simulator's scene values over closed-loop episodes of a checkpoint (where its error arises).

    python tools/trace_scene.py --ckpt runs/hang/train/temporal --seeds 100006 100021 --task hang
    python tools/trace_scene.py --ckpt RUN --seeds 100000 --values mug_z grasp_in_mug_x --every-s 0.1

Each episode is the evaluation's own (tools/evaluate.py: the same cell, bridge, scheduler and latency; --config
takes its EvalConfig YAML, e.g. a main job's eval/<run>.eval_config.yaml). Printed per episode: its outcome, then
one line per --every-s of simulated time: the time, the traced values (metres shown as cm), the task phase and the
fingers' angle. The names are those of tp_wam_bridge.sim.scene_state.SCENE_STATE_NAMES (default: the handle's
hole in the peg's frame, hang). With --chunks, also every chunk's rows of the named state columns (the spec's
`state_names`, e.g. bhand_grasp_vel: whether the policy commits to letting go). Exit status: 0 traced, 2 bad
arguments or a checkpoint that does not fit the cell.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tp_policy_node.checkpoint import CheckpointError, read_policy_meta, resolve_checkpoint_dir
from tp_policy_node.evaluation.config import EvalConfig
from tp_policy_node.evaluation.runner import checkpoint_sim_spec, load_policy, resolve_cell
from tp_policy_node.evaluation.trace import trace_episode
from tp_wam_bridge.config_io import ConfigError, load_yaml
from tp_wam_bridge.control.config import load_bridge_config
from tp_wam_bridge.sim.config import TASKS, SimCellConfig, load_sim_config, with_task

DEFAULT_VALUES = ("hole_along_peg", "hole_across_peg", "hole_above_peg")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", required=True, help="checkpoint directory or training run directory (its latest)")
    p.add_argument("--seeds", type=int, nargs="+", required=True, help="scene seeds of the episodes")
    p.add_argument("--values", nargs="+", default=list(DEFAULT_VALUES),
                   help=f"scene value names to trace (default: {' '.join(DEFAULT_VALUES)})")
    p.add_argument("--every-s", type=float, default=0.2, help="simulated seconds between lines (default 0.2)")
    p.add_argument("--chunks", nargs="+", default=[], metavar="COLUMN",
                   help="state columns to print for every chunk (its observation time, then its rows)")
    p.add_argument("--task", choices=TASKS, help="task of the simulated cell (default: the sim config's)")
    p.add_argument("--spec", help="cell spec (default: the checkpoint's if it is a simulated cell's, else cell_sim)")
    p.add_argument("--config", type=Path, help="EvalConfig YAML (default: the evaluation's defaults)")
    p.add_argument("--sim-config", type=Path, help="SimCellConfig YAML (default: the built-in cell)")
    p.add_argument("--bridge-config", type=Path, help="BridgeConfig YAML (default: the shipped one)")
    args = p.parse_args(argv)
    try:
        sim = with_task(load_sim_config(args.sim_config) if args.sim_config else SimCellConfig(), args.task)
        bridge = load_bridge_config(args.bridge_config) if args.bridge_config else None
        meta = read_policy_meta(resolve_checkpoint_dir(args.ckpt))
        spec, sim, bridge = resolve_cell(args.spec or checkpoint_sim_spec(meta), sim, bridge)
        config = load_yaml(EvalConfig, args.config) if args.config else EvalConfig()
        config.validate()
        policy = load_policy(args.ckpt, spec, backend=config.backend)
        names = tuple(args.values)
        for seed in args.seeds:
            chunks = []
            result, rows = trace_episode(policy, spec, seed, config, sim, bridge, names, args.every_s,
                                         tuple(args.chunks), chunks)
            print(f"scene {seed}: {'success' if result.success else 'failed'}, phase {result.phase}, "
                  f"{result.end_reason}")
            print("   t [s]  " + "  ".join(f"{n:>16s}" for n in names) + "  phase     finger [rad]")
            for r in rows:
                cells = "  ".join(f"{100 * v:13.1f} cm" if _metres(n) else f"{v:16.3f}"
                                  for n, v in zip(names, r.values, strict=True))
                print(f"  {r.t_s:6.2f}  {cells}  {r.phase:8s}  {r.finger_rad:.2f}")
            for c in chunks:
                for name, column in zip(args.chunks, c.values.T, strict=True):
                    print(f"  chunk {c.stamp_s:6.2f}  {name}: " + " ".join(f"{v:.2f}" for v in column))
    except (ConfigError, CheckpointError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def _metres(name: str) -> bool:
    return not any(k in name for k in ("handle_", "up_", "dir_"))  # the unit vectors are not lengths


if __name__ == "__main__":
    sys.exit(main())

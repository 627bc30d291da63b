#!/usr/bin/env python3
"""Convert recorded ROS 2 bags (MCAP, zstd-chunked MCAP, sqlite3) into a training dataset on the policy grid.

    tools/convert_bags.py BAG_OR_DIR... --spec cell_real --out data/mug_hang.hdf5 [--workers 4] [--config conv.yaml]

One demo per bag unless the episode rule splits it (gaps, arbitration mode changes, a marker topic). The
dataset carries the cell spec, the converter config and per-demo provenance; a summary (demos, ticks, rates
measured per topic, gaps, every dropped tick and why) is printed and saved as <out stem>.summary.json.
Exit status: 0 when the dataset was written, 1 when nothing was converted (or, with --strict, a bag failed).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from tp_policy_node.data.bag_reader import BagError, find_bags
from tp_policy_node.data.converter import ConverterConfig, convert_bags, format_summary, summary_path
from tp_policy_node.data.task import TaskMismatchError
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError, load_yaml


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bags", nargs="+", help="bag folders, .mcap / .db3 files, or folders of bags")
    p.add_argument("--spec", default="cell_sim",
                   help="cell spec YAML or built-in name (cell_sim, cell_real, cell_sim_privileged)")
    p.add_argument("--out", required=True, help="dataset file to write (.hdf5)")
    p.add_argument("--workers", type=int, default=1, help="bags converted in parallel (processes)")
    p.add_argument("--config", help="converter config YAML (ConverterConfig: episodes, stamp policies, ...)")
    p.add_argument("--on-gap", choices=["split", "drop"], help="override episodes.on_gap")
    p.add_argument("--backward-stamps", choices=["drop", "fail"],
                   help="override backward_stamps: drop messages whose stamp goes back (default, counted in the "
                        "summary) or fail the bag")
    p.add_argument("--hand-command-from", choices=["applied", "hand_joint_states"],
                   help="override hand_command_from: read the applied hand command from /bhand/command_applied "
                        "(default) or derive it from the hand's joint states (bags of the raw drivers)")
    p.add_argument("--min-demo-s", type=float, help="override episodes.min_demo_s")
    p.add_argument("--no-salvage", action="store_true", help="skip truncated bags instead of salvaging them")
    p.add_argument("--strict", action="store_true", help="write nothing if any bag fails")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    try:
        spec = load_cell_spec(args.spec)
        config = load_yaml(ConverterConfig, args.config) if args.config else ConverterConfig()
        episodes = config.episodes
        if args.on_gap:
            episodes = dataclasses.replace(episodes, on_gap=args.on_gap)
        if args.min_demo_s is not None:
            episodes = dataclasses.replace(episodes, min_demo_s=args.min_demo_s)
        config = dataclasses.replace(config, episodes=episodes, salvage=config.salvage and not args.no_salvage)
        if args.backward_stamps:
            config = dataclasses.replace(config, backward_stamps=args.backward_stamps)
        if args.hand_command_from:
            config = dataclasses.replace(config, hand_command_from=args.hand_command_from)
        bags = find_bags(args.bags)
    except (ConfigError, BagError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.workers < 1:
        print("error: --workers must be >= 1", file=sys.stderr)
        return 2
    try:
        summary = convert_bags(bags, spec, args.out, config, workers=args.workers, progress=not args.quiet,
                               strict=args.strict)
    except TaskMismatchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_summary(summary))
    print(f"summary: {summary_path(args.out)}")
    return 0 if summary["output"] else 1


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Check a recording before converting it: topics, types, counts, measured rates, gaps, stamp problems,
transport delays, and whether the bag satisfies the cell spec.

    tools/inspect_bag.py BAG [BAG...] [--spec cell_real] [--json report.json]

Joint states are decoded (every message) to report NaN / Inf per joint with its time span; images are not.
Errors are what the converter would refuse the bag for; warnings say what conversion will repair (drop
messages, split a demo at a gap) under the converter's policies (give the same --config / flags as to
tools/convert_bags.py). Exit status 0 when every bag satisfies the spec, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys

from tp_policy_node.data.bag_inspect import ConversionPolicies, format_inspection, inspect_bag
from tp_policy_node.data.bag_reader import BagError, find_bags
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError, atomic_write_text, load_yaml


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bags", nargs="+", help="bag folders, .mcap / .db3 files, or folders of bags")
    p.add_argument("--spec", default="cell_sim",
                   help="cell spec YAML or built-in name (cell_sim, cell_real, cell_sim_privileged)")
    p.add_argument("--config", help="converter config YAML: grade the bag by its policies")
    p.add_argument("--on-gap", choices=["split", "drop"], help="as tools/convert_bags.py --on-gap")
    p.add_argument("--backward-stamps", choices=["drop", "fail"], help="as tools/convert_bags.py --backward-stamps")
    p.add_argument("--hand-command-from", choices=["applied", "hand_joint_states"],
                   help="as tools/convert_bags.py --hand-command-from")
    p.add_argument("--json", help="also write the full report as JSON here")
    p.add_argument("--no-salvage", action="store_true", help="report truncated MCAP files as unreadable")
    args = p.parse_args(argv)
    try:
        spec = load_cell_spec(args.spec)
        from tp_policy_node.data.converter import ConverterConfig

        config = load_yaml(ConverterConfig, args.config) if args.config else ConverterConfig()
        policies = ConversionPolicies(
            on_gap=args.on_gap or config.episodes.on_gap,
            backward_stamps=args.backward_stamps or config.backward_stamps,
            duplicate_stamps=config.duplicate_stamps,
            non_finite_joints=config.non_finite_joints,
            hand_command_from=args.hand_command_from or config.hand_command_from,
        )
        bags = find_bags(args.bags)
    except (ConfigError, BagError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    reports, ok = [], True
    for bag in bags:
        try:
            ins = inspect_bag(bag, spec, salvage=not args.no_salvage, policies=policies)
        except BagError as exc:
            print(f"bag {bag}\n  ERROR: {exc}\n  satisfies the cell spec: no")
            reports.append({"bag": str(bag), "satisfies_spec": False, "errors": [str(exc)]})
            ok = False
            continue
        print(format_inspection(ins))
        reports.append(ins.to_dict())
        ok &= ins.ok
    if args.json:
        atomic_write_text(args.json, json.dumps(reports, indent=2) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

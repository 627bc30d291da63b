#!/usr/bin/env python3
"""Check a recording before converting it: topics, types, counts, measured rates, gaps, stamp problems,
transport delays, and whether the bag satisfies the cell spec.

    tools/inspect_bag.py BAG [BAG...] [--spec cell_real] [--json report.json]

Exit status 0 when every bag satisfies the spec, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys

from tp_policy_node.data.bag_inspect import format_inspection, inspect_bag
from tp_policy_node.data.bag_reader import BagError, find_bags
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError, atomic_write_text


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bags", nargs="+", help="bag folders, .mcap / .db3 files, or folders of bags")
    p.add_argument("--spec", default="cell_sim", help="cell spec YAML or built-in name")
    p.add_argument("--json", help="also write the full report as JSON here")
    p.add_argument("--no-salvage", action="store_true", help="report truncated MCAP files as unreadable")
    args = p.parse_args(argv)
    try:
        spec = load_cell_spec(args.spec)
        bags = find_bags(args.bags)
    except (ConfigError, BagError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    reports, ok = [], True
    for bag in bags:
        try:
            ins = inspect_bag(bag, spec, salvage=not args.no_salvage)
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

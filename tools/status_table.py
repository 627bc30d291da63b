#!/usr/bin/env python3
"""Render the project's current results (docs/results/status.yaml) into README.md and docs/results.md.

    python tools/status_table.py            # print the table
    python tools/status_table.py --write    # rewrite the status blocks of README.md and docs/results.md
    python tools/status_table.py --check    # exit 1 when a document's block is not the rendering (what the tests check)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tp_policy_node.pipeline.status import load_status, render_table, rendered_in, write_into
from tp_wam_bridge.config_io import ConfigError

ROOT = Path(__file__).resolve().parents[1]
STATUS = ROOT / "docs" / "results" / "status.yaml"
DOCUMENTS = (ROOT / "README.md", ROOT / "docs" / "results.md")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--write", action="store_true", help="rewrite the documents' status blocks")
    mode.add_argument("--check", action="store_true", help="fail when a block differs from the rendering")
    args = p.parse_args(argv)
    try:
        rows = load_status(STATUS)
    except ConfigError as exc:
        print(f"status_table.py: {exc}", file=sys.stderr)
        return 2
    table = render_table(rows)
    if not (args.write or args.check):
        print(table)
        return 0
    stale = []
    for doc in DOCUMENTS:
        if args.write:
            try:
                write_into(doc, rows)
            except ConfigError as exc:
                print(f"status_table.py: {exc}", file=sys.stderr)
                return 2
        elif rendered_in(doc.read_text()) != table:
            stale.append(str(doc.relative_to(ROOT)))
    if stale:
        print(f"status_table.py: not the rendering of {STATUS.relative_to(ROOT)}: {', '.join(stale)} "
              "(python tools/status_table.py --write)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""The main job on the simulated cell (placeholder until the pipeline stages land: see issue 8).

For now it runs what exists: loads the simulated cell spec and the tp_msgs interfaces and prints the layout.
"""

from __future__ import annotations

import argparse

from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.msgs.typestore import jazzy_typestore


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--spec", default="cell_sim", help="cell spec YAML or built-in name")
    args = parser.parse_args()
    spec = load_cell_spec(args.spec)
    store = jazzy_typestore()
    tp_types = sorted(t for t in store.types if t.startswith("tp_msgs/"))
    print(f"cell spec {spec.name}: state {list(spec.state_names)} (D = {spec.state_dim}), "
          f"cameras {[c.name for c in spec.policy_cameras]}, H = {spec.windows.horizon}, o = {spec.windows.overlap}")
    print(f"tp_msgs types registered in the Jazzy type store: {tp_types}")
    print("pipeline stages (demos, conversion, training, evaluation, report) are not built yet")


if __name__ == "__main__":
    main()

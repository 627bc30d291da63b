#!/usr/bin/env python3
"""Write URDF files of the WAM models (follower with hand, leader with its wrist exoskeleton) for viewers.

    python tools/export_urdf.py --out urdf/            # follower.urdf, leader.urdf
    python tools/export_urdf.py --out urdf/ --wrist-axes x y z
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tp_wam_bridge.config_io import atomic_write_text
from tp_wam_bridge.model.urdf import arm_to_urdf
from tp_wam_bridge.model.wam import DEFAULT_WRIST_AXES, follower_model, leader_model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--no-hand", action="store_true", help="follower without the BarrettHand mass")
    parser.add_argument("--wrist-axes", nargs=3, default=list(DEFAULT_WRIST_AXES),
                        help="leader exoskeleton axes in the forearm frame: x, y, z, -x, ... (default z y z)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for filename, arm in (("follower.urdf", follower_model(with_hand=not args.no_hand)),
                          ("leader.urdf", leader_model(wrist_axes=args.wrist_axes))):
        path = args.out / filename
        atomic_write_text(path, arm_to_urdf(arm))
        print(f"wrote {path} ({arm.name}: {arm.nq} joints {', '.join(arm.joint_names)})")


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Compare the simulated follower of a replay with the recorded follower, per joint.

    tools/compare_replay.py REPLAY_BAG                      # a bag recorded by replay.launch.py record:=...
    tools/compare_replay.py REPLAY_BAG --reference-bag DEMO_BAG
    tools/compare_replay.py REPLAY_BAG --max-rms 0.02 --json report.json

By default both streams come from REPLAY_BAG: the live follower topic of the cell spec and its replayed
recording under /recorded (see tp_wam_bridge/serve/launch_plan.py). Stamps are header stamps; the reference
is interpolated at the follower's stamps. Exit status 1 when --max-rms is given and exceeded.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tp_policy_node.data.bag_reader import BagError, BagSource
from tp_policy_node.data.joint_state_batch import JointStateBatchDecoder
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError, atomic_write_text
from tp_wam_bridge.msgs.convert import MessageError
from tp_wam_bridge.msgs.typestore import jazzy_typestore
from tp_wam_bridge.replay.compare import JointStream, compare_streams
from tp_wam_bridge.serve.launch_plan import recorded


def read_joint_stream(bag: Path, topic: str, names: tuple[str, ...], label: str) -> JointStream:
    with BagSource(bag) as src:
        if topic not in src.topics:
            raise BagError(f"{bag}: no topic {topic} (topics: {', '.join(sorted(src.topics))})")
        datas = [raw.data for raw in src.messages([topic])]
    batch = JointStateBatchDecoder(names, jazzy_typestore()).decode(datas)
    return JointStream(batch.stamps_s, batch.position, names, label)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", type=Path, help="bag with the simulated (live) follower stream")
    p.add_argument("--reference-bag", type=Path, help="bag with the recorded follower (default: the same bag)")
    p.add_argument("--spec", default="cell_sim", help="cell spec (built-in name or YAML)")
    p.add_argument("--actual-topic", help="default: the spec's follower topic")
    p.add_argument("--reference-topic", help="default: /recorded<follower topic>, or the follower topic of "
                   "--reference-bag")
    p.add_argument("--max-gap", type=float, default=0.05, help="reference gaps longer than this are skipped [s]")
    p.add_argument("--max-lag", type=float, default=0.2, help="search a time shift up to this [s] (0: off)")
    p.add_argument("--max-rms", type=float, help="fail (exit 1) when the total RMS exceeds this [rad]")
    p.add_argument("--json", type=Path, help="also write the report as JSON here")
    args = p.parse_args(argv)
    try:
        spec = load_cell_spec(args.spec)
        names = spec.follower.joints
        actual_topic = args.actual_topic or spec.follower.topic
        ref_bag = args.reference_bag or args.bag
        ref_topic = args.reference_topic or (spec.follower.topic if args.reference_bag else recorded(actual_topic))
        actual = read_joint_stream(args.bag, actual_topic, names, f"{actual_topic} ({args.bag.name})")
        reference = read_joint_stream(ref_bag, ref_topic, names, f"{ref_topic} ({ref_bag.name})")
        report = compare_streams(actual, reference, max_gap_s=args.max_gap, max_lag_s=args.max_lag)
    except (BagError, ConfigError, MessageError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(report.table())
    if args.json:
        atomic_write_text(args.json, report.to_json() + "\n")
    if args.max_rms is not None and report.total_rms_rad > args.max_rms:
        print(f"FAIL: total rms {report.total_rms_rad:.5f} rad > {args.max_rms} rad", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

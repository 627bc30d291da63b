#!/usr/bin/env python3
"""Replay a recorded demo against the simulated WAM, in lockstep, without ROS.

    tools/replay.py demos/demo_012
    tools/replay.py demos/demo_012 --ckpt runs/mug/checkpoints/LATEST --json replay_012.json

The recorded leader stream drives the simulated follower through the bridge core (as on the cell); the
simulated follower is compared with the recorded one, per joint. With --ckpt the checkpoint also runs on the
recorded observations, tick by tick through the policy node's own tick logic, and its action error against
what the recording did next is reported. The ROS version of the same replay is
`ros2 launch tp_wam_bridge replay.launch.py bag:=...` (docs/ros_bringup.md).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from tp_policy_node.data.bag_reader import BagError, BagSource
from tp_policy_node.data.joint_state_batch import JointStateBatchDecoder
from tp_wam_bridge.cell_spec import CellSpec, load_cell_spec
from tp_wam_bridge.config_io import ConfigError, atomic_write_text
from tp_wam_bridge.control.config import load_bridge_config
from tp_wam_bridge.msgs.convert import MessageError, msg_to_hand_command
from tp_wam_bridge.msgs.typestore import jazzy_typestore
from tp_wam_bridge.replay.compare import JointStream
from tp_wam_bridge.replay.lockstep import RecordedDemo, replay_demo
from tp_wam_bridge.sim.config import load_sim_config


def load_recorded_demo(bag: Path, spec: CellSpec) -> RecordedDemo:
    """The leader, follower and hand-command streams of a recorded demo bag (header stamps)."""
    store = jazzy_typestore()
    with BagSource(bag) as src:
        streams = {}
        for role, group in (("leader", spec.leader), ("follower", spec.follower)):
            if group.topic not in src.topics:
                raise BagError(f"{bag}: no {role} topic {group.topic} (topics: {', '.join(sorted(src.topics))})")
            datas = [raw.data for raw in src.messages([group.topic])]
            batch = JointStateBatchDecoder(group.joints, store).decode(datas, allow_nan=False)
            order = np.argsort(batch.stamps_s, kind="stable")
            t, q = batch.stamps_s[order], batch.position[order]
            keep = np.concatenate([[True], np.diff(t) > 0])  # a duplicated stamp carries no information
            streams[role] = JointStream(t[keep], q[keep], group.joints, f"recorded {role} ({group.topic})")
        # What the bridge applied is what the operator commanded and the bridge let through.
        hand_topic = next((t for t in (spec.hand.applied_topic, spec.hand.command_topic) if t in src.topics), None)
        commands = []
        if hand_topic is not None:
            for raw in src.messages([hand_topic]):
                commands.append(msg_to_hand_command(store.deserialize_cdr(bytes(raw.data), raw.msgtype)))
        commands.sort(key=lambda c: c.stamp_s)
    return RecordedDemo(streams["leader"], streams["follower"], tuple(commands), name=bag.name)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", type=Path, help="a recorded demo (rosbag2 folder, MCAP or sqlite3)")
    p.add_argument("--spec", default="cell_sim", help="cell spec the demo was recorded with")
    p.add_argument("--bridge-config", type=Path, help="bridge gains/limits YAML (default: the built-in)")
    p.add_argument("--sim-config", type=Path, help="simulated cell YAML (default: the built-in)")
    p.add_argument("--seed", type=int, default=0, help="scene seed of the simulated cell")
    p.add_argument("--ckpt", help="also run this checkpoint on the recorded observations")
    p.add_argument("--device", default="cpu")
    p.add_argument("--nfe", type=int, default=10)
    p.add_argument("--sampler", default=None)
    p.add_argument("--every", type=int, default=1, help="run the policy every N-th tick (default: every tick)")
    p.add_argument("--json", type=Path, help="also write the results as JSON here")
    args = p.parse_args(argv)
    try:
        spec = load_cell_spec(args.spec)
        demo, left_out = load_recorded_demo(args.bag, spec).longest_stretch(spec.resample.max_joint_gap_s)
        for part in left_out:
            print(f"note: replaying the leader's longest stretch without a gap over "
                  f"{spec.resample.max_joint_gap_s} s; left out {part}")
        bridge = load_bridge_config(args.bridge_config)
        sim = load_sim_config(args.sim_config) if args.sim_config else None
        result = replay_demo(demo, spec, bridge, sim, seed=args.seed)
    except (BagError, ConfigError, MessageError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(result.summary())
    print(result.tracking.table())
    report = {"bag": str(args.bag), "tracking": result.tracking.to_dict(),
              "modes": [{"t_s": t, "mode": m.name, "reason": r} for t, m, r in result.modes],
              "real_time_factor": result.run.real_time_factor}
    if args.ckpt:
        from tp_policy_node.serve.recorded import action_error, run_policy_on_bag
        from tp_policy_node.serve.ticker import TickSettings

        try:
            run = run_policy_on_bag(args.bag, args.ckpt, device=args.device, every=args.every,
                                    settings=TickSettings(nfe=args.nfe, sampler=args.sampler))
            error = action_error(run)
        except (BagError, ConfigError, MessageError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(error.table())
        report["policy"] = error.to_dict()
    if args.json:
        atomic_write_text(args.json, json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

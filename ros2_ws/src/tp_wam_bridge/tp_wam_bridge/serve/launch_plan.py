"""What the launch files run, computed from the cell spec without ROS (the launch files stay declarative).

Replay against the simulated WAM (`ros2 launch tp_wam_bridge replay.launch.py bag:=...`): `ros2 bag play`
republishes a recorded demo with its clock; the streams the live bridge itself publishes are moved to
`/recorded/...` so they do not collide with the bridge's, and the recorded applied hand commands become the
bridge's hand commands. The simulated leader follows `/recorded<leader topic>` kinematically, so the
recorded leader motion drives the simulated follower through the real bridge; the recorded cameras feed the
policy unchanged. Recording the replay (`record:=true`) keeps both follower streams side by side for
`tools/compare_replay.py`.
"""

from __future__ import annotations

from tp_wam_bridge.cell_spec import CellSpec

RECORDED_PREFIX = "/recorded"


def recorded(topic: str) -> str:
    """Where a recorded stream that the live graph also publishes is replayed: /recorded/<topic>."""
    return RECORDED_PREFIX + (topic if topic.startswith("/") else "/" + topic)


def replay_remaps(spec: CellSpec) -> dict[str, str]:
    """Bag topic -> replayed topic, for the streams the bridge and the policy publish themselves."""
    remaps = {
        spec.leader.topic: recorded(spec.leader.topic),
        spec.follower.topic: recorded(spec.follower.topic),
        spec.hand.state.topic: recorded(spec.hand.state.topic),
        spec.topics.arbitration: recorded(spec.topics.arbitration),
        spec.topics.action_chunk: recorded(spec.topics.action_chunk),
        # What the bridge applied during the demo is what the operator commanded: replay it as the command.
        spec.hand.applied_topic: spec.hand.command_topic,
        # The operator's own commands were applied already (above): keep them out of the live graph.
        spec.hand.command_topic: recorded(spec.hand.command_topic),
    }
    return remaps


def bag_play_command(bag: str, spec: CellSpec, rate: float = 1.0, clock_hz: float = 500.0,
                     loop: bool = False) -> list[str]:
    """`ros2 bag play` of a recorded demo for the replay (publishes the bag's clock on /clock)."""
    if not rate > 0:
        raise ValueError(f"replay rate must be > 0, got {rate}")
    cmd = ["ros2", "bag", "play", str(bag), "--rate", f"{rate:g}", "--clock", f"{clock_hz:g}"]
    if loop:
        cmd.append("--loop")
    cmd.append("--remap")
    cmd.extend(f"{src}:={dst}" for src, dst in replay_remaps(spec).items())
    return cmd


def spec_topics(spec: CellSpec, cameras: bool = True) -> list[str]:
    """Every topic of a demo recording of this cell, in the architecture's order."""
    topics = [spec.leader.topic, spec.follower.topic, spec.hand.state.topic, spec.hand.command_topic,
              spec.hand.applied_topic, spec.topics.action_chunk, spec.topics.arbitration]
    if cameras:
        topics += [c.topic for c in spec.cameras]
    return topics


def replay_record_topics(spec: CellSpec) -> list[str]:
    """What a recording of a replay needs for the comparison: both follower streams, modes, chunks."""
    return [spec.follower.topic, recorded(spec.follower.topic), spec.leader.topic, recorded(spec.leader.topic),
            spec.hand.state.topic, recorded(spec.hand.state.topic), spec.topics.arbitration,
            spec.topics.action_chunk]


def bag_record_command(out: str, topics: list[str], use_sim_time: bool, storage: str = "mcap") -> list[str]:
    """`ros2 bag record` of `topics` into `out` (MCAP; sim time when the graph runs on /clock)."""
    cmd = ["ros2", "bag", "record", "-o", str(out), "-s", storage]
    if use_sim_time:
        cmd.append("--use-sim-time")
    return cmd + list(topics)

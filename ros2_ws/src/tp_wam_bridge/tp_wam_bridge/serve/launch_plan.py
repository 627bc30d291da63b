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


def replay_record_topics(spec: CellSpec) -> list[str]:
    """What a recording of a replay needs for the comparison: both follower streams, modes, chunks."""
    return [spec.follower.topic, recorded(spec.follower.topic), spec.leader.topic, recorded(spec.leader.topic),
            spec.hand.state.topic, recorded(spec.hand.state.topic), spec.topics.arbitration,
            spec.topics.action_chunk]


def demo_topics(spec: CellSpec) -> list[str]:
    """The topics a demo recording of this cell needs: every topic of the spec, then the action chunk (policy
    rollouts are recorded the same way). The converter's list (tp_policy_node.data.bag_inspect.
    recording_topics), computed here without it so the recorder helper needs nothing of the learning side."""
    topics = [spec.follower.topic, spec.leader.topic, spec.hand.state.topic, spec.hand.applied_topic,
              spec.hand.command_topic, *(c.topic for c in spec.cameras), spec.topics.arbitration]
    if spec.scene is not None:  # the simulated cell's privileged scene state (sim_cell publishes it)
        topics.append(spec.scene.topic)
    if spec.topics.action_chunk not in topics:
        topics.append(spec.topics.action_chunk)
    return list(dict.fromkeys(topics))


def bag_record_command(out: str, topics: list[str], use_sim_time: bool) -> list[str]:
    """`ros2 bag record` of `topics` into `out`, the way tools/record_demo.sh records demos (MCAP, zstd
    chunks); with sim time when the graph runs on /clock. Demo topics: `tp_policy_node.data.bag_inspect.
    recording_topics(spec)`, the converter's own list."""
    cmd = ["ros2", "bag", "record", "-o", str(out), "-s", "mcap", "--storage-preset-profile", "zstd_fast"]
    if use_sim_time:
        cmd.append("--use-sim-time")
    return cmd + ["--topics", *topics]

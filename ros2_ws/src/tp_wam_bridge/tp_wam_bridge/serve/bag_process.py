"""bag_process: the `ros2 bag` processes of the launch files, their topic lists computed from the cell spec.

    bag_process record-demo --spec cell_sim --out demos/sim_000 [--use-sim-time true]
    bag_process record-replay --spec cell_sim --out replays/r0
    bag_process play-replay --spec cell_sim --bag demos/sim_000 [--rate 1.0]

`ros2 launch` runs launch files under ROS's own interpreter (on Ubuntu /usr/bin/python3, which does not see
the project's venv), so the launch files import nothing but launch, launch_ros and the standard library; what
needs the cell spec runs here, in the package's own interpreter, and then *becomes* `ros2 bag` (exec: the same
process, so launch's Ctrl-C / SIGTERM reach the recorder directly and nothing is left behind).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys

from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.serve.launch_plan import bag_play_command, bag_record_command, demo_topics, replay_record_topics

EXIT_USAGE = 2


def _truthy(text: str) -> bool:
    value = text.strip().lower()
    if value not in ("true", "false", "1", "0", "yes", "no"):
        raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")
    return value in ("true", "1", "yes")


def command(argv: list[str] | None = None) -> list[str]:
    """The `ros2 bag ...` command line for `argv` (raises SystemExit on bad arguments, ConfigError on a bad spec)."""
    parser = argparse.ArgumentParser(prog="bag_process", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    rec = sub.add_parser("record-demo", help="record the demo topics of the cell spec")
    rec.add_argument("--use-sim-time", type=_truthy, default=False, help="true: stamp with /clock")
    rep = sub.add_parser("record-replay", help="record what tools/compare_replay.py needs (sim time)")
    play = sub.add_parser("play-replay", help="ros2 bag play of a demo with its clock, topics moved for a replay")
    play.add_argument("--bag", required=True, help="the recorded demo (a rosbag2 folder)")
    play.add_argument("--rate", type=float, default=1.0, help="playback rate")
    for p in (rec, rep, play):
        p.add_argument("--spec", default="cell_sim", help="cell spec: built-in name or YAML path")
    for p in (rec, rep):
        p.add_argument("--out", required=True, help="the bag folder to write (must not exist)")
    args = parser.parse_args(argv)
    spec = load_cell_spec(args.spec)
    if args.what == "play-replay":
        if not os.path.isdir(args.bag):
            raise ConfigError("bag", f"{args.bag} is not a rosbag2 folder")
        return bag_play_command(args.bag, spec, rate=args.rate)
    if os.path.exists(args.out):
        raise ConfigError("out", f"{args.out} exists already; ros2 bag record needs a new folder")
    if args.what == "record-demo":
        return bag_record_command(args.out, demo_topics(spec), use_sim_time=args.use_sim_time)
    return bag_record_command(args.out, replay_record_topics(spec), use_sim_time=True)


def main(argv: list[str] | None = None) -> None:
    try:
        cmd = command(argv)
    except (ConfigError, ValueError, FileNotFoundError) as exc:
        print(f"[bag_process] {exc}", file=sys.stderr)
        sys.exit(EXIT_USAGE)
    exe = shutil.which(cmd[0])
    if exe is None:
        print(f"[bag_process] {cmd[0]} is not on PATH: source ROS 2 first", file=sys.stderr)
        sys.exit(EXIT_USAGE)
    print(f"[bag_process] {' '.join(cmd)}", flush=True)
    os.execv(exe, cmd)


if __name__ == "__main__":
    main()

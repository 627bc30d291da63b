#!/usr/bin/env python3
"""Write simulated teleoperated demos of a task of the ladder (lift, place, hang) as ROS 2 bags (one per demo).

    python tools/sim_demos.py --episodes 20 --style ph --out demos/ph --seed 0
    python tools/sim_demos.py --task place --episodes 20 --style mh --out demos/place_mh --seed 1000 --workers 2
    python tools/sim_demos.py --task place --episodes 100 --out demos/priv --spec cell_sim_privileged --no-cameras

The scripted teleoperator pushes the simulated leader; the bridge core couples it to the follower (TELEOP);
the bags carry the cell spec's topics at their rates (joint states 500 Hz, images 30 FPS, hand state and
applied hand commands, arbitration state; `--no-cameras` leaves the images out, for a policy that reads none);
each bag's metadata names the task (custom_data tp.task).
Failed or unreachable episodes are skipped with their reason and
the next seed is tried. Beside the bags: per-demo JSON metadata, the configs used, and demos.json.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from tqdm import tqdm

from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError, load_yaml
from tp_wam_bridge.sim.config import DEFAULT_TASK, TASKS, SimCellConfig, load_sim_config, with_task
from tp_wam_bridge.sim.demo_writer import recorded_spec, write_demos
from tp_wam_bridge.sim.teleoperator import TeleoperatorConfig


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, required=True, help="number of successful demos to write")
    parser.add_argument("--task", help=f"task of the ladder: {', '.join(TASKS)} (default: the sim config's task, "
                        f"{DEFAULT_TASK} for the built-in cell)")
    parser.add_argument("--style", choices=("ph", "mh"), default="ph", help="proficient or multi-style operator")
    parser.add_argument("--out", type=Path, required=True, help="output folder (must hold no demo bags yet)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode (then seed + 1, ...)")
    parser.add_argument("--spec", default="cell_sim", help="cell spec YAML or built-in name (default cell_sim)")
    parser.add_argument("--sim-config", type=Path, help="SimCellConfig YAML (default: the built-in cell; --task "
                        "overrides its task)")
    parser.add_argument("--teleop-config", type=Path, help="TeleoperatorConfig YAML (--style overrides its style)")
    parser.add_argument("--workers", type=int, default=1, help="episodes simulated in parallel processes")
    parser.add_argument("--max-attempts", type=int, help="seeds to try at most (default 2 * episodes + 5)")
    parser.add_argument("--keep-failed", action="store_true", help="also write bags of unsuccessful episodes")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap",
                        help="rosbag2 storage plugin of the bags: mcap (default, what `ros2 bag record` writes on "
                             "Jazzy) or sqlite3 (.db3)")
    parser.add_argument("--no-cameras", action="store_true",
                        help="leave the camera topics out of the bags (nothing rendered: for a policy that sees no "
                             "camera, e.g. --spec cell_sim_privileged; refused when the spec's policy needs one)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    try:
        spec = load_cell_spec(args.spec)
        sim_config = with_task(load_sim_config(args.sim_config) if args.sim_config else SimCellConfig(), args.task)
        teleop = load_yaml(TeleoperatorConfig, args.teleop_config) if args.teleop_config else TeleoperatorConfig()
        recorded_spec(spec, cameras=not args.no_cameras)
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    bar = tqdm(total=args.episodes, unit="demo", desc=f"sim demos ({sim_config.task} {args.style})")

    def progress(res, written, wanted):
        if res.written:
            bar.update(1)
            bar.set_postfix_str(f"seed {res.seed}: {res.sim_duration_s:.1f} s sim, {res.real_time_factor:.1f}x")
        else:
            tqdm.write(f"seed {res.seed} skipped: {res.reason}")

    try:
        results = write_demos(args.out, args.episodes, args.style, args.seed, spec, sim_config, teleop,
                              max_attempts=args.max_attempts, workers=args.workers, keep_failed=args.keep_failed,
                              storage=args.storage, progress=progress, cameras=not args.no_cameras)
    except FileExistsError as exc:
        bar.close()
        print(f"error: {exc}", file=sys.stderr)
        return 2
    bar.close()
    kept = [r for r in results if r.written]
    sim_s = sum(r.sim_duration_s for r in kept)
    wall_s = sum(r.wall_s for r in kept)
    print(f"wrote {len(kept)} of {args.episodes} demos to {args.out} ({len(results) - len(kept)} skipped); "
          f"{sim_s:.1f} s simulated, {sim_s / wall_s if wall_s else 0:.1f}x real time per demo")
    return 0 if len(kept) == args.episodes else 1


if __name__ == "__main__":
    sys.exit(main())

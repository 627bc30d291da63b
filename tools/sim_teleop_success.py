#!/usr/bin/env python3
"""Success rate of the scripted teleoperator on the simulated cell, over many seeds (no bags written).

    python tools/sim_teleop_success.py --task place --style ph --seeds 100
    python tools/sim_teleop_success.py --task lift --style mh --seeds 100 --first-seed 0 --workers 2

Each seed is one full episode through the bridge core in TELEOP (exactly what tools/sim_demos.py runs, without
recording). Prints the success rate, the phase reached, the strategies used and every failure's reason.
Exit status: 0 every episode succeeded, 1 some failed, 2 bad arguments (an unknown task lists the known ones).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import sys
import time
from concurrent.futures import ProcessPoolExecutor

from tqdm import tqdm

from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.sim.config import DEFAULT_TASK, TASKS, SimCellConfig, load_sim_config, with_task
from tp_wam_bridge.sim.demo_writer import run_episode
from tp_wam_bridge.sim.teleoperator import TeleoperatorConfig


def _episode(args):
    seed, style, spec_name, sim_config = args
    spec = load_cell_spec(spec_name)
    teleop = dataclasses.replace(TeleoperatorConfig(), style=style)
    return run_episode(seed, spec, sim_config, teleop, bag_path=None)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", help=f"task of the ladder: {', '.join(TASKS)} (default: the sim config's task, "
                        f"{DEFAULT_TASK} for the built-in cell)")
    parser.add_argument("--style", choices=("ph", "mh"), default="ph",
                        help="operator style: ph = proficient human (one strategy), mh = multi-human (several "
                             "strategies, more variability)")
    parser.add_argument("--seeds", type=int, default=100, help="number of episodes (scene seeds) to run")
    parser.add_argument("--first-seed", type=int, default=0, help="scene seed of the first episode (then +1, ...)")
    parser.add_argument("--workers", type=int, default=2, help="episodes simulated in parallel processes")
    parser.add_argument("--spec", default="cell_sim", help="cell spec YAML or built-in name (default cell_sim)")
    parser.add_argument("--log-episodes", action="store_true", help="print one line per episode as it ends")
    parser.add_argument("--sim-config", help="SimCellConfig YAML (default: the built-in cell; --task overrides "
                        "its task)")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error("--seeds must be >= 1")
    try:
        sim_config = with_task(load_sim_config(args.sim_config) if args.sim_config else SimCellConfig(), args.task)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    jobs = [(s, args.style, args.spec, sim_config) for s in seeds]
    wall0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = []
        bar = tqdm(total=len(jobs), desc=f"teleop {sim_config.task} {args.style}")
        for r in pool.map(_episode, jobs):
            results.append(r)
            bar.update(1)
            if args.log_episodes:  # one line per episode as it ends: a long run's partial result survives
                print(f"seed {r.seed}: {'success' if r.success else 'FAILED '} phase {r.phase} ({r.strategy}, "
                      f"{r.sim_duration_s:.1f} s){'' if r.success else ' ' + (r.reason or r.end_reason)}", flush=True)
        bar.close()
    wall = time.perf_counter() - wall0
    ok = [r for r in results if r.success]
    phases = collections.Counter(r.phase for r in results)
    strategies = collections.Counter(r.strategy.split("-", 1)[-1] if r.style == "mh" else r.strategy for r in results)
    sim_s = sum(r.sim_duration_s for r in results)
    print(f"\ntask {sim_config.task}, style {args.style}: {len(ok)}/{len(results)} successful "
          f"({100.0 * len(ok) / len(results):.1f} %), "
          f"seeds {seeds.start}..{seeds.stop - 1}")
    print(f"phase reached: {dict(phases)}")
    print(f"strategies: {dict(strategies)}")
    print(f"episode length: mean {sim_s / len(results):.1f} s, "
          f"min {min(r.sim_duration_s for r in results):.1f} s, max {max(r.sim_duration_s for r in results):.1f} s")
    print(f"{sim_s:.0f} s simulated in {wall:.0f} s wall with {args.workers} workers")
    for r in results:
        if not r.success:
            print(f"  seed {r.seed} ({r.strategy}) failed: {r.reason or r.end_reason}")
    return 0 if len(ok) == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())

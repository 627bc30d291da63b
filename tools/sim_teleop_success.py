#!/usr/bin/env python3
"""Success rate of the scripted teleoperator on the simulated cell, over many seeds (no bags written).

    python tools/sim_teleop_success.py --style ph --seeds 100
    python tools/sim_teleop_success.py --style mh --seeds 100 --first-seed 0 --workers 2

Each seed is one full episode through the bridge core in TELEOP (exactly what tools/sim_demos.py runs, without
recording). Prints the success rate, the phase reached, the strategies used and every failure's reason.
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
from tp_wam_bridge.sim.config import SimCellConfig
from tp_wam_bridge.sim.demo_writer import run_episode
from tp_wam_bridge.sim.teleoperator import TeleoperatorConfig


def _episode(args):
    seed, style, spec_name = args
    spec = load_cell_spec(spec_name)
    teleop = dataclasses.replace(TeleoperatorConfig(), style=style)
    return run_episode(seed, spec, SimCellConfig(), teleop, bag_path=None)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--style", choices=("ph", "mh"), default="ph")
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--spec", default="cell_sim")
    args = parser.parse_args(argv)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    jobs = [(s, args.style, args.spec) for s in seeds]
    wall0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(tqdm(pool.map(_episode, jobs), total=len(jobs), desc=f"teleop {args.style}"))
    wall = time.perf_counter() - wall0
    ok = [r for r in results if r.success]
    phases = collections.Counter(r.phase for r in results)
    strategies = collections.Counter(r.strategy.split("-", 1)[-1] if r.style == "mh" else r.strategy for r in results)
    sim_s = sum(r.sim_duration_s for r in results)
    print(f"\nstyle {args.style}: {len(ok)}/{len(results)} successful ({100.0 * len(ok) / len(results):.1f} %), "
          f"seeds {seeds.start}..{seeds.stop - 1}")
    print(f"phase reached: {dict(phases)}")
    print(f"strategies: {dict(strategies)}")
    print(f"episode length: mean {sim_s / len(results):.1f} s, "
          f"min {min(r.sim_duration_s for r in results):.1f} s, max {max(r.sim_duration_s for r in results):.1f} s")
    print(f"{sim_s:.0f} s simulated in {wall:.0f} s wall with {args.workers} workers")
    for r in results:
        if not r.success:
            print(f"  seed {r.seed} ({r.strategy}) failed: {r.reason or r.end_reason}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

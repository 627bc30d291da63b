#!/usr/bin/env python3
"""Benchmark of the simulated cell: rendering, the 500 Hz cycle, and demo writing (bags with and without images).

    python tools/bench_sim.py                 # 2 demos per recording mode, seeds 0 and 1
    python tools/bench_sim.py --demos 3

Prints markdown tables (the "Simulated cell" section of docs/benchmarks.md) with the machine they ran on.
Real-time factor = simulated seconds / wall seconds of one demo, images and bag writing included. CPU
seconds are given per process, so a loaded machine can be told apart from a slow program: with pipelined
recording the demo needs two cores, and its wall time approaches the larger of the two CPU times.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import SimCellConfig
from tp_wam_bridge.sim.demo_writer import default_controller_factory, run_episode
from tp_wam_bridge.sim.lockstep import LockstepRunner, RunnerConfig, RunObserver
from tp_wam_bridge.sim.teleoperator import ScriptedTeleoperator, TeleoperatorConfig


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    return f"{os.cpu_count()} cores (nproc), {cpu}, Python {platform.python_version()}; uptime: {load}"


class _Snapshots(RunObserver):
    """Keeps the scene as the cameras would see it every 0.5 s of a demo (for the rendering benchmark)."""

    wants_snapshots = True

    def __init__(self):
        self.snaps = []

    def on_frame(self, cameras, t_s, snapshot):
        if len(self.snaps) < 2 * t_s:
            self.snaps.append(snapshot)


def bench_cycle(spec, sim_config, seed: int = 0):
    """One demo without recording, timing each part of the cycle; also collects render snapshots."""
    cell = SimCell(sim_config, spec, seed=seed)
    op = ScriptedTeleoperator(TeleoperatorConfig(), sim_config, cell.follower_model, cell.leader_model, cell.layout,
                              seed, cell.follower.q)
    bridge = default_controller_factory(spec, cell)
    snaps = _Snapshots()
    runner = LockstepRunner(cell, bridge, op, [snaps], RunnerConfig(render_images=False))
    costs = {"cell.step": [], "bridge.control": [], "operator.act": []}
    orig_step, orig_control, orig_act = cell.step, bridge.control, op.act

    def timed(name, fn):
        def wrapper(*a, **k):
            t0 = time.perf_counter()
            out = fn(*a, **k)
            costs[name].append(time.perf_counter() - t0)
            return out
        return wrapper

    cell.step, bridge.control, op.act = timed("cell.step", orig_step), timed("bridge.control", orig_control), \
        timed("operator.act", orig_act)
    result = runner.run()
    return costs, snaps.snaps, result


def bench_render(cell: SimCell, snaps, repeats: int = 3):
    out = {}
    for cam in cell.spec.cameras:
        times = []
        for _ in range(repeats):
            for snap in snaps:
                t0 = time.perf_counter()
                cell.render(cam.name, snap)
                times.append(time.perf_counter() - t0)
        out[cam.name] = (statistics.median(times) * 1e3, float(np.percentile(times, 95)) * 1e3, len(times))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--demos", type=int, default=2, help="demos per recording mode")
    parser.add_argument("--spec", default="cell_sim")
    args = parser.parse_args()
    spec = load_cell_spec(args.spec)
    sim_config = SimCellConfig()
    print(f"machine: {machine()}\n")

    costs, snaps, result = bench_cycle(spec, sim_config)
    cell = SimCell(sim_config, spec, seed=0)
    render = bench_render(cell, snaps)
    print("| camera | size | ms per frame (median) | p95 | frames |")
    print("|---|---|---|---|---|")
    for cam in spec.cameras:
        med, p95, n = render[cam.name]
        print(f"| {cam.name} | {cam.width}x{cam.height} | {med:.2f} | {p95:.2f} | {n} |")
    print()
    print(f"500 Hz cycle, one ph demo without recording ({result.sim_duration_s:.1f} s simulated):\n")
    print("| part | us per cycle (median) | p95 |")
    print("|---|---|---|")
    for name, values in costs.items():
        print(f"| {name} | {statistics.median(values) * 1e6:.0f} | {np.percentile(values, 95) * 1e6:.0f} |")
    print()

    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="bench_sim_"))
    # The state-only spec's demos leave the cameras out (demos.cameras: auto): same episode, nothing rendered.
    modes = (("pipelined (2 processes)", spec, True, True), ("in-process", spec, False, True),
             ("pipelined, no cameras (cell_sim_privileged)", load_cell_spec("cell_sim_privileged"), True, False))
    try:
        for i, (mode, mode_spec, pipelined, cameras) in enumerate(modes):
            for seed in range(args.demos):
                path = tmp / f"demo_{i}_{seed}"
                res = run_episode(seed, mode_spec, sim_config, TeleoperatorConfig(), path, pipelined=pipelined,
                                  cameras=cameras)
                rows.append((mode, res))
                shutil.rmtree(path, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print("Demo writing (ph, MCAP; bags with both cameras raw at native size unless said):\n")
    print("| recording | seed | simulated s | wall s | real-time factor | CPU s sim process | CPU s recorder "
          "| factor on free cores | bag MB | written |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for mode, r in rows:
        # With a core each, a demo takes as long as its busier process: the load-independent speed.
        free = r.sim_duration_s / max(r.sim_cpu_s, r.recorder_cpu_s, 1e-9)
        print(f"| {mode} | {r.seed} | {r.sim_duration_s:.1f} | {r.wall_s:.2f} | {r.real_time_factor:.1f}x "
              f"| {r.sim_cpu_s:.2f} | {r.recorder_cpu_s:.2f} | {free:.1f}x | {r.bag_bytes / 1e6:.0f} | {r.written} |")
    print(f"\nmachine after the run: {machine()}")


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Benchmark the bridge's 500 Hz loop in real time, with a policy-inference process busy on another core.

The loop (control/loop.py: absolute deadlines, sleep + spin) runs the bridge core on the simulated cell (the
`sim` backend, stepped in real time) for --duration seconds: the first half in TELEOP with the scripted
operator driving the leader, the second half in POLICY with chunks published at 10 Hz from another thread.
Meanwhile a separate process runs the learning library's ConditionalUnet1D (Diffusion-Policy size, CPU,
1 thread) back to back, pinned to another core. Printed: period error and lateness (p50 / p99 / max),
overruns, cycles late by more than 2 ms, and the bridge core's cost per cycle split into coupling, executor
and arbitration, per mode. The simulated arms' dynamics run inside the loop too (the `compute` column);
on the real cell they run on the WAM PC.

    .venv/bin/python tools/bench_bridge.py                 # 60 s, as in docs/benchmarks.md
    .venv/bin/python tools/bench_bridge.py --duration 10 --no-load
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import subprocess
import sys
import threading
import time

import numpy as np

from tp_wam_bridge.backends.sim import SimBackend
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.control.bridge_core import BridgeCore
from tp_wam_bridge.control.config import load_bridge_config
from tp_wam_bridge.control.loop import ControlLoop
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import ChunkData, SetModeRequest
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import SimCellConfig
from tp_wam_bridge.sim.teleoperator import ScriptedTeleoperator, TeleoperatorConfig

US = 1e6


# ------------------------------------------------------------------------------------------------ the load
def inference_load(cpu: int | None, stop, counter) -> None:
    """A CPU-bound 'policy inference' loop: the ConditionalUnet1D, 16 x 9 actions, batch 1, 1 thread."""
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    import torch

    torch.set_num_threads(1)
    try:
        from tp_policy_node.models.unet1d import ConditionalUnet1D

        net = ConditionalUnet1D(sample_dim=9, source_dim=9, obs_dim=256, down_dims=(256, 512, 1024)).eval()

        def step():
            x = torch.randn(1, 16, 9)
            return net(x, torch.rand(1), source=torch.randn(1, 16, 9), obs=torch.randn(1, 256))
    except Exception:  # the learning library's API moved: fall back to a convolution stack of the same size
        net = torch.nn.Sequential(*[torch.nn.Conv1d(512, 512, 5, padding=2) for _ in range(8)]).eval()

        def step():
            return net(torch.randn(1, 512, 16))

    with torch.no_grad():
        while not stop.is_set():
            step()
            with counter.get_lock():
                counter.value += 1


# ------------------------------------------------------------------------------------------------ the policy
class ChunkPublisher:
    """Publishes a chunk at 10 Hz from its own thread, as the policy node's callbacks would."""

    def __init__(self, core: BridgeCore, latest: list, names):
        self.core, self.latest, self.names = core, latest, tuple(names)
        self.stop = threading.Event()
        self.sequence = 0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        amp = np.array([0.15, 0.1, 0.1, 0.1, 0.3, 0.2, 0.3])
        q0 = None
        while not self.stop.wait(0.1):
            st = self.latest[0]  # the newest state the loop measured (the observation)
            q0 = st.follower.q_rad.copy() if q0 is None else q0
            t = st.t_s
            rows_t = t + (np.arange(16) - 1) * 0.1
            rows = q0 + amp * np.sin(2 * np.pi * 0.25 * (rows_t[:, None] - self.t_start))
            self.sequence += 1
            self.core.on_chunk(ChunkData(t, self.names, rows, 0.1, 2, 8, self.sequence, 0.02))

    def start(self, t_start: float) -> None:
        self.t_start = t_start
        self.thread.start()


# ------------------------------------------------------------------------------------------------ helpers
def machine() -> dict:
    model = platform.processor()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"nproc": os.cpu_count(), "cpu": model, "python": platform.python_version()}


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "n/a"


def stats(values: np.ndarray) -> dict:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "mean": float("nan")}
    return {"mean": float(values.mean()), "p50": float(np.percentile(values, 50)),
            "p99": float(np.percentile(values, 99)), "max": float(values.max())}


def fmt(d: dict, keys=("p50", "p99", "max")) -> str:
    return " | ".join(f"{d[k] * US:.0f}" for k in keys)


def spin_check(seconds: float) -> dict | None:
    """Gaps in a loop that does nothing but read the clock: stalls of the (virtual) CPU itself, not of the code."""
    if seconds <= 0:
        return None
    steal0 = _steal_jiffies()
    gaps = []
    end = time.perf_counter() + seconds
    prev = time.perf_counter()
    while prev < end:
        now = time.perf_counter()
        if now - prev > 0.001:
            gaps.append(now - prev)
        prev = now
    steal = _steal_jiffies()
    return {"seconds": seconds, "gaps_over_1ms": len(gaps), "gaps_over_2ms": sum(g > 0.002 for g in gaps),
            "worst_gap_ms": round(max(gaps, default=0.0) * 1e3, 2),
            "steal_ms": None if steal is None or steal0 is None else (steal - steal0) * 10}


def _steal_jiffies() -> int | None:
    try:
        with open("/proc/stat") as f:
            return int(f.readline().split()[8])
    except (OSError, IndexError, ValueError):
        return None


# ------------------------------------------------------------------------------------------------ main
def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of real time (half TELEOP, half POLICY)")
    parser.add_argument("--no-load", action="store_true", help="no inference process")
    parser.add_argument("--loop-cpu", type=int, default=0, help="pin the loop's thread to this CPU (-1: no pinning)")
    parser.add_argument("--load-cpu", type=int, default=1, help="pin the inference process to this CPU (-1: none)")
    parser.add_argument("--spin-us", type=float, default=None, help="busy-wait before each deadline [us]")
    parser.add_argument("--config", default=None, help="bridge YAML (default: the built-in one)")
    parser.add_argument("--json", default=None, help="also write the results to this JSON file")
    parser.add_argument("--spin-check-s", type=float, default=10.0,
                        help="after the loop, with the load still running: seconds of a bare clock-reading spin "
                             "on the loop's CPU, counting its gaps (what the machine itself steals; 0: skip)")
    args = parser.parse_args()

    spec = load_cell_spec("cell_sim")
    config = load_bridge_config(args.config)
    sim_config = SimCellConfig()
    cell = SimCell(sim_config, spec, seed=1)
    core = BridgeCore(config, spec, cell.follower_model, cell.leader_model)
    operator = ScriptedTeleoperator(TeleoperatorConfig(), sim_config, cell.follower_model, cell.leader_model,
                                    cell.layout, 1, cell.follower.q)
    backend = SimBackend(cell, operator, core.on_hand_command)
    n_cycles = int(round(args.duration / core.period_s))
    modes = np.full(n_cycles + 10, -1, dtype=np.int8)
    count = [0]
    latest = [None]

    def on_cycle(state, command):
        latest[0] = state
        if count[0] < modes.size:
            modes[count[0]] = int(core.mode)
        count[0] += 1

    spin = config.loop.spin_s if args.spin_us is None else args.spin_us * 1e-6
    loop = ControlLoop(backend, core, core.period_s, spin_s=spin, record_cycles=n_cycles + 10,
                       late_threshold_s=config.loop.late_threshold_s,
                       cpu=None if args.loop_cpu < 0 else args.loop_cpu, on_cycle=on_cycle)

    load_before = uptime()
    stop = mp.get_context("spawn").Event()
    counter = mp.get_context("spawn").Value("l", 0)
    load = None
    if not args.no_load:
        load = mp.get_context("spawn").Process(target=inference_load,
                                               args=(None if args.load_cpu < 0 else args.load_cpu, stop, counter),
                                               daemon=True)
        load.start()
        time.sleep(3.0)  # torch import and warm-up, so the load is running when the loop starts
    warm = counter.value
    publisher = ChunkPublisher(core, latest, spec.follower.joints)

    def switch_to_policy():
        time.sleep(args.duration / 2 - 1.0)
        backend.operator = None  # the operator lets go of the leader (which then follows the follower) ...
        time.sleep(1.0)
        publisher.start(latest[0].t_s)  # ... and a second later the policy takes over
        time.sleep(0.15)
        core.request_mode(SetModeRequest(Mode.POLICY, reason="benchmark"))

    switcher = threading.Thread(target=switch_to_policy, daemon=True)
    t0 = time.monotonic()
    switcher.start()
    loop.run_realtime(duration_s=args.duration)
    wall = time.monotonic() - t0
    publisher.stop.set()
    inferences = counter.value - warm
    machine_gaps = spin_check(args.spin_check_s)
    stop.set()
    if load is not None:
        load.join(5.0)
    load_after = uptime()

    timing = loop.timing()
    t_sim0 = cell.config.start_time_s
    rec = loop.record
    lateness, period_err, compute = (rec.column(c) for c in ("lateness_s", "period_error_s", "compute_s"))
    costs = core.costs
    n = min(costs.count, modes.size)
    cycle_modes = modes[:n]
    result = {
        "command": " ".join([sys.executable.split("/")[-1], *sys.argv]),
        "machine": machine(),
        "uptime_before": load_before,
        "uptime_after": load_after,
        "duration_s": args.duration,
        "wall_s": wall,
        "load": "none" if args.no_load else f"ConditionalUnet1D inference loop, 1 thread, CPU {args.load_cpu}",
        "inferences_per_s": inferences / wall if not args.no_load else 0.0,
        "loop_cpu": args.loop_cpu,
        "cycles": timing.cycles,
        "overruns": timing.overruns,
        "missed_deadlines": timing.missed_deadlines,
        "late_over_2ms": int(np.count_nonzero(lateness > 0.002)),
        # When the worst stalls happened (loop time [s], lateness [ms]): a cluster at one moment points at its cause.
        "worst_late": [(round(float(rec.column("deadline_s")[i]), 3), round(float(lateness[i]) * 1e3, 2))
                       for i in np.argsort(lateness)[::-1][:8] if lateness[i] > 0.002],
        "period_error_s": stats(period_err),
        "lateness_s": stats(lateness),
        "loop_compute_s": stats(compute),
        "core_cost_s": {},
        "chunks_accepted": core.status().chunks_accepted,
        "chunks_rejected": core.status().chunks_rejected,
        "modes": [f"{c.mode.name} at {c.t_s - t_sim0:.2f} s ({c.reason})" for c in core.mode_history()],
        "machine_gaps": machine_gaps,
    }
    for mode in (Mode.TELEOP, Mode.POLICY):
        sel = cycle_modes == int(mode)
        result["core_cost_s"][mode.name] = {
            col: stats(costs.column(col)[:n][sel]) for col in ("coupling_s", "executor_s", "arbitration_s", "total_s")
        }
        result["core_cost_s"][mode.name]["cycles"] = int(np.count_nonzero(sel))

    print(f"# bridge loop benchmark: {result['command']}")
    m = result["machine"]
    print(f"machine: {m['nproc']} CPUs, {m['cpu']}, Python {m['python']}")
    print(f"load before: {load_before}\nload after:  {load_after}")
    print(f"inference load: {result['load']} ({result['inferences_per_s']:.1f} U-Net evaluations/s)")
    print()
    print("| 500 Hz loop, real time | value |")
    print("|---|---|")
    print(f"| cycles run / deadlines skipped | {timing.cycles} / {timing.missed_deadlines} |")
    print(f"| overruns (compute past the next deadline) | {timing.overruns} |")
    print(f"| cycles late by > 2 ms | {result['late_over_2ms']} |")
    if result["worst_late"]:
        worst = ", ".join(f"{t:.2f}: {ms:.1f}" for t, ms in result["worst_late"])
        print(f"| worst late cycles (t s: ms late) | {worst} |")
    print(f"| period error p50 / p99 / max [us] | {fmt(result['period_error_s']).replace(' | ', ' / ')} |")
    print(f"| start lateness p50 / p99 / max [us] | {fmt(result['lateness_s']).replace(' | ', ' / ')} |")
    print(f"| loop compute (core + simulated arms) p50 / p99 / max [us] | "
          f"{fmt(result['loop_compute_s']).replace(' | ', ' / ')} |")
    print()
    print("| bridge core cost per cycle [us] | mode | cycles | mean | p50 | p99 | max |")
    print("|---|---|---|---|---|---|---|")
    for mode_name, cols in result["core_cost_s"].items():
        for col in ("coupling_s", "executor_s", "arbitration_s", "total_s"):
            d = cols[col]
            print(f"| {col[:-2]} | {mode_name} | {cols['cycles']} | {d['mean'] * US:.0f} | {d['p50'] * US:.0f} | "
                  f"{d['p99'] * US:.0f} | {d['max'] * US:.0f} |")
    print()
    print(f"mode changes: {result['modes']}; chunks accepted {result['chunks_accepted']}, "
          f"rejected {result['chunks_rejected']}")
    if machine_gaps is not None:
        steal = "" if machine_gaps["steal_ms"] is None else f", CPU steal {machine_gaps['steal_ms']} ms"
        print(f"machine check (bare spin on the loop's CPU for {machine_gaps['seconds']:.0f} s, same load): "
              f"{machine_gaps['gaps_over_1ms']} gaps > 1 ms, {machine_gaps['gaps_over_2ms']} > 2 ms, worst "
              f"{machine_gaps['worst_gap_ms']} ms{steal}")
    target_ok = result["period_error_s"]["p99"] <= 0.0003 and result["late_over_2ms"] == 0
    print(f"target (period error p99 <= 300 us, no cycle late by > 2 ms): {'met' if target_ok else 'NOT met'}")
    if args.json:
        from tp_wam_bridge.config_io import atomic_write_text

        atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

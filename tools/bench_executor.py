#!/usr/bin/env python3
"""Benchmark the chunk executor's 500 Hz step alone: the shipped tracking law against the PD alone, in one run.

Both executors stream the same 10 Hz chunks (a slow sine on every joint) into a plant that lags its setpoint by
half a step per cycle (so the integral has an error to work on); their steps alternate in rounds so the machine's
noise hits both alike. Printed: per-step cost p50 / mean / p99 [us] and the ratio of the p50s.

    .venv/bin/python tools/bench_executor.py                 # 3 rounds of 5000 steps each
    .venv/bin/python tools/bench_executor.py --rounds 5 --steps 10000
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import time

import numpy as np

from tp_wam_bridge.control.config import ExecutorConfig, position_only
from tp_wam_bridge.control.executor import ChunkExecutor
from tp_wam_bridge.model.wam import FOLLOWER_JOINTS, follower_model
from tp_wam_bridge.msgs.convert import ChunkData

READY_Q = np.array([0.0, 0.75, 0.0, 1.95, 0.0, 0.44, 0.0])
AMPLITUDE_RAD = np.array([0.2, -0.2, 0.2, 0.2, -0.2, 0.2, 0.2])


def run(ex: ChunkExecutor, steps: int) -> np.ndarray:
    """Per-step cost [s] of `steps` executor steps."""
    t, q, dq = 0.0, READY_Q.copy(), np.zeros(7)
    ex.current = None
    ex.activate(t, q, dq)
    costs = np.empty(steps)
    for k in range(steps):
        t = round(t + 0.002, 9)
        if k % 50 == 0:
            row_t = t + (np.arange(16) - 1) * 0.1
            rows = READY_Q[None, :] + AMPLITUDE_RAD[None, :] * np.sin(2.0 * row_t)[:, None]
            ex.offer(ex.check_structure(ChunkData(t, FOLLOWER_JOINTS, rows, 0.1, 2, 8, k, 0.0)), t)
        t0 = time.perf_counter()
        ref = ex.step(t, q, dq)
        costs[k] = time.perf_counter() - t0
        q = q + 0.5 * (ref.q_rad - q)
        dq = ref.dq_rad_s
    ex.deactivate()
    return costs


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=5000)
    args = p.parse_args()
    model = follower_model()
    shipped = ExecutorConfig()
    laws = {"PD alone (ki 0, no feed-forward)": position_only(shipped),
            "shipped tracking law": shipped,
            "shipped without the inertia feed-forward": dataclasses.replace(shipped, inertia_feedforward=False)}
    executors = {name: ChunkExecutor(cfg, FOLLOWER_JOINTS, model.lower_rad, model.upper_rad, 0.002, 2.0, model)
                 for name, cfg in laws.items()}
    costs = {name: [] for name in laws}
    for _ in range(args.rounds):
        for name, ex in executors.items():
            costs[name].append(run(ex, args.steps))
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_version()}; "
          f"{args.rounds} rounds x {args.steps} steps, alternating")
    print("| executor law | p50 [us] | mean [us] | p99 [us] | p50 / PD alone |")
    print("|---|---|---|---|---|")
    base = None
    for name, c in costs.items():
        us = np.concatenate(c) * 1e6
        p50 = float(np.percentile(us, 50))
        base = p50 if base is None else base
        print(f"| {name} | {p50:.1f} | {us.mean():.1f} | {np.percentile(us, 99):.1f} | {p50 / base:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

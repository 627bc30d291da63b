#!/usr/bin/env python3
"""Benchmark of the bag converter: throughput as a multiple of real time and peak memory.

    tools/bench_convert.py [--bags 4] [--duration 60] [--workers 1 2] [--memory-durations 30 120] [--keep DIR]

Writes synthetic demo bags of the simulated cell (BagWriter, MCAP): two 30 FPS cameras at the native
320x240 (raw rgb8), 500 Hz follower and leader joint states, 50 Hz hand state and applied commands, 10 Hz
arbitration; then converts them with each --workers value, each run in a fresh process, and reports
recorded seconds / wall seconds and the peak resident memory of the run (parent and workers). The memory
rows convert one bag of each --memory-durations length with one worker: bounded memory shows as equal peaks.
Prints a markdown table with the machine (nproc, CPU model, load before and after).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tp_policy_node.data.synthetic_bags import SyntheticBagOptions, write_synthetic_bag
from tp_wam_bridge.cell_spec import load_cell_spec

_RUN = r"""
import json, resource, sys, time
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_policy_node.data.converter import ConverterConfig, convert_bags
bags, out, workers, comp = json.loads(sys.argv[1]), sys.argv[2], int(sys.argv[3]), sys.argv[4]
t0 = time.perf_counter()
config = ConverterConfig(image_compression=comp)
s = convert_bags(bags, load_cell_spec("cell_sim"), out, config, workers=workers, progress=False)
wall = time.perf_counter() - t0
me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
self_kb, child_kb = me.ru_maxrss, kids.ru_maxrss
cpu_s = me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime
print(json.dumps({"wall_s": wall, "recorded_s": s["totals"]["recorded_s"], "ticks": s["totals"]["ticks"],
                  "demos": s["totals"]["demos"], "failed": s["totals"]["failed"],
                  "self_mb": self_kb / 1024, "child_mb": child_kb / 1024, "cpu_s": cpu_s}))
"""


def machine() -> str:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"nproc {os.cpu_count()}, {cpu}, Python {platform.python_version()}"


def load() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "uptime unavailable"


def run(bags: list[Path], out: Path, workers: int, compression: str) -> dict:
    if out.exists():
        out.unlink()
    args = [json.dumps([str(b) for b in bags]), str(out), str(workers), compression]
    proc = subprocess.run([sys.executable, "-c", _RUN, *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"conversion failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def make_bag(path: Path, duration: float, seed: int) -> Path:
    if not path.exists():
        t0 = time.perf_counter()
        write_synthetic_bag(path, load_cell_spec("cell_sim"), SyntheticBagOptions(duration_s=duration, seed=seed))
        print(f"wrote {path.name} ({duration:.0f} s) in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bags", type=int, default=4, help="synthetic bags converted in each throughput row (default 4)")
    p.add_argument("--duration", type=float, default=60.0,
                   help="recorded length of each throughput bag [s] (default 60)")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2],
                   help="worker process counts, one throughput row each (default 1 2)")
    p.add_argument("--memory-durations", type=float, nargs="*", default=[30.0, 120.0],
                   help="bag lengths [s] of the peak-memory rows, one bag each with one worker; equal peaks "
                        "show bounded memory (default 30 120; none: no memory rows)")
    p.add_argument("--image-compression", nargs="+", default=["lzf", "none"], choices=["lzf", "gzip", "none"],
                   help="dataset image compression(s) to measure (the format's default is lzf)")
    p.add_argument("--keep", help="folder for the generated bags (reused when present); default: a temp folder")
    args = p.parse_args()
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_convert_"))
    root.mkdir(parents=True, exist_ok=True)
    try:
        bags = [make_bag(root / f"demo_{args.duration:.0f}s_{i}", args.duration, i) for i in range(args.bags)]
        size_mb = sum(f.stat().st_size for b in bags for f in b.iterdir()) / 1e6
        before = load()
        rows = []
        for comp in args.image_compression:
            for w in args.workers:
                r = run(bags, root / "out.hdf5", w, comp)
                r["workers"] = w
                rows.append((f"{len(bags)} x {args.duration:.0f} s bags, --workers {w}, images {comp}", r))
        for d in args.memory_durations:
            bag = make_bag(root / f"demo_{d:.0f}s_mem", d, 100)
            r = run([bag], root / "out.hdf5", 1, args.image_compression[0])
            rows.append((f"1 x {d:.0f} s bag, --workers 1, images {args.image_compression[0]}", r))
        after = load()
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)
    print(f"machine: {machine()}")
    print(f"load before: {before}")
    print(f"load after:  {after}")
    print(f"bags: {args.bags} x {args.duration:.0f} s, {size_mb / max(args.bags, 1):.0f} MB each "
          "(2 cameras 320x240 rgb8 at 30 FPS, joints at 500 Hz)")
    print()
    print("| run | recorded s | wall s | x real time | CPU s (all processes, incl. imports) | ticks | "
          "peak RSS parent MB | peak RSS worker MB |")
    print("|---|---|---|---|---|---|---|---|")
    for label, r in rows:
        child = f"{r['child_mb']:.0f}" if r.get("workers", 1) > 1 else "-"  # workers=1 converts in-process
        print(f"| {label} | {r['recorded_s']:.1f} | {r['wall_s']:.2f} | {r['recorded_s'] / r['wall_s']:.0f} | "
              f"{r['cpu_s']:.2f} | {r['ticks']} | {r['self_mb']:.0f} | {child} |")


if __name__ == "__main__":
    main()

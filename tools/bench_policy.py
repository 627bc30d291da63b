#!/usr/bin/env python3
"""Benchmark of one policy step (observation -> chunk) on this machine: plain eager vs the fastest path.

    python tools/bench_policy.py                    # paper preset, all rows, ~2-4 minutes on 2 cores
    python tools/bench_policy.py --quick            # fewer repetitions
    python tools/bench_policy.py --preset cpu --threads 1
    python tools/bench_policy.py --compile          # also measure torch.compile of the U-Net body (slow start)

A policy step = check + normalize the observation (2 cameras x 2 frames at the cell spec's 96x96, 4 hand
joints, 16 x 9 history), encode, sample with the given NFE, un-normalize. Weights are random (timing does not
depend on them; the NFE is fixed). Paths:
- plain eager : PyTorch eager, every frame encoded, full U-Net forward (time embedding + FiLM) per NFE
- fastest     : ONNX Runtime for the U-Net body and the ResNets, observation FiLM terms once per step, time
                FiLM terms cached per lambda, frames seen at the previous tick not re-encoded (the observation
                window slides by one frame per tick, as in closed loop)
Every row is measured over a stream of consecutive ticks, the two paths alternating tick by tick. Prints
markdown tables (docs/benchmarks.md, "Policy inference") with the machine and its load before and after, so runs
on a busy machine can be told apart.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from tp_policy_node.data.layout import DataLayout
from tp_policy_node.data.normalizer import Normalizer
from tp_policy_node.data.observation import Observation
from tp_policy_node.policy.config import PolicyConfig, preset
from tp_policy_node.policy.model import PolicyModel
from tp_policy_node.policy.policy import Policy
from tp_policy_node.policy.processing import chunk_positions, observation_batch
from tp_wam_bridge.cell_spec import load_cell_spec

ROWS = [("temporal", "ode", n) for n in (1, 2, 4, 10)] + [("cfm", "ode", n) for n in (1, 2, 4, 10)] + [
    ("ddpm", "ddpm", 100), ("ddpm", "ddim", 10), ("ddpm", "ddim", 16)]


def machine() -> dict:
    cpu = "unknown CPU"
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            cpu = line.split(":", 1)[1].strip()
            break
    import onnxruntime

    return {"cpu": cpu, "nproc": os.cpu_count(), "python": platform.python_version(), "torch": torch.__version__,
            "onnxruntime": onnxruntime.__version__, "torch_threads": torch.get_num_threads()}


def load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def make_policy(config: PolicyConfig, spec, backend: str, frame_cache: bool, threads: int | None) -> Policy:
    torch.manual_seed(0)
    layout = DataLayout.from_spec(spec)
    model = PolicyModel(config, layout)
    rng = np.random.default_rng(0)
    state_norm = Normalizer.fit(rng.normal(size=(100, layout.state_dim)), names=layout.state_names)
    low_norm = Normalizer.fit(rng.normal(size=(100, layout.low_dim_dim)), names=layout.low_dim_names)
    return Policy(model, state_norm, low_norm, spec=spec, backend=backend, frame_cache=frame_cache, threads=threads)


def observation_stream(spec, count: int, seed: int = 0) -> list[Observation]:
    """Consecutive ticks: each observation's older frame is the previous one's newest."""
    rng = np.random.default_rng(seed)
    w = spec.windows
    frames = {c.name: rng.integers(0, 255, (count + w.obs_window, c.policy_height, c.policy_width, 3),
                                   dtype=np.uint8) for c in spec.policy_cameras}
    states = np.cumsum(rng.normal(0, 0.01, (count + w.horizon, spec.state_dim)), axis=0)
    low = rng.normal(size=(count + w.obs_window, spec.low_dim_dim))
    out = []
    for k in range(count):
        out.append(Observation(
            stamp_s=k * 0.1,
            state_history=states[k : k + w.horizon],
            low_dim=low[k : k + w.obs_window],
            images={name: f[k : k + w.obs_window] for name, f in frames.items()},
        ))
    return out


def plain_step(policy: Policy, obs: Observation, nfe: int, sampler: str) -> np.ndarray:
    """The unoptimized reference: eager, all frames encoded, a full forward per NFE."""
    model = policy.model
    batch = observation_batch(obs, policy.layout, policy.state_norm, policy.low_dim_norm, policy.config.encoder)
    with torch.inference_mode():
        x0 = model.source(batch)
        cond = model.encode(batch)
        result = model.method.sample(model.plain_field(x0, cond), x0, nfe, sampler, None,
                                     torch.Generator().manual_seed(0))
    return chunk_positions(result.sample[0], policy.state_norm)


def time_steps(step, stream: list[Observation], reps: int, warmup: int) -> tuple[float, float]:
    for obs in stream[:warmup]:
        step(obs)
    times = []
    for obs in stream[warmup : warmup + reps]:
        start = time.perf_counter()
        step(obs)
        times.append(time.perf_counter() - start)
    ms = np.asarray(times) * 1e3
    return float(np.median(ms)), float(np.percentile(ms, 95))


def time_pair(step_a, step_b, stream: list[Observation], reps: int, warmup: int):
    """Two paths timed alternately tick by tick, so a changing machine load hits both alike."""
    for obs in stream[:warmup]:
        step_a(obs)
        step_b(obs)
    ta, tb = [], []
    for obs in stream[warmup : warmup + reps]:
        start = time.perf_counter()
        step_a(obs)
        mid = time.perf_counter()
        step_b(obs)
        ta.append(mid - start)
        tb.append(time.perf_counter() - mid)
    stats = []
    for t in (ta, tb):
        ms = np.asarray(t) * 1e3
        stats.append((float(np.median(ms)), float(np.percentile(ms, 95))))
    return stats


def parameter_table() -> list[str]:
    spec = load_cell_spec("cell_sim")
    layout = DataLayout.from_spec(spec)
    lines = ["| preset | method | U-Net | encoder (2 cameras) | total |", "|---|---|---|---|---|"]
    for name in ("cpu", "paper", "dp"):
        for method in ("temporal", "cfm"):
            counts = PolicyModel(preset(name, method), layout).parameter_counts()
            lines.append(f"| {name} | {method} | {counts['unet'] / 1e6:.2f}M | {counts['encoder'] / 1e6:.2f}M | "
                         f"{counts['total'] / 1e6:.2f}M |")
    return lines


def profile_fastest(policy: Policy, stream: list[Observation], nfe: int, reps: int) -> list[str]:
    """Where the fastest path's time goes for one step (medians over `reps` ticks)."""
    parts = {"preprocess (checks, normalize)": [], "encoder (new frames only)": [], "observation FiLM terms": [],
             "U-Net body x NFE": [], "post-process": []}
    model = policy.model
    for obs in stream[:reps]:
        t0 = time.perf_counter()
        batch = observation_batch(obs, policy.layout, policy.state_norm, policy.low_dim_norm, policy.config.encoder)
        t1 = time.perf_counter()
        with torch.inference_mode():
            x0 = model.source(batch)
            cond = policy.encode(batch)
            t2 = time.perf_counter()
            field = model.make_field(x0, cond, policy._time_cache, body=policy._body)
            t3 = time.perf_counter()
            result = model.method.sample(field, x0, nfe, "ode")
            t4 = time.perf_counter()
        chunk_positions(result.sample[0], policy.state_norm)
        t5 = time.perf_counter()
        for key, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)):
            parts[key].append(dt * 1e3)
    total = sum(float(np.median(v)) for v in parts.values())
    lines = ["| part | median ms | share |", "|---|---|---|"]
    for key, values in parts.items():
        med = float(np.median(values))
        lines.append(f"| {key} | {med:.2f} | {100 * med / total:.0f} % |")
    return lines


def compile_row(policy: Policy, stream, reps: int) -> str:
    """torch.compile (inductor, freezing) of the U-Net body, measured per body call."""
    import torch._inductor.config as inductor

    inductor.freezing = True
    model = policy.model
    batch = observation_batch(stream[0], policy.layout, policy.state_norm, policy.low_dim_norm,
                              policy.config.encoder)
    with torch.inference_mode():
        x0 = model.source(batch)
        film = model.net.combine_film(model.net.time_film(torch.zeros(1)), model.net.obs_film(model.encode(batch)))
        eager = model.net.forward_with_film
        start = time.perf_counter()
        compiled = torch.compile(eager)
        compiled(x0, x0, film)
        compile_s = time.perf_counter() - start
        res = {}
        for name, fn in (("eager", eager), ("compiled", compiled), ("onnxruntime", policy._body)):
            for _ in range(3):
                fn(x0, x0, film)
            t = time.perf_counter()
            for _ in range(reps):
                fn(x0, x0, film)
            res[name] = (time.perf_counter() - t) / reps * 1e3
    return (f"U-Net body per NFE: eager {res['eager']:.2f} ms, torch.compile {res['compiled']:.2f} ms "
            f"(compile {compile_s:.0f} s), ONNX Runtime {res['onnxruntime']:.2f} ms")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="paper", choices=["cpu", "paper", "dp"],
                   help="network size to time (train presets: cpu, paper, dp; default paper)")
    p.add_argument("--reps", type=int, default=15, help="timed ticks per row (DDPM-100: a third of it; default 15)")
    p.add_argument("--warmup", type=int, default=3, help="untimed ticks before each row's timed ones (default 3)")
    p.add_argument("--threads", type=int, help="torch / ONNX Runtime intra-op threads (default: torch's)")
    p.add_argument("--quick", action="store_true", help="5 timed ticks per row")
    p.add_argument("--compile", action="store_true", help="also time torch.compile of the U-Net body")
    args = p.parse_args(argv)
    reps = 5 if args.quick else args.reps
    if args.threads:
        torch.set_num_threads(args.threads)
    spec = load_cell_spec("cell_sim")
    info = machine()
    print(f"machine: {info['cpu']}, nproc {info['nproc']}, torch {info['torch']} ({torch.get_num_threads()} "
          f"threads), onnxruntime {info['onnxruntime']}, Python {info['python']}")
    print(f"load average before: {load()}")
    print(f"command: python tools/bench_policy.py {' '.join(sys.argv[1:] if argv is None else argv)}".rstrip())
    print("\nParameter counts (cell_sim: 2 cameras, D = 9, 4 low-dim, H = 16, To = 2)\n")
    print("\n".join(parameter_table()))
    stream = observation_stream(spec, args.warmup + reps + 2)
    table = [f"\nPolicy step, preset {args.preset} (median / p95 ms over {reps} consecutive ticks)\n",
             "| method | sampler | NFE | plain eager | fastest | speed-up |", "|---|---|---|---|---|---|"]
    policies: dict = {}
    start_all = time.perf_counter()
    for method, sampler, nfe in ROWS:
        if method not in policies:
            cfg = preset(args.preset, method)
            policies[method] = (make_policy(cfg, spec, "torch", False, args.threads),
                                make_policy(cfg, spec, "onnxruntime", True, args.threads))
        plain, fast = policies[method]
        n = max(3, reps // 3) if nfe >= 100 else reps
        (pm, pp), (fm, fp) = time_pair(
            lambda o, pl=plain, k=nfe, s=sampler: plain_step(pl, o, k, s),
            lambda o, f=fast, k=nfe, s=sampler: f.act(o, nfe=k, sampler=s, generator=0),
            stream, n, args.warmup,
        )
        label = {"temporal": "Temporal Policy", "cfm": "CFM", "ddpm": "DDPM" if sampler == "ddpm" else "DDIM"}
        table.append(f"| {label[method]} | {sampler} | {nfe} | {pm:.1f} / {pp:.1f} | {fm:.1f} / {fp:.1f} | "
                     f"{pm / fm:.2f}x |")
        print(f"  measured {table[-1]}", file=sys.stderr, flush=True)
    print("\n".join(table))
    # TP at 10 NFE along the optimization steps.
    cfg = preset(args.preset, "temporal")
    steps = [
        ("plain eager", lambda o, pl=policies["temporal"][0]: plain_step(pl, o, 10, "ode")),
        ("+ hoisted FiLM terms", make_policy(cfg, spec, "torch", False, args.threads)),
        ("+ frame-feature cache", make_policy(cfg, spec, "torch", True, args.threads)),
        ("+ ONNX Runtime (fastest)", policies["temporal"][1]),
    ]
    ladder = [f"\nTemporal Policy, 10 NFE, preset {args.preset}: one optimization at a time\n",
              "| path | median ms | p95 ms |", "|---|---|---|"]
    for name, thing in steps:
        step = thing if callable(thing) and not isinstance(thing, Policy) else (lambda o, pol=thing: pol.act(o))
        med, p95 = time_steps(step, stream, reps, args.warmup)
        ladder.append(f"| {name} | {med:.1f} | {p95:.1f} |")
    if not args.threads:
        saved = torch.get_num_threads()
        one = make_policy(cfg, spec, "onnxruntime", True, 1)
        med, p95 = time_steps(lambda o: one.act(o), stream, reps, args.warmup)
        ladder.append(f"| fastest, 1 thread | {med:.1f} | {p95:.1f} |")
        torch.set_num_threads(saved)
    print("\n".join(ladder))
    print(f"\nWhere the fastest path's time goes (Temporal Policy, 10 NFE, preset {args.preset})\n")
    print("\n".join(profile_fastest(policies["temporal"][1], stream, 10, reps)))
    if args.compile:
        print("\n" + compile_row(policies["temporal"][1], stream, reps))
    print(f"\nload average after: {load()}; benchmark wall time {time.perf_counter() - start_all:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

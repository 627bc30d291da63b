#!/usr/bin/env python3
"""Benchmark of one policy step (observation -> chunk) on this machine, per inference backend.

    python tools/bench_policy.py                    # paper preset, every backend, 2 threads then 1, ~5 min
    python tools/bench_policy.py --quick            # fewer repetitions
    python tools/bench_policy.py --preset cpu --threads 1
    python tools/bench_policy.py --backend onnx int8 --threads 2
    python tools/bench_policy.py --ladder --compile # also the one-optimization-at-a-time table, torch.compile
    python tools/bench_policy.py --ckpt runs/cams/train/temporal --threads 1 2   # a trained checkpoint, its cell

A policy step = check + normalize the observation (2 cameras x 2 frames at the cell spec's 96x96, 4 hand
joints, 16 x 9 history), encode, sample with the given NFE, un-normalize. Weights are random (timing does not
depend on them; the NFE is fixed). Paths:
- plain       : PyTorch eager, every frame encoded, full U-Net forward (time embedding + FiLM) per NFE
- eager       : the policy's `eager` backend: observation FiLM terms once per step, time FiLM terms cached per
                lambda, frames seen at the previous tick not re-encoded (the window slides by one frame per tick)
- onnx        : as eager, the U-Net body and the ResNets in ONNX Runtime (fp32)
- onnx+int8enc: as onnx with int8 ResNets (what the gate selects for the trained cpu checkpoint: policy/export.py)
- int8        : int8 U-Net body and int8 ResNets (ONNX Runtime static int8; its accuracy gate is separate)
The int8 graphs are quantized here by policy/export.py's quantize_graph with activation ranges calibrated on the
benchmark's own observation stream (timing does not depend on the ranges). Every row is measured over a stream of
consecutive ticks, all backends in turn at each tick, so a changing machine load hits them alike. Prints markdown
tables (docs/benchmarks.md, "Policy inference") with the machine (CPU model, vector extensions) and its load
before and after, so runs on a busy machine can be told apart.

--ckpt times a trained checkpoint instead: its own weights, encoders and camera layout (the cell spec it was
trained on: region of interest, per-camera sizes, low-dim keys), on the backends a deployment can select (eager,
onnx, and `auto`, what the node and tools/evaluate.py run by default: int8 where the checkpoint's graphs pass the
accuracy gate, else onnx), at 1-10 NFE of its own method and sampler.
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

from tp_policy_node.checkpoint import CheckpointError
from tp_policy_node.data.layout import DataLayout
from tp_policy_node.data.normalizer import Normalizer
from tp_policy_node.data.observation import Observation
from tp_policy_node.policy.config import PolicyConfig, preset
from tp_policy_node.policy.model import PolicyModel
from tp_policy_node.policy.policy import Policy
from tp_policy_node.policy.processing import chunk_positions, observation_batch
from tp_wam_bridge.cell_spec import load_cell_spec

ROWS = [("temporal", "ode", n) for n in (1, 2, 4, 10)] + [("ddpm", "ddpm", 100)]
ALL_ROWS = ROWS[:4] + [("cfm", "ode", n) for n in (1, 2, 4, 10)] + [
    ("ddpm", "ddpm", 100), ("ddpm", "ddim", 10), ("ddpm", "ddim", 16)]
BACKENDS = ("plain", "eager", "onnx", "onnx+int8enc", "int8")


def machine() -> dict:
    cpu = "unknown CPU"
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            cpu = line.split(":", 1)[1].strip()
            break
    import onnxruntime

    flags = set()
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            break
    wanted = ["avx2", "fma", "f16c", "avx512f", "avx512_vnni", "avx_vnni", "avx512_bf16", "amx_bf16", "amx_int8"]
    ext = [f for f in wanted if f in flags]
    return {"cpu": cpu, "nproc": os.cpu_count(), "python": platform.python_version(), "torch": torch.__version__,
            "onnxruntime": onnxruntime.__version__, "torch_threads": torch.get_num_threads(),
            "extensions": ext, "missing": [f for f in wanted if f not in flags]}


def load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def make_policy(config: PolicyConfig, spec, backend: str, frame_cache: bool, threads: int | None,
                int8_graphs: dict | None = None) -> Policy:
    torch.manual_seed(0)
    layout = DataLayout.from_spec(spec)
    model = PolicyModel(config, layout)
    rng = np.random.default_rng(0)
    state_norm = Normalizer.fit(rng.normal(size=(100, layout.state_dim)), names=layout.state_names)
    low_norm = Normalizer.fit(rng.normal(size=(100, layout.low_dim_dim)), names=layout.low_dim_names)
    return Policy(model, state_norm, low_norm, spec=spec, backend=backend, frame_cache=frame_cache, threads=threads,
                  int8_graphs=int8_graphs)


def int8_graphs_for(policy: Policy, stream: list[Observation]) -> dict[str, bytes]:
    """int8 U-Net body and ResNets of `policy`'s (random) weights, calibrated on observations of the stream."""
    import tempfile

    from tp_policy_node.policy.export import BODY_INT8, calibration_inputs, encoder_file, quantize_graph
    from tp_policy_node.policy.runtime import image_encoder_onnx, unet_body_onnx

    model = policy.model
    batches = [observation_batch(o, policy.layout, policy.state_norm, policy.low_dim_norm, policy.config.encoder)
               for o in stream[:8]]
    batch = {"x0": torch.cat([b["x0"] for b in batches]),
             "low_dim": torch.cat([b["low_dim"] for b in batches]) if batches[0]["low_dim"] is not None else None,
             "images": {c: torch.cat([b["images"][c] for b in batches]) for c in batches[0]["images"]}}
    body_feeds, image_feeds = calibration_inputs(model, batch)
    enc = model.encoder
    with tempfile.TemporaryDirectory(prefix="tp_bench_") as tmp:
        graphs = {BODY_INT8: quantize_graph(unet_body_onnx(model.net, model.horizon), body_feeds, Path(tmp), True)}
        for cam in enc.cameras:
            graphs[encoder_file(cam)] = quantize_graph(image_encoder_onnx(enc.image_encoders[cam], enc.crop_hw[cam]),
                                                       image_feeds[cam], Path(tmp), True)
    return graphs


def make_backends(config: PolicyConfig, spec, names, threads, stream) -> dict:
    """{backend name: step(obs, nfe, sampler)} for the benchmark's backends."""
    from tp_policy_node.policy.export import BODY_INT8

    steps = {}
    eager = make_policy(config, spec, "eager", True, threads)
    graphs = int8_graphs_for(eager, stream) if {"int8", "onnx+int8enc"} & set(names) else {}
    for name in names:
        if name == "plain":
            pol = make_policy(config, spec, "eager", False, threads)
            steps[name] = lambda o, k, s, pl=pol: plain_step(pl, o, k, s)
            continue
        if name == "eager":
            pol = eager
        elif name == "onnx":
            pol = make_policy(config, spec, "onnx", True, threads)
        elif name == "onnx+int8enc":
            pol = make_policy(config, spec, "int8", True, threads, {k: v for k, v in graphs.items() if k != BODY_INT8})
        else:
            pol = make_policy(config, spec, "int8", True, threads, graphs)
        steps[name] = lambda o, k, s, p=pol: p.act(o, nfe=k, sampler=s, generator=0)
        steps[name].policy = pol
    return steps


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


CKPT_BACKENDS = ("eager", "onnx", "auto")


def checkpoint_table(ckpt: str, threads: int, reps: int, warmup: int) -> tuple[list[str], dict]:
    """One table for a trained checkpoint: NFE 1, 2, 4, 10 x the backends of CKPT_BACKENDS, at `threads`."""
    torch.set_num_threads(threads)
    policies = {b: Policy.from_checkpoint(ckpt, backend=b, threads=threads) for b in CKPT_BACKENDS}
    first = policies["eager"]
    spec = first.spec
    if spec is None:
        raise CheckpointError(f"{ckpt}: no cell spec (a Robomimic checkpoint): no camera layout to time it on")
    stream = observation_stream(spec, warmup + reps + 2)
    auto = policies["auto"]
    chosen = f"{auto.backend}: network {auto.precision['unet']}, encoders {auto.precision['encoders']}"
    cams = ", ".join(f"{c.name} {c.policy_width}x{c.policy_height}" for c in spec.policy_cameras)
    table = [f"\nPolicy step, checkpoint {first.checkpoint_dir} ({first.method}, encoder "
             f"{first.config.encoder.trunk}, cameras {cams}, "
             f"{spec.low_dim_dim} low-dim), {threads} thread{'s' if threads > 1 else ''} (median / p95 ms over "
             f"{reps} consecutive ticks; auto chose {chosen})\n",
             f"| NFE | {' | '.join(CKPT_BACKENDS)} |", "|---|" + "---|" * len(CKPT_BACKENDS)]
    medians = {}
    for nfe in (1, 2, 4, 10):
        steps = [lambda o, p=policies[b], k=nfe: p.act(o, nfe=k, generator=0) for b in CKPT_BACKENDS]
        for p in policies.values():
            p.reset()
        stats = time_round_robin(steps, stream, reps, warmup)
        table.append(f"| {nfe} | " + " | ".join(f"{m:.1f} / {q:.1f}" for m, q in stats) + " |")
        medians.update({(nfe, b): m for b, (m, _) in zip(CKPT_BACKENDS, stats)})
        print(f"  measured {table[-1]}", file=sys.stderr, flush=True)
    return table, {"medians": medians, "policies": policies, "stream": stream}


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


def time_round_robin(steps: list, stream: list[Observation], reps: int, warmup: int):
    """Paths timed in turn at every tick (the order rotating), so a changing machine load hits all alike."""
    for obs in stream[:warmup]:
        for step in steps:
            step(obs)
    times = [[] for _ in steps]
    for k, obs in enumerate(stream[warmup : warmup + reps]):
        order = list(range(len(steps)))
        order = order[k % len(order):] + order[: k % len(order)]
        for i in order:
            start = time.perf_counter()
            steps[i](obs)
            times[i].append(time.perf_counter() - start)
    stats = []
    for t in times:
        ms = np.asarray(t) * 1e3
        stats.append((float(np.median(ms)), float(np.percentile(ms, 95))))
    return stats


def time_pair(step_a, step_b, stream: list[Observation], reps: int, warmup: int):
    return time_round_robin([step_a, step_b], stream, reps, warmup)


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
             "network body x NFE": [], "post-process": []}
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


def backend_table(args, spec, stream, reps: int, threads: int, rows) -> tuple[list[str], dict]:
    """One table: every row (method, sampler, NFE) x every backend, at `threads` threads."""
    torch.set_num_threads(threads)
    names = list(args.backend)
    head = " | ".join(f"{n}" for n in names)
    table = [f"\nPolicy step, preset {args.preset}, {threads} thread{'s' if threads > 1 else ''} "
             f"(median / p95 ms over {reps} consecutive ticks; x = plain / backend)\n",
             f"| method | sampler | NFE | {head} | {' | '.join(f'x {n}' for n in names if n != 'plain')} |",
             "|---|---|---|" + "---|" * (2 * len(names) - ("plain" in names))]
    backends: dict = {}
    medians: dict = {}
    for method, sampler, nfe in rows:
        if method not in backends:
            backends[method] = make_backends(preset(args.preset, method), spec, names, threads, stream)
        steps = backends[method]
        n = max(3, reps // 3) if nfe >= 100 else reps
        stats = time_round_robin([lambda o, f=steps[b], k=nfe, s=sampler: f(o, k, s) for b in names], stream, n,
                                 args.warmup)
        label = {"temporal": "Temporal Policy", "cfm": "CFM", "ddpm": "DDPM" if sampler == "ddpm" else "DDIM"}
        cells = " | ".join(f"{m:.1f} / {p:.1f}" for m, p in stats)
        ratios = ""
        if "plain" in names:
            plain = stats[names.index("plain")][0]
            ratios = " | ".join(f"{plain / m:.2f}x" for b, (m, _) in zip(names, stats) if b != "plain")
        table.append(f"| {label[method]} | {sampler} | {nfe} | {cells} | {ratios} |")
        for b, (m, _) in zip(names, stats):
            medians[(method, sampler, nfe, b)] = m
        print(f"  measured {table[-1]}", file=sys.stderr, flush=True)
    return table, {"medians": medians, "backends": backends}


def targets(medians: dict, names, threads: int) -> list[str]:
    """The issue's targets from one table's medians: TP-10 <= 40 ms, >= 3x plain, >= 9x DDPM-100 (same backend)."""
    lines = []
    for b in names:
        tp = medians.get(("temporal", "ode", 10, b))
        if tp is None:
            continue
        parts = [f"{b}: TP-10 {tp:.1f} ms ({'<=' if tp <= 40 else '>'} 40 ms)"]
        plain = medians.get(("temporal", "ode", 10, "plain"))
        if plain and b != "plain":
            parts.append(f"{plain / tp:.2f}x plain")
        ddpm = medians.get(("ddpm", "ddpm", 100, b))
        if ddpm:
            parts.append(f"DDPM-100 / TP-10 = {ddpm / tp:.1f}x")
        lines.append(f"- {threads} thread{'s' if threads > 1 else ''}, " + ", ".join(parts))
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="paper", choices=["cpu", "paper", "dp"],
                   help="network size to time (train presets: cpu, paper, dp; default paper)")
    p.add_argument("--reps", type=int, default=15, help="timed ticks per row (DDPM-100: a third of it; default 15)")
    p.add_argument("--warmup", type=int, default=3, help="untimed ticks before each row's timed ones (default 3)")
    p.add_argument("--threads", type=int, nargs="+", default=[2, 1],
                   help="torch / ONNX Runtime intra-op threads, one table each (default: 2 then 1)")
    p.add_argument("--backend", nargs="+", default=list(BACKENDS), choices=list(BACKENDS),
                   help="backends to compare (default all; 'plain' is the unhoisted eager reference)")
    p.add_argument("--all-methods", action="store_true", help="also CFM at 1-10 NFE and DDIM at 10 and 16")
    p.add_argument("--quick", action="store_true", help="5 timed ticks per row")
    p.add_argument("--ladder", action="store_true", help="also the one-optimization-at-a-time table (TP-10)")
    p.add_argument("--compile", action="store_true", help="also time torch.compile of the U-Net body")
    p.add_argument("--ckpt", help="time this trained checkpoint (its cell, weights, encoders) instead of a preset")
    args = p.parse_args(argv)
    reps = 5 if args.quick else args.reps
    if args.ckpt:
        return main_checkpoint(args, reps, sys.argv[1:] if argv is None else argv)
    spec = load_cell_spec("cell_sim")
    print_header(sys.argv[1:] if argv is None else argv)
    print("\nParameter counts (cell_sim: 2 cameras, D = 9, 4 low-dim, H = 16, To = 2)\n")
    print("\n".join(parameter_table()))
    stream = observation_stream(spec, args.warmup + reps + 2)
    start_all = time.perf_counter()
    rows = ALL_ROWS if args.all_methods else ROWS
    summary = []
    last = None
    for threads in args.threads:
        table, last = backend_table(args, spec, stream, reps, threads, rows)
        print("\n".join(table))
        print(f"(load average now: {load()})")
        summary += targets(last["medians"], args.backend, threads)
    print("\nTargets (paper: TP-10 <= 40 ms median, >= 3x plain, DDPM-100 >= 9x TP-10 on the same backend)\n")
    print("\n".join(summary))
    temporal = last["backends"]["temporal"]
    for name in ("onnx", "onnx+int8enc", "int8"):
        if name in temporal:
            print(f"\nWhere the {name} step's time goes (Temporal Policy, 10 NFE, preset {args.preset}, "
                  f"{args.threads[-1]} thread(s))\n")
            print("\n".join(profile_fastest(temporal[name].policy, stream, 10, reps)))
    if args.ladder:
        cfg = preset(args.preset, "temporal")
        threads = args.threads[-1]
        plain = make_policy(cfg, spec, "eager", False, threads)
        steps = [
            ("plain eager", lambda o, pl=plain: plain_step(pl, o, 10, "ode")),
            ("+ hoisted FiLM terms", make_policy(cfg, spec, "eager", False, threads)),
            ("+ frame-feature cache", make_policy(cfg, spec, "eager", True, threads)),
            ("+ ONNX Runtime", make_policy(cfg, spec, "onnx", True, threads)),
        ]
        ladder = [f"\nTemporal Policy, 10 NFE, preset {args.preset}: one optimization at a time\n",
                  "| path | median ms | p95 ms |", "|---|---|---|"]
        for name, thing in steps:
            step = thing if not isinstance(thing, Policy) else (lambda o, pol=thing: pol.act(o))
            med, p95 = time_steps(step, stream, reps, args.warmup)
            ladder.append(f"| {name} | {med:.1f} | {p95:.1f} |")
        print("\n".join(ladder))
    if args.compile:
        print("\n" + compile_row(make_policy(preset(args.preset, "temporal"), spec, "onnx", True, args.threads[-1]),
                                 stream, reps))
    print(f"\nload average after: {load()}; benchmark wall time {time.perf_counter() - start_all:.0f} s")
    return 0


def print_header(argv) -> None:
    """The machine, its load and the command: what every table of this benchmark is read beside."""
    info = machine()
    print(f"machine: {info['cpu']}, nproc {info['nproc']}, vector extensions {' '.join(info['extensions'])} "
          f"(not: {' '.join(info['missing'])}), torch {info['torch']}, onnxruntime {info['onnxruntime']}, "
          f"Python {info['python']}")
    print(f"load average before: {load()}")
    print(f"command: python tools/bench_policy.py {' '.join(argv)}".rstrip())


def main_checkpoint(args, reps: int, argv) -> int:
    print_header(argv)
    start_all = time.perf_counter()
    summary = []
    for threads in args.threads:
        try:
            table, last = checkpoint_table(args.ckpt, threads, reps, args.warmup)
        except CheckpointError as exc:
            print(f"bench_policy.py: {exc}", file=sys.stderr)
            return 2
        print("\n".join(table))
        print(f"(load average now: {load()})")
        method = last["policies"]["auto"].method
        summary.append(f"- {threads} thread{'s' if threads > 1 else ''}: auto, {method} at 10 NFE "
                       f"{last['medians'][(10, 'auto')]:.1f} ms median")
        print(f"\nWhere the auto step's time goes (10 NFE, {threads} thread(s))\n")
        print("\n".join(profile_fastest(last["policies"]["auto"], last["stream"], 10, reps)))
    print("\nThe default backend's whole step (both encoders + 10 NFE)\n")
    print("\n".join(summary))
    print(f"\nload average after: {load()}; benchmark wall time {time.perf_counter() - start_all:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

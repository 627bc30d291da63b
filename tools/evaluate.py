#!/usr/bin/env python3
"""Closed-loop evaluation of a checkpoint on the simulated cell: policy core + bridge core + sim in lockstep.

    python tools/evaluate.py --ckpt runs/demo/train/tp --episodes 50 --seed 100000
    python tools/evaluate.py --ckpt ... --episodes 20 --nfe 4 --sampler sde --noise-scale 0.5 --workers 2
    python tools/evaluate.py --ckpt ... --episodes 10 --videos 0 1 --out runs/eval/tp     # mp4 of episodes 0, 1
    python tools/evaluate.py --replay-demos runs/demo/data/demos.hdf5 --episodes 20       # the imitation ceiling

Each episode is a held-out scene (seed, seed + 1, ...; seeds the checkpoint was trained on are refused). The
bridge core runs in POLICY mode (chunk executor, receding horizon of K executed rows); the policy sees exactly
what the policy node would (the live resampler fed by the sim's streams at their rates, the same image resize);
each chunk reaches the bridge only after its inference time has passed in simulated time (--latency). Printed
and written (--out DIR/eval.json, or --json FILE): success rate with a 95 % interval, phase reached, episode
time, per-step latency, transport cost and straightness of every chunk's integration, and each episode.
--replay-demos runs the demos themselves instead of a policy: each demo's own future rows as the chunks, on its
own (training) scene, through the same scheduler, bridge executor and cell; its success rate is the ceiling of
any policy that imitates those demos (tp_policy_node/evaluation/demo_replay.py).
Exit status: 0 evaluated, 2 bad arguments or a checkpoint that does not fit the cell, 3 seeds not held out,
143 stopped by SIGTERM (the episode workers of --workers are stopped with it).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import signal
import sys
from pathlib import Path

from tp_policy_node.checkpoint import CheckpointError
from tp_policy_node.data.dataset_file import DatasetError
from tp_policy_node.evaluation.config import HELD_OUT_SEED_BASE, EvalConfig
from tp_policy_node.evaluation.demo_replay import ReplayError, replay_demos
from tp_policy_node.evaluation.runner import evaluate
from tp_policy_node.evaluation.seeds import HeldOutError
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError, from_dict, read_mapping, save_json, save_yaml
from tp_wam_bridge.control.config import load_bridge_config
from tp_wam_bridge.sim.config import DEFAULT_TASK, TASKS, SimCellConfig, load_sim_config, with_task


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--ckpt", help="checkpoint directory or training run directory (its latest)")
    what.add_argument("--replay-demos", metavar="DATASET",
                      help="replay the demos of this dataset file as chunks (the ceiling) instead of a policy")
    p.add_argument("--episodes", type=int, help="number of episodes (default 20)")
    p.add_argument("--seed", type=int, help=f"scene seed of the first episode (default {HELD_OUT_SEED_BASE})")
    p.add_argument("--nfe", type=int, help="network evaluations per chunk (default: the method's)")
    p.add_argument("--sampler", help="ode | sde | heun (temporal), ode | heun (cfm), ddpm | ddim (ddpm)")
    p.add_argument("--noise-scale", type=float, help="temporal sde: g = noise_scale * gamma")
    p.add_argument("--execute-steps", type=int, help="K executed rows per chunk (default: the checkpoint's)")
    p.add_argument("--replan", choices=["execute", "tick"], help="receding horizon (default) or every 10 Hz tick")
    p.add_argument("--latency", choices=["wall", "cpu", "fixed"], help="what delays a chunk (default wall)")
    p.add_argument("--fixed-latency-s", type=float, help="the delay with --latency fixed")
    p.add_argument("--max-episode-s", type=float, help="simulated time limit per episode (default 30)")
    p.add_argument("--workers", type=int, help="episodes in parallel processes (default 1)")
    p.add_argument("--threads", type=int, help="torch threads per process (default 1)")
    p.add_argument("--backend", choices=["auto", "eager", "onnx", "int8"],
                   help="inference backend (default auto: int8 where the checkpoint's export passed its accuracy "
                        "gate, else onnx fp32)")
    p.add_argument("--videos", type=int, nargs="*", help="episode indices (0-based) to record as mp4 (needs --out)")
    p.add_argument("--config", help="EvalConfig YAML (flags override its values)")
    p.add_argument("--spec", help="the simulated cell's spec (default: the checkpoint's own when it is a simulated "
                   "cell's, e.g. cell_sim_jpeg_held or cell_sim_privileged, else cell_sim)")
    p.add_argument("--sim-config", help="SimCellConfig YAML (default: the built-in cell)")
    p.add_argument("--task", help=f"task of the ladder to evaluate on: {', '.join(TASKS)} (default: the sim "
                   f"config's, {DEFAULT_TASK} for the built-in cell); a checkpoint trained on another is refused")
    p.add_argument("--bridge-config", help="BridgeConfig YAML (default: the shipped one)")
    p.add_argument("--out", help="output folder: eval.json, eval_config.yaml, videos/")
    p.add_argument("--json", help="also write the report to this file")
    p.add_argument("--allow-demo-seeds", action="store_true",
                   help="evaluate on training scenes anyway (debugging only; the report says so)")
    p.add_argument("--quiet", action="store_true", help="no per-episode lines")
    return p.parse_args(argv)


def build_config(args: argparse.Namespace) -> EvalConfig:
    data = read_mapping(args.config) if args.config else {}
    flags = {"episodes": args.episodes, "seed": args.seed, "nfe": args.nfe, "sampler": args.sampler,
             "noise_scale": args.noise_scale, "execute_steps": args.execute_steps, "replan": args.replan,
             "latency": args.latency, "fixed_latency_s": args.fixed_latency_s, "max_episode_s": args.max_episode_s,
             "workers": args.workers, "threads": args.threads, "backend": args.backend,
             "videos": list(args.videos) if args.videos is not None else None}
    data.update({k: v for k, v in flags.items() if v is not None})
    if args.allow_demo_seeds:
        data["allow_demo_seeds"] = True
    return from_dict(EvalConfig, data, source=args.config or "command line")


def stop_workers_on_sigterm() -> None:
    """SIGTERM (`timeout`, a scheduler, kill) stops the episode worker processes too, then exits 143. Left to the
    default, only this process dies and every spawned worker plays its episodes on, orphaned, for minutes."""

    def stop(signum, frame):
        for child in multiprocessing.active_children():
            child.terminate()
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, stop)


def main(argv=None) -> int:
    args = parse_args(argv)
    stop_workers_on_sigterm()
    try:
        config = build_config(args)
        spec = load_cell_spec(args.spec) if args.spec else None
        sim_config = with_task(load_sim_config(args.sim_config) if args.sim_config else SimCellConfig(), args.task)
        bridge_config = load_bridge_config(args.bridge_config)
    except ConfigError as exc:
        print(f"evaluate.py: config error: {exc}", file=sys.stderr)
        return 2
    if config.videos and not args.out:
        print("evaluate.py: --videos needs --out (the videos go to OUT/videos/)", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        save_yaml(config, out / "eval_config.yaml")

    def progress(r, done, total):
        if not args.quiet:
            lat = sorted(r.latency_ms)
            med = lat[len(lat) // 2] if lat else float("nan")
            print(f"[{done}/{total}] seed {r.seed}: {'SUCCESS' if r.success else 'fail   '} phase {r.phase:12s} "
                  f"{r.duration_s:5.1f} s sim, {r.chunks} chunks, latency median {med:.0f} ms, {r.end_reason}",
                  flush=True)

    try:
        if args.replay_demos:
            report = replay_demos(args.replay_demos, config, spec or "cell_sim", sim_config, bridge_config, out,
                                  progress)
        else:
            report = evaluate(args.ckpt, config, spec, sim_config, bridge_config, out, progress)
    except (CheckpointError, ReplayError, DatasetError) as exc:
        print(f"evaluate.py: {exc}", file=sys.stderr)
        return 2
    except HeldOutError as exc:
        print(f"evaluate.py: {exc}", file=sys.stderr)
        return 3
    report.pop("_results", None)
    if args.json:
        save_json(report, args.json)
    s = report["summary"]
    lo, hi = s["success_ci95"]
    print(json.dumps({
        "checkpoint": report["checkpoint"]["path"], "method": report["checkpoint"]["method"], "task": report["task"],
        "cell_spec": report["checkpoint"].get("cell_spec"), "observation": report["checkpoint"].get("observation"),
        "backend": report["checkpoint"].get("backend"), "nfe": report["nfe"],
        "sampler": report["sampler"], "episodes": s["episodes"], "success_rate": s["success_rate"],
        "success_ci95": [round(lo, 3), round(hi, 3)], "phase_reached_rate": s["phase_reached_rate"],
        "time_to_success_s_mean": s["time_to_success_s"]["mean"], "latency_ms_median": s["latency_ms"]["median"],
        "latency_cpu_ms_median": s["latency_cpu_ms"]["median"], "transport_ee_mean": s["transport_ee"]["mean"],
        "straightness_ee_mean": s["straightness_ee"]["mean"], "seeds": [report["seeds"]["first"],
                                                                        report["seeds"]["last"]],
        "notes": report["seeds"]["notes"], "report": str(out / "eval.json") if out else args.json,
    }, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

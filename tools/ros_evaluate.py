#!/usr/bin/env python3
"""Closed-loop success over the real ROS 2 graph: sim_cell + bridge + the `policy` node, one launch per scene.

    source /opt/ros/jazzy/setup.bash && source ros2_ws/install/setup.bash     # (the shared kit: docs/ros_bringup.md)
    python tools/ros_evaluate.py --ckpt runs/demo/train/temporal --episodes 20 --out runs/eval_ros/temporal
    python tools/ros_evaluate.py --replay-demos runs/demo/data/demos.hdf5 --episodes 20 --out runs/eval_ros/replay

Each episode starts `ros2 launch tp_wam_bridge sim_cell.launch.py` on one held-out scene (seed, seed + 1, ...;
the checkpoint's demo seeds are refused) on sim time, with the policy node's defaults (receding horizon, backend
auto), in a DDS domain of its own on this machine; waits until the bridge publishes and the policy ticks; asks
the bridge for POLICY (/tp/set_mode); and ends when the cell's task judge (/sim/task_status) says the episode is
over, or --max-episode-s of simulated time after POLICY began; then Ctrl-C. --replay-demos runs each demo's own
rows through the policy node instead (`replay_demo:=DATA:demo_N`, on the demo's scene): the ceiling over ROS.
Written (--out DIR): eval.json in tools/evaluate.py's layout (plus `over_ros`: the launch command, domain,
real-time factor), and logs/episode_NNN.log of each launch. Exit status: 0 evaluated, 2 bad arguments or no ROS,
3 seeds not held out, 4 an episode could not start (its log says why).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from tp_policy_node.checkpoint import CheckpointError, read_policy_meta, resolve_checkpoint_dir
from tp_policy_node.data.task import checkpoint_task
from tp_policy_node.evaluation.config import HELD_OUT_SEED_BASE, EvalConfig
from tp_policy_node.evaluation.episode import check_receding_horizon
from tp_policy_node.evaluation.over_ros import (
    STARTUP_TIMEOUT_S,
    LaunchedCell,
    LaunchSettings,
    RosEpisode,
    default_domain_id,
    episode_wall_timeout_s,
    free_udp_port,
    ros_environment,
    wait_for,
)
from tp_policy_node.evaluation.runner import checkpoint_sim_spec, episodes_report
from tp_policy_node.evaluation.seeds import HeldOutError, check_held_out, checkpoint_demo_seeds
from tp_policy_node.serve.checkpoint_spec import spec_argument
from tp_policy_node.serve.params import DEPLOYED_BACKEND
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError, save_json
from tp_wam_bridge.control.config import load_bridge_config
from tp_wam_bridge.sim.config import SimCellConfig, load_sim_config, with_task


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--ckpt", help="checkpoint directory or training run directory (its latest)")
    what.add_argument("--replay-demos", metavar="DATASET", help="replay this dataset's demos through the policy node")
    p.add_argument("--episodes", type=int, default=20, help="number of episodes (default 20)")
    p.add_argument("--seed", type=int, default=HELD_OUT_SEED_BASE, help="scene seed of the first episode")
    p.add_argument("--spec", help="cell spec (default: the checkpoint's own when privileged, else cell_sim; the "
                   "dataset's for --replay-demos)")
    p.add_argument("--task", help="task (default: the checkpoint's / the dataset's)")
    p.add_argument("--nfe", type=int, default=10, help="the policy node's nfe (default 10)")
    p.add_argument("--backend", default=DEPLOYED_BACKEND, choices=["auto", "eager", "onnx", "int8"],
                   help="the policy node's backend (default: its own default, auto)")
    p.add_argument("--replan", default="execute", choices=["execute", "tick"], help="the node's schedule")
    p.add_argument("--threads", type=int, default=0, help="the policy node's CPU threads (0: its default)")
    p.add_argument("--max-episode-s", type=float, default=25.0, help="simulated seconds after POLICY began")
    p.add_argument("--success-hold-s", type=float, default=0.5, help="(the cell's judge uses its own, 0.5 s)")
    p.add_argument("--real-time-factor", type=float, default=1.0, help="the simulated cell's pace on sim time")
    p.add_argument("--bridge-config", default="", help="bridge YAML ('' = the shipped one)")
    p.add_argument("--sim-config", default="", help="simulated cell YAML ('' = the built-in cell; --task overrides)")
    p.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID of the episodes (default 100 + pid %% 100)")
    p.add_argument("--out", required=True, help="output folder: eval.json, logs/")
    p.add_argument("--allow-demo-seeds", action="store_true", help="evaluate on training scenes anyway")
    return p.parse_args(argv)


def plan(args) -> tuple[LaunchSettings, list[tuple[int, str]], dict, EvalConfig, object]:
    """(launch settings, [(seed, replay source or '')], checkpoint record, eval config, spec) for the episodes."""
    config = EvalConfig(episodes=args.episodes, seed=args.seed, nfe=args.nfe, replan=args.replan,
                        max_episode_s=args.max_episode_s, success_hold_s=args.success_hold_s, backend=args.backend,
                        allow_demo_seeds=args.allow_demo_seeds)
    config.validate()
    if args.replay_demos:
        from tp_policy_node.data.dataset_file import DatasetFile
        from tp_policy_node.data.layout import DataLayout
        from tp_policy_node.data.task import dataset_task
        from tp_policy_node.evaluation.demo_replay import replayable_demos

        with DatasetFile(args.replay_demos) as ds:
            spec, task = ds.spec, args.task or dataset_task(ds)
            demos, _ = replayable_demos(ds)
            execute_steps = DataLayout.from_spec(spec).windows.execute if spec is not None else 0
        if spec is None or not demos:
            raise ConfigError("replay_demos", f"{args.replay_demos}: no demo with a traceable scene to replay")
        episodes = [(seed, f"{args.replay_demos}:{name}") for name, seed in demos[: args.episodes]]
        record = {"path": str(args.replay_demos), "method": "demo_replay", "backend": "demo",
                  "execute_steps": execute_steps}
    else:
        meta = read_policy_meta(resolve_checkpoint_dir(args.ckpt))
        own = checkpoint_sim_spec(meta)
        spec = load_cell_spec(args.spec) if args.spec else (own if not isinstance(own, str) else load_cell_spec(own))
        task = args.task or checkpoint_task(meta)
        seeds = config.episode_seeds()
        check_held_out(seeds, checkpoint_demo_seeds(meta), config.allow_demo_seeds)
        episodes = [(s, "") for s in seeds]
        record = {"path": str(args.ckpt), "method": (meta.get("method") or {}).get("name"), "step": meta.get("step"),
                  "backend": args.backend, "task": task, "cell_spec": spec.name,
                  "observation": spec.observation_kind, "execute_steps": meta["layout"]["windows"]["execute"]}
    settings = LaunchSettings(spec=args.spec or spec_argument(spec, Path(args.out)), task=task or "",
                              ckpt=args.ckpt or "",
                              nfe=args.nfe, backend=args.backend, replan=args.replan,
                              cameras=bool(spec.policy_cameras), real_time_factor=args.real_time_factor,
                              bridge_config=args.bridge_config, sim_config=args.sim_config, threads=args.threads)
    return settings, episodes, record, config, spec


def run_one(index: int, seed: int, replay: str, settings: LaunchSettings, spec, config: EvalConfig, env, log_dir,
            context) -> tuple[RosEpisode, float, float]:
    """One episode over ROS: (its record, wall seconds, CPU seconds of the launch's processes)."""
    from tp_policy_node.nodes.ros_evaluator_node import EpisodeListener

    launch = LaunchSettings(**{**settings.__dict__, "replay_demo": replay})
    episode = RosEpisode(index, seed, config.max_episode_s)
    cell = LaunchedCell(launch.command(seed, free_udp_port()), log_dir / f"episode_{index:03d}.log", env)
    listener = EpisodeListener(context, spec, episode)
    wall0 = time.monotonic()
    try:
        if not wait_for(lambda: listener.ready() or not cell.alive(), STARTUP_TIMEOUT_S):
            episode.error = f"the launch did not come up within {STARTUP_TIMEOUT_S:.0f} s (log: {cell.log_path})"
        elif not cell.alive():
            episode.error = f"the launch ended at start (log: {cell.log_path}):\n{cell.tail()}"
        else:
            answer = listener.request_policy(f"tools/ros_evaluate.py episode {index} (seed {seed})")
            if not answer.startswith("accepted"):
                episode.error = f"POLICY not accepted: {answer}"
            else:
                limit = episode_wall_timeout_s(config.max_episode_s, settings.real_time_factor)
                over = wait_for(lambda: episode.over() is not None or not cell.alive(), limit, 0.1)
                if not cell.alive():
                    episode.error = f"the launch ended during the episode (log: {cell.log_path}):\n{cell.tail()}"
                elif not over:
                    episode.error = f"no verdict within {limit:.0f} s of wall time (log: {cell.log_path})"
    finally:
        code, cpu = cell.stop()
        listener.close()
    if code != 0:
        episode.notes.append(f"the launch did not end cleanly on Ctrl-C (exit code {code}; log: {cell.log_path})")
    return episode, time.monotonic() - wall0, cpu


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        from tp_policy_node.nodes.ros_evaluator_node import ros_context
    except ImportError:
        print("ros_evaluate.py: rclpy is not importable: source a ROS 2 Jazzy and this workspace first "
              "(docs/ros_bringup.md)", file=sys.stderr)
        return 2
    try:
        settings, episodes, record, config, spec = plan(args)
        bridge_config = load_bridge_config(args.bridge_config or None)
        # The bridge the launch starts reads this YAML: one that holds every chunk before its K rows run out
        # would be measured as a failing policy.
        check_receding_horizon(bridge_config, record["execute_steps"], 1.0 / spec.policy_rate_hz)
    except (ConfigError, CheckpointError) as exc:
        print(f"ros_evaluate.py: {exc}", file=sys.stderr)
        return 2
    except HeldOutError as exc:
        print(f"ros_evaluate.py: {exc}", file=sys.stderr)
        return 3
    out = Path(args.out)
    log_dir = out / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    domain = args.domain_id if args.domain_id is not None else default_domain_id()
    env = ros_environment(domain)
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    results, wall0 = [], time.perf_counter()
    with ros_context() as context:
        for i, (seed, replay) in enumerate(episodes):
            ep, wall_s, cpu_s = run_one(i, seed, replay, settings, spec, config, env, log_dir, context)
            r = ep.result(wall_s, cpu_s)
            results.append(r)
            print(f"[{i + 1}/{len(episodes)}] seed {seed}: {'SUCCESS' if r.success else 'fail   '} phase {r.phase:12s} "
                  f"{r.duration_s:5.1f} s sim, {r.chunks} chunks, {wall_s:5.1f} s wall, {r.end_reason}", flush=True)
    sim_config = with_task(load_sim_config(args.sim_config) if args.sim_config else SimCellConfig(),
                           settings.task or None)
    report = episodes_report(record, config, sim_config, bridge_config, nfe=args.nfe, sampler=None,
                             seeds={"first": episodes[0][0], "last": episodes[-1][0],
                                    "notes": ["over ROS: each episode's clock starts when POLICY starts"]},
                             results=results, wall_s=time.perf_counter() - wall0)
    report["over_ros"] = {"launch": settings.command(episodes[0][0], 0), "domain_id": domain,
                          "real_time_factor": args.real_time_factor, "judge": "/sim/task_status (sim/task_judge.py)"}
    save_json(report, out / "eval.json")
    s = report["summary"]
    print(json.dumps({"over_ros": True, "method": record.get("method"), "task": report["task"],
                      "episodes": s["episodes"], "success_rate": s["success_rate"], "success_ci95": s["success_ci95"],
                      "phase_reached_rate": s["phase_reached_rate"], "errors": s["errors"],
                      "report": str(out / "eval.json")}, indent=1))
    return 4 if any(r.error for r in results) and not any(r.success for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Train a one-step Temporal Policy student on its own closed-loop states (train/on_policy.py: DAgger with the
teacher's 10-NFE ODE as the expert).

    python tools/distill_on_policy.py --teacher runs/demo/train/temporal --out runs/demo/student \
        --sim-config runs/demo/sim_config.yaml --bridge-config runs/demo/bridge_config.yaml
    python tools/distill_on_policy.py --teacher ... --out ... --rounds 2 --rollout-episodes 10 --steps 200
    python tools/distill_on_policy.py --config my_on_policy.yaml --out ... --resume   # go on after the last round

Each round rolls the student out at 1 NFE on scenes of their own seed range (--rollout-seed; the student's
checkpoint records them and evaluations there are refused), labels every observation it acted on with the
teacher's ODE sample, and fine-tunes the student on all observations so far. The student is a normal checkpoint
(<out>/checkpoints/step_*/, safetensors + JSON) that runs at 1 NFE: evaluate it with
`tools/evaluate.py --ckpt <out> --nfe 1` and deploy it like any other. One JSON record per round is printed and
kept in <out>/rounds.jsonl; the last line of output is a JSON summary. Exit status: 0 done, 2 bad config or
checkpoint, 3 an existing run (use --resume).
"""

from __future__ import annotations

import argparse
import json
import sys

from tp_policy_node.checkpoint import CheckpointError
from tp_policy_node.evaluation.seeds import HeldOutError
from tp_policy_node.train.config import set_dotted, set_items
from tp_policy_node.train.on_policy import ExistingRunError, distill_on_policy, load_on_policy_config
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.control.config import load_bridge_config
from tp_wam_bridge.sim.config import TASKS, SimCellConfig, load_sim_config, with_task


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--teacher", help="Temporal Policy checkpoint or training run directory (config `teacher`)")
    p.add_argument("--out", required=True, help="output folder of the student")
    p.add_argument("--config", help="OnPolicyConfig YAML (flags override its values)")
    p.add_argument("--rounds", type=int, help="rollout -> label -> fine-tune rounds (default 3)")
    p.add_argument("--rollout-episodes", type=int, help="closed-loop episodes per round (default 20)")
    p.add_argument("--rollout-seed", type=int, help="scene seed of round 0's first rollout (default 200000)")
    p.add_argument("--steps", type=int, help="fine-tuning steps per round (default 300)")
    p.add_argument("--teacher-nfe", type=int, help="the teacher's ODE steps per label (default 10)")
    p.add_argument("--seed", type=int)
    p.add_argument("--threads", type=int, help="torch threads (default 1)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any config key, e.g. --set lr=3e-4 or --set rollout.max_episode_s=20 (value parsed as YAML)")
    p.add_argument("--spec", help="cell spec of the rollouts (default: the teacher's own when it is a simulated "
                   "cell's, else cell_sim)")
    p.add_argument("--sim-config", help="SimCellConfig YAML (default: the built-in cell)")
    p.add_argument("--task", help=f"task of the ladder: {', '.join(TASKS)} (default: the sim config's)")
    p.add_argument("--bridge-config", help="BridgeConfig YAML (default: the shipped one)")
    p.add_argument("--resume", action="store_true",
                   help="go on after the last finished round in --out (starts at round 0 when none finished)")
    p.add_argument("--quiet", action="store_true", help="no per-round lines")
    return p.parse_args(argv)


def overrides_from(args: argparse.Namespace) -> dict:
    over: dict = {}
    simple = {"teacher": args.teacher, "rounds": args.rounds, "rollout_episodes": args.rollout_episodes,
              "rollout_seed": args.rollout_seed, "steps": args.steps, "teacher_nfe": args.teacher_nfe,
              "seed": args.seed, "threads": args.threads}
    for key, value in simple.items():
        if value is not None:
            set_dotted(over, key, value)
    return set_items(over, args.set)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        config = load_on_policy_config(args.config, overrides_from(args))
        spec = load_cell_spec(args.spec) if args.spec else None
        sim_config = with_task(load_sim_config(args.sim_config) if args.sim_config else SimCellConfig(), args.task)
        bridge_config = load_bridge_config(args.bridge_config)
    except ConfigError as exc:
        print(f"distill_on_policy.py: config error: {exc}", file=sys.stderr)
        return 2
    echo = (lambda _line: None) if args.quiet else (lambda line: print(line, flush=True))
    try:
        result = distill_on_policy(config, args.out, spec, sim_config, bridge_config, resume=args.resume, echo=echo)
    except (CheckpointError, HeldOutError) as exc:
        print(f"distill_on_policy.py: {exc}", file=sys.stderr)
        return 2
    except ExistingRunError as exc:
        print(f"distill_on_policy.py: {exc}", file=sys.stderr)
        return 3
    print(json.dumps({"checkpoint": str(result.checkpoint), "rounds": len(result.rounds),
                      "rollout_successes": [f"{r['rollout_successes']}/{r['rollout_episodes']}" for r in result.rounds],
                      "observations": result.rounds[-1]["observations"] if result.rounds else 0,
                      "wall_s": round(result.wall_s, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

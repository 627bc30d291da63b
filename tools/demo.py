#!/usr/bin/env python3
"""The main job on the simulated cell: demos -> bags -> dataset -> Temporal Policy -> closed-loop evaluation -> report.

    python tools/demo.py                       # the full main job into runs/demo/ (cameras-only; 35 min alone, 2 cores)
    python tools/demo.py --config docs/results/main_job_privileged.yaml   # the privileged job (~18 min)
    python tools/demo.py --baselines           # also CFM and DDPM on the same data
    python tools/demo.py --task lift           # another rung of the task ladder (default: place)
    python tools/demo.py --quick --out runs/quick     # CI variant (about 1 min): checks the pipeline, not success
    python tools/demo.py --config my.yaml      # MainJobConfig YAML: only what differs from the full job
    python tools/demo.py --plan                # print the stages that would run, run nothing

Stages (each a tool invocation, side by side on the job's cores): scripted-teleoperator demos written as ROS 2
bags with both cameras as JPEG (tools/sim_demos.py), conversion to the training dataset (tools/convert_bags.py;
by default the cameras-only observation `cell_sim_jpeg_held`, what the real cell has: front + wrist camera, joint
history, hand; `spec: cell_sim_privileged` reads the simulator's true scene state instead, and the report says
"privileged"), training of Temporal Policy with the CPU preset on both cores (tools/train.py), closed-loop
evaluation at 10 NFE on held-out scenes (tools/evaluate.py; other NFE and the one-step student are `runs:` and
`student:` in a YAML) and the demos replayed as the ceiling, then <out>/report/report.md with success vs NFE, the
phase reached, transport cost and straightness, latency, the loss curve, a contact sheet and videos of a success
and a failure.

Interrupted? Run the same command again: finished stages are skipped, an interrupted training resumes from its
newest checkpoint, half-written artifacts are never read. Exit status: 0 done, 1 a stage failed, 2 bad config.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
import time
from pathlib import Path

from tp_policy_node.pipeline.config import MainJobConfig, quick_config, with_baselines
from tp_policy_node.pipeline.main_job import MainJob
from tp_policy_node.pipeline.report import observation_kind, write_report
from tp_policy_node.pipeline.stages import PipelineError
from tp_policy_node.train.config import deep_merge
from tp_wam_bridge.config_io import ConfigError, from_dict, read_mapping, to_dict
from tp_wam_bridge.sim.config import TASKS, with_task


def load_config(args: argparse.Namespace) -> MainJobConfig:
    base = quick_config() if args.quick else MainJobConfig()
    if not args.config:
        return base
    user = read_mapping(args.config)
    merged = deep_merge(to_dict(base), user)
    if "student" in user and user["student"] is None and "runs" not in user:
        # `student: null` turns the student off and its evaluation with it (runs named in the YAML stay as written).
        merged["runs"] = [r for r in merged["runs"] if not r.get("student")]
    return from_dict(MainJobConfig, merged, source=args.config)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="the CI variant: tiny, checks the pipeline end to end")
    p.add_argument("--out", help="output folder (default runs/demo, or runs/demo_quick with --quick)")
    p.add_argument("--config", help="MainJobConfig YAML on top of the full (or --quick) job")
    p.add_argument("--plan", action="store_true", help="print the stages that would run and exit")
    p.add_argument("--task", help=f"task of the ladder: {', '.join(TASKS)} (default: the config's sim.task, "
                   f"{MainJobConfig().sim.task}); changing it redoes the stages that depend on it")
    p.add_argument("--baselines", action="store_true",
                   help="also train and evaluate the CFM and DDPM baselines (about 10 more minutes on 2 cores)")
    args = p.parse_args(argv)
    given = argv if argv is not None else sys.argv[1:]
    command = " ".join(shlex.quote(a) for a in ["python", "tools/demo.py", *given])
    try:
        config = load_config(args)
        if args.task is not None:
            config = dataclasses.replace(config, sim=with_task(config.sim, args.task))
        if args.baselines:
            config = with_baselines(config)
    except ConfigError as exc:
        print(f"demo.py: config error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out or ("runs/demo_quick" if args.quick else "runs/demo"))
    job = MainJob(config, out)
    t0 = time.perf_counter()
    try:
        if args.plan:
            jobs = job.plan()
            print(f"finished: {', '.join(job.skipped) or 'nothing'}")
            print("to run:   " + (", ".join(j.name for j in jobs) or "nothing"))
            return 0
        print(f"main job `{config.name}` on task {config.sim.task}, spec {config.spec} (observation "
              f"{observation_kind(config.spec)}) into {out} ({config.cores} cores)", flush=True)
        job.run(report=False)
        report = write_report(job, command)
    except PipelineError as exc:
        print(f"demo.py: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("demo.py: interrupted; run the same command again to continue", file=sys.stderr)
        return 130
    print(f"done in {time.perf_counter() - t0:.0f} s; report: {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

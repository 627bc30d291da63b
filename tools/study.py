#!/usr/bin/env python3
"""The paper's experiments on the simulated cell (long; not in CI), written into docs/results.md.

    python tools/study.py --out runs/study                        # the paper's protocol (days on 2 CPU cores)
    python tools/study.py --out runs/study_small --config small.yaml   # a reduced run: say so where you report it
    python tools/study.py --out runs/study --plan                 # list the stages, run nothing
    python tools/study.py --out runs/study --results-only         # rebuild the results section from what finished

Experiments (tp_policy_node/pipeline/study.py): Max / Average success over the last checkpoints for DP (DDPM),
CFM and TP on ph and mh demos, 3 training seeds, 50 held-out episodes per checkpoint (paper Table 1) with
transport cost and straightness (paper Table 2); success vs NFE 1..100; success vs the inference noise scale;
success vs the number of demos; the training epsilon ablation; velocity-projected source and Heun (beyond the
paper). Everything is configurable (StudyConfig YAML: episodes, seeds, checkpoints, steps, which experiments);
a configuration smaller than the paper's protocol is labelled as reduced in its results. Stages resume like the
main job's. The results go to --results (default docs/results.md) between markers of this study's name, with
plots in docs/results/.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

from tp_policy_node.pipeline.stages import PipelineError
from tp_policy_node.pipeline.study import Study, StudyConfig
from tp_policy_node.pipeline.study_report import results_markdown, table1_record
from tp_policy_node.train.config import deep_merge
from tp_wam_bridge.config_io import ConfigError, atomic_write_text, from_dict, read_mapping, to_dict


def update_results(path: Path, name: str, body: str) -> None:
    """Replace (or append) this study's section of the results file, between its markers."""
    begin, end = f"<!-- study:{name}:begin -->", f"<!-- study:{name}:end -->"
    text = path.read_text() if path.is_file() else "# Results\n"
    section = f"{begin}\n{body}\n{end}"
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        text = head + section + rest.split(end, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    atomic_write_text(path, text)


def load_config(path: str | None) -> StudyConfig:
    """The StudyConfig of a YAML naming only what differs from the default (None: the default)."""
    user = read_mapping(path) if path else {}
    return from_dict(StudyConfig, deep_merge(to_dict(StudyConfig()), user), source=path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output folder (stages resume from it)")
    p.add_argument("--config", help="StudyConfig YAML: only what differs from the paper's protocol")
    p.add_argument("--results", default="docs/results.md", help="results file to update (default docs/results.md)")
    p.add_argument("--plan", action="store_true", help="print the stages that would run and exit")
    p.add_argument("--results-only", action="store_true", help="only rebuild the results from finished stages")
    args = p.parse_args(argv)
    given = argv if argv is not None else sys.argv[1:]
    command = " ".join(shlex.quote(a) for a in ["python", "tools/study.py", *given])
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"study.py: config error: {exc}", file=sys.stderr)
        return 2
    study = Study(config, args.out)
    try:
        if args.plan:
            jobs = study.graph.plan()
            print(f"{len(study.graph.stages)} stages; finished: {len(study.graph.skipped)}; to run: {len(jobs)}")
            for j in jobs:
                print(f"  {j.name}")
            if config.reduced():
                print("reduced protocol: " + "; ".join(config.reduced()))
            return 0
        if not args.results_only:
            study.run()
    except PipelineError as exc:
        print(f"study.py: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("study.py: interrupted; run the same command again to continue", file=sys.stderr)
        return 130
    results = Path(args.results)
    plots = results.parent / "results" / config.name
    body = results_markdown(study, command, plots, f"results/{config.name}")
    update_results(results, config.name, body)
    if "table1" in config.experiments:  # what a main job's report shows as "the other rungs"
        record = table1_record(study, command, time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
        plots.mkdir(parents=True, exist_ok=True)
        atomic_write_text(plots / "table1.json", json.dumps(record, indent=1) + "\n")
    print(f"results: {results} (section {config.name}); plots in {plots}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

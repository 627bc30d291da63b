"""The cell spec a launch of the simulated cell runs a checkpoint on, when the launch is not given one.

    ros2 launch tp_wam_bridge sim_cell.launch.py ckpt:=runs/demo/train/temporal     # no spec:= needed
    ros2 run tp_policy_node checkpoint_spec runs/demo/train/temporal                # what that launch uses

The simulator, the bridge, the recorder and the policy node of one launch must agree on the spec: the cameras'
topics and transport the simulator renders, the hand command the policy reads (applied pulse or held press). The
checkpoint carries the spec it was trained on; `checkpoint_sim_spec` (the lockstep evaluation's rule, shared) says
which one the simulated cell runs it on. The answer is a built-in name when the spec is one of them, else a YAML
of it written under `out_dir` (named by its content, so two launches of one checkpoint share the file).
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import tempfile
from pathlib import Path

from tp_policy_node.checkpoint import CheckpointError, read_policy_meta, resolve_checkpoint_dir
from tp_policy_node.evaluation.runner import checkpoint_sim_spec
from tp_wam_bridge.cell_spec import BUILTIN_SPECS, CellSpec, load_cell_spec
from tp_wam_bridge.config_io import ConfigError, atomic_write_text


def spec_argument(spec: CellSpec, out_dir: str | Path) -> str:
    """What a launch's `spec:=` takes for `spec`: the built-in spec equal to it, else a YAML of it in `out_dir`."""
    for name in BUILTIN_SPECS:
        if load_cell_spec(name) == spec:
            return name
    text = spec.to_yaml()
    path = Path(out_dir) / f"cell_spec_{hashlib.sha256(text.encode()).hexdigest()[:12]}.yaml"
    if not path.is_file() or path.read_text() != text:
        atomic_write_text(path, text)
    return str(path)


def checkpoint_spec_argument(ckpt: str | Path, out_dir: str | Path) -> str:
    """`spec_argument` of the spec the simulated cell runs checkpoint `ckpt` (a run, its checkpoints or one) on."""
    own = checkpoint_sim_spec(read_policy_meta(resolve_checkpoint_dir(ckpt)))
    return own if isinstance(own, str) else spec_argument(own, out_dir)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("ckpt", help="checkpoint: a training run, its checkpoints folder or one checkpoint")
    p.add_argument("--out-dir", default=str(Path(tempfile.gettempdir()) / "tp_cell_specs"),
                   help="where a spec that is not built in is written (default: %(default)s)")
    args = p.parse_args(argv)
    try:
        print(checkpoint_spec_argument(args.ckpt, args.out_dir))
    except (CheckpointError, ConfigError, OSError) as exc:
        print(f"checkpoint_spec: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Offline evaluation of a checkpoint on a dataset: prints one JSON object.

    python tools/offline_eval.py --ckpt runs/train/tp --data runs/data/sim.hdf5            # held-out demos
    python tools/offline_eval.py --ckpt ... --data ... --split all --nfe 1 --stride 2
    python tools/offline_eval.py --data runs/data/sim.hdf5                  # no checkpoint: static coupling only
    python tools/offline_eval.py --ckpt ... --data ... --stride 20 --release 12   # does it commit to letting go?
    python tools/offline_eval.py --ckpt ... --data ... --swap front_image       # does it read the front camera?

Metrics (method.md): static coupling cost E||x1 - x0||^2 against 2HD on the checkpoint's normalization;
action error of the policy's chunks against the recorded targets (executed rows and whole chunk, per state
column); transport cost and straightness of the integration trajectories in normalized joint space and, for
WAM checkpoints, of the end-effector through the follower's forward kinematics (tp_wam_bridge.model.wam).
`--swap KEY` (repeatable) gives every evaluated demo the KEY observations of the next demo instead of its own
(another scene, the same tick index, clipped at its end): a camera image key or a low-dim key such as the scene
state. If the action error does not grow, the policy predicts the held-out demos without reading that input (in a
demo the arm's own history already tells where the operator saw the mug). The dataset must fit the checkpoint
(state columns, cameras, sizes, low-dim keys, windows): a mismatch is an error naming it.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from tp_policy_node.checkpoint import CheckpointError
from tp_policy_node.data.dataset_file import DatasetError, DatasetFile
from tp_policy_node.data.layout import DataLayout
from tp_policy_node.data.normalizer import Normalizer
from tp_policy_node.data.sequence_dataset import WindowDataset
from tp_policy_node.metrics.coupling import static_coupling_cost
from tp_policy_node.metrics.offline import evaluate_offline
from tp_policy_node.metrics.release import release_commitment
from tp_policy_node.policy.policy import Policy


def end_effector_fk(policy: Policy):
    """(fk, joint columns, note): the WAM follower's forward kinematics when the checkpoint is a WAM cell's."""
    spec = policy.spec
    if spec is None:
        return None, None, "no cell spec in the checkpoint (Robomimic data): end-effector metrics skipped"
    names = list(policy.layout.state_names)
    joints = list(spec.follower.joints)
    if not all(j in names for j in joints):
        return None, None, "the state does not hold all follower joint positions: end-effector metrics skipped"
    try:
        from tp_wam_bridge.model.wam import follower_model
    except ImportError as exc:
        return None, None, f"WAM model unavailable ({exc}): end-effector metrics skipped"
    model = follower_model(joint_names=joints)
    return model.fk, [names.index(j) for j in joints], "WAM follower tool frame (tp_wam_bridge.model.wam)"


def swap_observations(demos: list, keys: list[str], swappable: list[str]) -> None:
    """Demo i gets demo (i + 1)'s arrays of each key, indexed by tick and clipped at that demo's end (in place)."""
    for key in keys:
        if key not in swappable:
            raise ValueError(f"--swap {key!r}: not an observation the policy reads besides its state "
                             f"(it reads {swappable})")
    if keys and len(demos) < 2:
        raise ValueError("--swap needs at least two evaluated demos")
    originals = {key: [d.obs[key] for d in demos] for key in keys}
    for i, demo in enumerate(demos):
        for key in keys:
            other = originals[key][(i + 1) % len(demos)]
            demo.obs[key] = other[np.minimum(np.arange(len(demo)), len(other) - 1)]


def coupling_only(path: str) -> int:
    """Static coupling cost of a dataset (our format) on a normalizer fitted to all of its demos."""
    try:
        with DatasetFile(path) as ds:
            if ds.spec is None:
                raise DatasetError(f"{path}: a Robomimic file: give --ckpt (its layout names the state keys)")
            layout = DataLayout.from_spec(ds.spec)
            demos = [ds.load_demo(n, list(layout.state_keys)) for n in ds.demo_names]
    except (DatasetError, ValueError) as exc:
        print(f"offline_eval.py: {exc}", file=sys.stderr)
        return 2
    layout = DataLayout(layout.state_keys, layout.state_names, (), (), (), layout.windows, layout.rate_hz)
    states = np.concatenate([d.state(layout.state_keys) for d in demos])
    state_norm = Normalizer.fit(states, names=layout.state_names)
    windows = WindowDataset(demos, layout, state_norm, Normalizer.fit(np.zeros((1, 0))))
    print(json.dumps({"dataset": str(path), "demos": len(demos), "normalizer": state_norm.to_dict(),
                      "static_coupling": static_coupling_cost(*windows.pairs())}, indent=2))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", help="checkpoint directory or run directory (latest checkpoint); without it only the "
                   "dataset's static coupling cost is computed (normalizer fitted on all its demos)")
    p.add_argument("--data", required=True, help="dataset HDF5 file")
    p.add_argument("--split", default="valid", help="valid (the checkpoint's held-out demos) | train | all | "
                   "comma-separated demo names")
    p.add_argument("--stride", type=int, default=5, help="evaluate every n-th sample tick")
    p.add_argument("--max-ticks", type=int, help="stop after this many ticks")
    p.add_argument("--nfe", type=int, help="network evaluations per chunk (default: the checkpoint's inference "
                   "config, else the method's: 10 for temporal / cfm, 100 for ddpm)")
    p.add_argument("--sampler", help="temporal: ode | sde | heun; cfm: ode | heun; ddpm: ddpm | ddim (default: the "
                   "checkpoint's)")
    p.add_argument("--noise-scale", type=float, help="temporal sde only: g = noise_scale * gamma (default: the "
                   "checkpoint's, else 1)")
    p.add_argument("--seed", type=int, default=0,
                   help="sampling noise seed; the n-th evaluated tick uses seed + n (default 0)")
    p.add_argument("--device", default="cpu", help="torch device: cpu | cuda | cuda:N (default cpu)")
    p.add_argument("--backend", default="eager", choices=["auto", "eager", "onnx", "int8"],
                   help="inference backend (default eager: the fp32 reference; int8 = the checkpoint's gated export)")
    p.add_argument("--no-fk", action="store_true", help="skip end-effector metrics")
    p.add_argument("--release", type=int, metavar="TICKS", default=0,
                   help="also the release commitment: at the TICKS ticks before each demo's first opening of the "
                   "hand, the share of chunks that command opening (metrics/release.py)")
    p.add_argument("--swap", action="append", default=[], metavar="KEY",
                   help="replace this observation key of every evaluated demo by the next demo's (another scene; "
                   "repeatable): does the policy read it?")
    args = p.parse_args(argv)
    if not args.ckpt:
        return coupling_only(args.data)
    try:
        policy = Policy.from_checkpoint(args.ckpt, device=args.device, backend=args.backend)
        with DatasetFile(args.data) as ds:
            if ds.spec is not None:
                problems = policy.layout.mismatch(DataLayout.from_spec(ds.spec))
                if problems:
                    raise CheckpointError(
                        f"{args.data} does not fit checkpoint {args.ckpt} (checkpoint != data): " + "; ".join(problems)
                    )
            dataset_info = policy.meta.get("dataset", {})
            if args.split == "valid":
                names = [n for n in dataset_info.get("valid_demos", []) if n in ds.demo_names]
            elif args.split == "train":
                names = [n for n in dataset_info.get("train_demos", []) if n in ds.demo_names]
            elif args.split == "all":
                names = list(ds.demo_names)
            else:
                names = [n.strip() for n in args.split.split(",") if n.strip()]
            if not names:
                raise DatasetError(f"{args.data}: split {args.split!r} selects no demos of this file")
            layout = policy.layout
            observed = list(layout.low_dim_keys) + [c.obs_key for c in layout.cameras]
            demos = [ds.load_demo(n, list(layout.state_keys) + observed) for n in names]
            swap_observations(demos, args.swap, observed)
    except (CheckpointError, DatasetError, ValueError) as exc:
        print(f"offline_eval.py: {exc}", file=sys.stderr)
        return 2
    windows = WindowDataset(demos, policy.layout, policy.state_norm, policy.low_dim_norm)
    fk, columns, fk_note = (None, None, "disabled by --no-fk") if args.no_fk else end_effector_fk(policy)
    offline = evaluate_offline(
        policy, demos, stride=args.stride, nfe=args.nfe, sampler=args.sampler, noise_scale=args.noise_scale,
        seed=args.seed, fk=fk, joint_columns=columns, max_ticks=args.max_ticks,
    )
    result = {
        "checkpoint": str(args.ckpt),
        "checkpoint_step": policy.meta.get("step"),
        "dataset": str(args.data),
        "method": policy.model.method.to_dict(),
        "split": args.split,
        "swapped": list(args.swap),
        "static_coupling": static_coupling_cost(*windows.pairs()),
        "offline": offline,
        "end_effector": fk_note,
    }
    if args.release:
        result["release"] = release_commitment(policy, demos, before_ticks=args.release, nfe=args.nfe)
    print(json.dumps(result, indent=2, default=lambda o: float(o) if isinstance(o, np.floating) else str(o)))
    return 0


if __name__ == "__main__":
    sys.exit(main())

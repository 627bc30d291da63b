#!/usr/bin/env python3
"""Does a camera checkpoint's encoder see the scene? A probe from its keypoints to the true scene state.

    python tools/probe_keypoints.py --ckpt runs/train/temporal --data runs/data/demos.hdf5 \
        --truth runs/privileged/demos.hdf5 [--folds 5] [--json probe.json]

--data is the camera dataset (it must fit the checkpoint); --truth is the same bags converted with a spec that
reads the scene state (e.g. docs/results/cameras/cell_sim_privileged_held.yaml): same demo names, same ticks.
For each feature set (the proprioception alone, then with each camera's keypoints and with all of them) an MLP
probe is fitted on the other folds' demos (metrics/keypoint_probe.py) and scored on the held-out ones; the table
gives the median held-out error of each scene value at three moments of every demo: its first frame (the arm
has not moved: only the cameras can know), the frame where the operator presses close (the grasp), and over all
frames before it. Positions in cm, directions in rad, beside the task's tolerances. Prints a table; --json
writes every number (written to a temporary file, then moved into place).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from tp_policy_node.checkpoint import CheckpointError
from tp_policy_node.data.dataset_file import DatasetError, DatasetFile
from tp_policy_node.data.layout import DataLayout
from tp_policy_node.metrics.keypoint_probe import (
    ProbeConfig,
    angle_error_rad,
    demo_folds,
    frame_keypoints,
    held_out_predictions,
    mean_predictions,
)
from tp_policy_node.policy.policy import Policy
from tp_wam_bridge.config_io import atomic_write_text
from tp_wam_bridge.sim.config import MugGeometry, TaskTolerances

SCENE_KEY = "scene_state"
TOOL_KEY = "follower_tool_pose"
HELD_KEY = "hand_command_held"
# (label, unit, kind, scene columns): "xy" = a planar point [m], reported in cm; "dir" = a planar direction.
TARGETS = (
    ("mug (bottom centre)", "cm", "xy", ("mug_x", "mug_y")),
    ("handle bar", "cm", "xy", ("handle_bar_x", "handle_bar_y")),
    ("handle direction", "rad", "dir", ("mug_handle_x", "mug_handle_y")),
    ("coaster", "cm", "xy", ("coaster_x", "coaster_y")),
    ("peg root", "cm", "xy", ("peg_x", "peg_y")),
    ("peg direction", "rad", "dir", ("peg_dir_x", "peg_dir_y")),
    ("handle bar from tool", "cm", "xy", ("bar_from_tool_x", "bar_from_tool_y")),
)
MOMENTS = ("first frame", "grasp press", "before the grasp")
MOMENT_TITLES = {"first frame": "at each demo's first frame", "grasp press": "at the close press (the grasp)",
                 "before the grasp": "over the frames before the grasp"}


class ProbeError(ValueError):
    pass


def load_truth(truth: DatasetFile, name: str, timestamps: np.ndarray, where: str) -> dict[str, np.ndarray]:
    """The scene columns of demo `name` of the truth dataset, by name, after checking its ticks match."""
    if truth.spec is None or truth.spec.scene is None:
        raise ProbeError(f"{truth.path}: no scene state in its cell spec (convert the bags with a spec that reads "
                         f"{SCENE_KEY}, e.g. docs/results/cameras/cell_sim_privileged_held.yaml)")
    if name not in truth.demo_names:
        raise ProbeError(f"{truth.path}: no demo {name!r} (the camera dataset {where} has it): convert the same bags")
    demo = truth.load_demo(name, [SCENE_KEY])
    if demo.timestamps_s is None or len(demo.timestamps_s) != len(timestamps) or \
            not np.allclose(demo.timestamps_s, timestamps, atol=1e-6):
        raise ProbeError(f"{truth.path}: demo {name!r} has other ticks than in {where} "
                         f"({0 if demo.timestamps_s is None else len(demo.timestamps_s)} vs {len(timestamps)}): "
                         f"convert the same bags with the same windows and resampling")
    columns = list(truth.spec.scene.joints)
    values = demo.obs[SCENE_KEY]
    return {c: values[:, i].astype(np.float64) for i, c in enumerate(columns[: values.shape[1]])}


def derived_columns(scene: dict[str, np.ndarray], tool_pos: np.ndarray) -> dict[str, np.ndarray]:
    """The handle bar's centre line (the mug's axis + handle_reach along the handle direction) in the world and
    from the tool: where the grasp check measures the hand."""
    reach = MugGeometry().handle_reach_m
    out = dict(scene)
    if all(k in scene for k in ("mug_x", "mug_y", "mug_handle_x", "mug_handle_y")):
        out["handle_bar_x"] = scene["mug_x"] + reach * scene["mug_handle_x"]
        out["handle_bar_y"] = scene["mug_y"] + reach * scene["mug_handle_y"]
        out["bar_from_tool_x"] = out["handle_bar_x"] - tool_pos[:, 0]
        out["bar_from_tool_y"] = out["handle_bar_y"] - tool_pos[:, 1]
    return out


def grasp_index(held: np.ndarray) -> int:
    """The first tick whose held hand command differs from the demo's first (the close press); the last tick if
    the demo never presses."""
    changed = np.flatnonzero(np.any(np.abs(held - held[0]) > 1e-6, axis=1))
    return int(changed[0]) if len(changed) else len(held) - 1


def collect(policy: Policy, data: DatasetFile, truth: DatasetFile, max_demos: int | None):
    """Per tick: proprioception, keypoints per camera, scene values; demo ids and moment masks."""
    layout = policy.layout
    cameras = {c.name: c.obs_key for c in layout.cameras}
    proprio_keys = list(layout.state_keys) + list(layout.low_dim_keys)
    if TOOL_KEY not in proprio_keys:
        raise ProbeError(f"{data.path}: the probe reports positions from the tool; the checkpoint reads no {TOOL_KEY}")
    rows: dict[str, list] = {"proprio": [], "scene": [], "demo": [], "first": [], "grasp": [], "before": []}
    keypoints: dict[str, list] = {cam: [] for cam in cameras}
    names = data.demo_names[:max_demos] if max_demos else data.demo_names
    for i, name in enumerate(names):
        demo = data.load_demo(name, proprio_keys + list(cameras.values()))
        if demo.timestamps_s is None:
            raise ProbeError(f"{data.path}: demo {name!r} has no timestamps to align with {truth.path}")
        n = len(demo)
        tool_pos = demo.obs[TOOL_KEY][:, :3].astype(np.float64)
        scene = derived_columns(load_truth(truth, name, demo.timestamps_s, str(data.path)), tool_pos)
        rows["scene"].append(scene)
        rows["proprio"].append(np.concatenate([demo.obs[k].reshape(n, -1) for k in proprio_keys], 1))
        for cam, key in cameras.items():
            keypoints[cam].append(frame_keypoints(policy.model.encoder, cam, demo.obs[key]))
        g = grasp_index(demo.obs[HELD_KEY]) if HELD_KEY in demo.obs else n - 1
        ticks = np.arange(n)
        rows["demo"].append(np.full(n, i))
        rows["first"].append(ticks == 0)
        rows["grasp"].append(ticks == g)
        rows["before"].append(ticks < g)
    scene_columns = rows["scene"][0].keys()
    scene = {c: np.concatenate([s[c] for s in rows["scene"]]) for c in scene_columns}
    cat = {k: np.concatenate(rows[k]) for k in ("proprio", "demo", "first", "grasp", "before")}
    return cat, {cam: np.concatenate(v) for cam, v in keypoints.items()}, scene, names


def probe_table(cat, keypoints, scene, folds: int, config: ProbeConfig) -> dict:
    targets = [(label, unit, kind, cols) for label, unit, kind, cols in TARGETS
               if all(c in scene for c in cols) and max(np.std(scene[c]) for c in cols) > 1e-6]
    if not targets:
        raise ProbeError("the scene state has no varying value the probe reports")
    columns = [c for *_, cols in targets for c in cols]
    y = np.stack([scene[c] for c in columns], 1)
    split = demo_folds(cat["demo"], folds, config.seed)
    # (proprioception?, cameras): the cameras alone say what they see; beside the proprioception, what they add to
    # it (in demos the arm's own motion toward the mug already tells where the operator saw it).
    cams = list(keypoints)
    sets = {"none (the other folds' mean)": (False, []), "proprioception": (True, [])}
    for with_proprio in (False, True):
        for group in [[c] for c in cams] + ([cams] if len(cams) > 1 else []):
            sets[("proprioception + " if with_proprio else "") + " + ".join(group)] = (with_proprio, group)
    moments = dict(zip(MOMENTS, ("first", "grasp", "before")))
    result = {"targets": [{"label": t[0], "unit": t[1]} for t in targets], "sets": {}}
    for set_name, (with_proprio, group) in sets.items():
        if not with_proprio and not group:  # the mean of the same moment's rows: a first frame's is a start pose
            preds = {m: mean_predictions(y, cat["demo"], split, within=cat[key]) for m, key in moments.items()}
        else:
            x = np.concatenate(([cat["proprio"]] if with_proprio else []) + [keypoints[c] for c in group], 1)
            pred = held_out_predictions(x, y, cat["demo"], split, config)
            preds = dict.fromkeys(moments, pred)
        errors = {}
        for label, _unit, kind, cols in targets:
            j = [columns.index(c) for c in cols]
            errors[label] = {}
            for m, key in moments.items():
                mask = cat[key]
                p, t = preds[m][mask][:, j], y[mask][:, j]
                err = angle_error_rad(p, t) if kind == "dir" else 100.0 * np.linalg.norm(p - t, axis=1)
                errors[label][m] = float(np.median(err)) if mask.any() else None
        result["sets"][set_name] = errors
    return result


def print_table(result: dict, tolerances: TaskTolerances) -> None:
    labels = [t["label"] for t in result["targets"]]
    units = {t["label"]: t["unit"] for t in result["targets"]}
    print(f"tolerances: grasp point to the handle bar {100 * tolerances.grasp_radial_m:.1f} cm, closing direction "
          f"{tolerances.grasp_yaw_rad:.2f} rad; hole to the peg's axis {100 * tolerances.hang_lateral_m:.1f} cm")
    for moment in MOMENTS:
        print(f"\nmedian held-out error {MOMENT_TITLES[moment]}")
        print("| features | " + " | ".join(f"{lab} [{units[lab]}]" for lab in labels) + " |")
        print("|---|" + "---:|" * len(labels))
        for set_name, errors in result["sets"].items():
            cells = [("-" if errors[lab][moment] is None else f"{errors[lab][moment]:.2f}") for lab in labels]
            print(f"| {set_name} | " + " | ".join(cells) + " |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", required=True, help="camera checkpoint directory or run directory (latest checkpoint)")
    p.add_argument("--data", required=True, help="the camera dataset (HDF5) the checkpoint fits")
    p.add_argument("--truth", required=True, help="the same bags converted with the scene state (HDF5)")
    p.add_argument("--folds", type=int, default=5, help="folds by demo (default 5)")
    p.add_argument("--steps", type=int, default=2000, help="probe optimizer steps per fit (default 2000)")
    p.add_argument("--hidden", default="256,256", help="probe hidden widths, comma-separated; '' = linear")
    p.add_argument("--max-demos", type=int, help="the first N demos only")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, help="torch threads")
    p.add_argument("--json", type=Path, help="write every number here")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    hidden = tuple(int(h) for h in args.hidden.split(",") if h.strip())
    config = ProbeConfig(hidden=hidden, steps=args.steps, seed=args.seed)
    try:
        policy = Policy.from_checkpoint(args.ckpt, backend="eager")
        if not policy.layout.cameras:
            raise ProbeError(f"{args.ckpt}: the checkpoint reads no camera: nothing to probe")
        with DatasetFile(args.data) as data, DatasetFile(args.truth) as truth:
            if data.spec is not None:
                problems = policy.layout.mismatch(DataLayout.from_spec(data.spec))
                if problems:
                    raise CheckpointError(f"{args.data} does not fit checkpoint {args.ckpt} (checkpoint != data): "
                                          + "; ".join(problems))
            cat, keypoints, scene, names = collect(policy, data, truth, args.max_demos)
        result = probe_table(cat, keypoints, scene, args.folds, config)
    except (CheckpointError, DatasetError, ProbeError, ValueError) as exc:
        print(f"probe_keypoints.py: {exc}", file=sys.stderr)
        return 2
    result.update({"checkpoint": str(args.ckpt), "data": str(args.data), "truth": str(args.truth),
                   "demos": len(names), "ticks": int(len(cat["demo"])), "folds": args.folds,
                   "probe": {"hidden": list(hidden), "steps": args.steps, "seed": args.seed}})
    print(f"{len(names)} demos, {len(cat['demo'])} ticks, {args.folds} folds by demo; probe MLP {list(hidden)}, "
          f"{args.steps} steps")
    print_table(result, TaskTolerances())
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

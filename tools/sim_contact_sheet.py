#!/usr/bin/env python3
"""A contact sheet of scripted demos of one task: both cameras at evenly spaced times of each episode.

    python tools/sim_contact_sheet.py --task place --seeds 0 1 2 --styles ph mh mh --out docs/sheet_place.png

Each row is one teleoperated episode (exactly what tools/sim_demos.py records, without a bag); each column a time
of it, the front camera above the wrist camera, labelled with the time and the task phase reached so far. For
checking by eye that the scene, the operator and the cameras show the task (the coaster in the front camera, the
mug in the hand, the mug on its goal at the end).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import DEFAULT_TASK, TASKS, SimCellConfig, load_sim_config, with_task
from tp_wam_bridge.sim.demo_writer import default_controller_factory
from tp_wam_bridge.sim.lockstep import LockstepRunner, RunnerConfig, RunObserver
from tp_wam_bridge.sim.teleoperator import ScriptedTeleoperator, TeleoperatorConfig


class _Snapshots(RunObserver):
    """Keeps what the cameras would show every `every_s` (and the phase reached by then)."""

    wants_snapshots = True

    def __init__(self, cell: SimCell, every_s: float):
        self.cell, self.every_s = cell, every_s
        self.frames: list[tuple[float, str, object]] = []
        self._next_s = -np.inf

    def on_frame(self, cameras, t_s, snapshot) -> None:
        if t_s + 1e-9 >= self._next_s:
            self.frames.append((t_s, self.cell.task_status().phase, snapshot))
            self._next_s = t_s + self.every_s


def episode_frames(seed: int, style: str, spec, sim_config: SimCellConfig, columns: int, scale: float):
    cell = SimCell(sim_config, spec, seed=seed)
    operator = ScriptedTeleoperator(TeleoperatorConfig(style=style), sim_config, cell.follower_model,
                                    cell.leader_model, cell.layout, seed, cell.follower.q)
    if operator.failure:
        raise RuntimeError(f"seed {seed}: {operator.failure}")
    keeper = _Snapshots(cell, 0.25)
    result = LockstepRunner(cell, default_controller_factory(spec, cell), operator, [keeper],
                            RunnerConfig(render_images=False)).run()
    final = (cell.t_s, result.status.phase, cell.snapshot())
    picks = [keeper.frames[int(round(i))] for i in np.linspace(0, len(keeper.frames) - 1, columns - 1)] + [final]
    tiles = []
    for t_s, phase, snap in picks:
        cams = []
        for name in ("front", "wrist"):
            rgb = cell.render(name, snap)
            rgb = cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            cams.append(rgb)
        tile = np.vstack(cams).copy()
        cv2.putText(tile, f"{t_s - sim_config.start_time_s:.1f}s {phase}", (3, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(tile)
    row = np.hstack(tiles)
    head = np.full((14, row.shape[1], 3), 255, np.uint8)
    verdict = "success" if result.status.success else "FAILED"
    cv2.putText(head, f"{sim_config.task} seed {seed} {style} ({operator.strategy.name}): {verdict}", (3, 11),
                cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([head, row]), result.status.success


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", help=f"task of the ladder: {', '.join(TASKS)} (default: the sim config's task, "
                        f"{DEFAULT_TASK} for the built-in cell)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="scene seeds, one row each")
    parser.add_argument("--styles", nargs="+", choices=("ph", "mh"), default=["ph", "mh", "mh"],
                        help="operator style of each row (one value: all rows)")
    parser.add_argument("--columns", type=int, default=6, help="times per episode (the last is the end)")
    parser.add_argument("--scale", type=float, default=0.5, help="image scale of each camera frame")
    parser.add_argument("--spec", default="cell_sim", help="cell spec YAML or built-in name (default cell_sim)")
    parser.add_argument("--sim-config", help="SimCellConfig YAML (default: the built-in cell)")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    args = parser.parse_args(argv)
    styles = args.styles * len(args.seeds) if len(args.styles) == 1 else args.styles
    if len(styles) != len(args.seeds):
        parser.error("--styles takes one value or one per seed")
    if args.columns < 2:
        parser.error("--columns must be >= 2")
    try:
        sim_config = with_task(load_sim_config(args.sim_config) if args.sim_config else SimCellConfig(), args.task)
        spec = load_cell_spec(args.spec)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rows, ok = [], True
    for seed, style in zip(args.seeds, styles):
        row, success = episode_frames(seed, style, spec, sim_config, args.columns, args.scale)
        rows.append(row)
        ok &= success
    sheet = np.vstack(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(f".{args.out.name}.tmp.png")
    if not cv2.imwrite(str(tmp), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        print(f"error: could not write {args.out}", file=sys.stderr)
        return 2
    tmp.replace(args.out)
    print(f"wrote {args.out} ({sheet.shape[1]}x{sheet.shape[0]}, {args.out.stat().st_size / 1024:.0f} KB)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

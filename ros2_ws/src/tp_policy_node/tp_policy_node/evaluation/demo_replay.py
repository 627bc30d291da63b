"""The ceiling of imitation on the cell: the demos themselves, replayed as chunks through the policy's own path.

`DemoReplay` is a stand-in policy whose chunk at each tick is what the demo did next (the target rows
x1 = s[t-1 .. t+14] of the dataset, t counted from the episode start), on the demo's own scene. It goes through
everything a learned policy goes through after inference: the converter's 10 Hz grid, the chunk rows' timing and
hand columns, the scheduler and latency model, the bridge's executor (POLICY gains, jerk-limited streaming,
clamps) and the simulated cell. A perfect imitator of the demos scores this, so its success rate is the upper
bound to read a learned policy's success against: what it loses is lost in execution, not in learning.

    report = replay_demos("runs/demo/data/demos.hdf5", EvalConfig(episodes=20, latency="fixed"))
    python tools/evaluate.py --replay-demos runs/demo/data/demos.hdf5 --episodes 20
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

from tp_policy_node.data.dataset_file import DatasetFile
from tp_policy_node.data.layout import DataLayout
from tp_policy_node.data.task import TaskMismatchError, check_task, dataset_task
from tp_policy_node.data.windows import target_indices
from tp_policy_node.evaluation.config import EvalConfig
from tp_policy_node.evaluation.episode import EpisodeResult, run_episode
from tp_policy_node.evaluation.runner import episodes_report, resolve_cell
from tp_policy_node.evaluation.seeds import provenance_seed
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.config_io import save_json
from tp_wam_bridge.control.config import BridgeConfig
from tp_wam_bridge.msgs.convert import ChunkData
from tp_wam_bridge.sim.config import SimCellConfig

EXTRA_TIME_S = 3.0  # an episode may run this much longer than its demo


class ReplayError(ValueError):
    """A dataset whose demos cannot be replayed (no whole demo with a traceable scene seed)."""


class DemoReplay:
    """The demo's own future rows as each tick's chunk (the interface `run_episode` and the policy node drive).

    Demo step t is the observation at `anchor_s + t / rate`. In the lockstep evaluation the anchor is the demo's
    first stamp (the simulated cell starts at the demo's own clock). Over ROS (the policy node's `replay_demo`)
    the cell starts at another time and POLICY starts when somebody asks: with `anchor_s=None` the replay stays at
    the demo's first rows (the arm at its start pose, as in the demo) until `begin()`, and the first observation
    after it is demo step 1, as the first tick of a lockstep replay is.
    """

    method = "demo_replay"
    backend = "demo"
    backend_reason = ""

    def __init__(self, demo, layout: DataLayout, anchor_s: float | None | str = "demo", spec: CellSpec | None = None):
        self.layout = layout
        self.spec = spec
        self.states = demo.state(layout.state_keys)
        self.anchor_s = float(demo.timestamps_s[0]) if anchor_s == "demo" else anchor_s
        self._begun = anchor_s is not None
        self.execute_steps = layout.windows.execute
        self.state_norm = None  # no integration trajectory: no transport metrics

    def reset(self) -> None:
        pass

    def begin(self) -> None:
        """POLICY was requested: the next observation is the demo's step 1 (only without an anchor yet)."""
        self._begun = True

    def step_of(self, stamp_s: float) -> int:
        if self.anchor_s is None:
            if not self._begun:
                return 0
            self.anchor_s = stamp_s - self.layout.period_s
        return int(round((stamp_s - self.anchor_s) * self.layout.rate_hz))

    def act(self, obs, **_):
        t0 = time.perf_counter()
        rows = target_indices(self.step_of(obs.stamp_s), len(self.states), self.layout.windows)
        return SimpleNamespace(positions=self.states[rows], trajectory=None, latency_s=time.perf_counter() - t0,
                               encode_s=0.0, nfe=0)

    def to_chunk(self, obs, out, sequence: int) -> ChunkData:
        w = self.layout.windows
        return ChunkData(obs.stamp_s, tuple(self.layout.state_names), out.positions, self.layout.period_s,
                         w.overlap, w.execute, sequence, 0.0)


def load_demo_replay(source: str) -> tuple[DemoReplay, int]:
    """`DATASET.hdf5:DEMO` -> (a DemoReplay anchored at POLICY's start, the demo's scene seed), for the policy node.
    Raises ReplayError naming what is wrong (no such file or demo, a piece of a bag, no seed record)."""
    path, _, name = source.rpartition(":")
    if not path or not name:
        raise ReplayError(f"{source!r} is not DATASET.hdf5:DEMO")
    if not Path(path).is_file():
        raise ReplayError(f"{path}: no such dataset file")
    with DatasetFile(path) as ds:
        if ds.spec is None:
            raise ReplayError(f"{path}: a Robomimic file has no cell spec and no scene seeds to replay on")
        if name not in ds.demo_names:
            raise ReplayError(f"{path} has no demo {name!r} (it has {', '.join(ds.demo_names[:5])}, ...)")
        ok, skipped = replayable_demos(ds)
        seeds = dict(ok)
        if name not in seeds:
            why = next((s for s in skipped if s.startswith(f"{name}:")), name)
            raise ReplayError(f"{path}: {name} cannot be replayed: {why}")
        layout = DataLayout.from_spec(ds.spec)
        demo = ds.load_demo(name, keys=layout.state_keys)
        return DemoReplay(demo, layout, anchor_s=None, spec=ds.spec), seeds[name]


def replayable_demos(ds: DatasetFile) -> tuple[list[tuple[str, int]], list[str]]:
    """(demo name, scene seed) of every demo that is a whole episode from its bag's start, and why others are not."""
    ok, skipped = [], []
    for name in ds.demo_names:
        prov = ds.load_demo(name, keys=()).provenance  # the record only, no arrays
        seed = provenance_seed(prov)
        if prov.get("piece", 0) != 0 or prov.get("starts", "bag start") != "bag start":
            skipped.append(f"{name}: a piece of its bag (piece {prov.get('piece')}, starts {prov.get('starts')})")
        elif seed is None:
            skipped.append(f"{name}: no seed record beside its bag {prov.get('source_bag')!r}")
        else:
            ok.append((name, seed))
    return ok, skipped


def replay_demos(
    dataset: str | os.PathLike,
    config: EvalConfig,
    spec: CellSpec | str = "cell_sim",
    sim_config: SimCellConfig | None = None,
    bridge_config: BridgeConfig | None = None,
    out_dir: str | os.PathLike | None = None,
    progress: Callable[[EpisodeResult, int, int], None] | None = None,
) -> dict:
    """Replay the first `config.episodes` whole demos of a dataset on their own scenes; the report has the layout
    of `evaluate`'s (method `demo_replay`), written to out_dir/eval.json when given."""
    spec, sim_config, bridge_config = resolve_cell(spec, sim_config, bridge_config)
    wall0 = time.perf_counter()
    results: list[EpisodeResult] = []
    with DatasetFile(dataset) as ds:
        try:
            check_task(dataset_task(ds) if ds.is_tp_format else None, sim_config.task, f"dataset {dataset}")
        except TaskMismatchError as exc:
            raise ReplayError(str(exc)) from None
        demos, skipped = replayable_demos(ds)
        if not demos:
            raise ReplayError(f"{dataset}: no demo can be replayed ({'; '.join(skipped[:3]) or 'the file has none'})")
        demos = demos[: config.episodes]
        layout = DataLayout.from_spec(ds.spec)
        for i, (name, seed) in enumerate(demos):
            demo = ds.load_demo(name, keys=layout.state_keys)  # the states are all a replay plays
            episode_config = dataclasses.replace(config, allow_demo_seeds=True, transport_every=0, workers=1,
                                                 max_episode_s=len(demo) / layout.rate_hz + EXTRA_TIME_S)
            results.append(run_episode(DemoReplay(demo, layout), spec, i, seed, episode_config, sim_config,
                                       bridge_config))
            if progress:
                progress(results[-1], len(results), len(demos))
    seeds = {"first": demos[0][1], "last": demos[-1][1], "demos": [n for n, _ in demos],
             "notes": ["training scenes: each demo replayed on its own scene (a ceiling, not a held-out result)"]
             + [f"not replayable: {s}" for s in skipped]}
    report = episodes_report({"path": str(dataset), "method": DemoReplay.method}, config, sim_config, bridge_config,
                             nfe=None, sampler=None, seeds=seeds, results=results,
                             wall_s=time.perf_counter() - wall0)
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        save_json(report, Path(out_dir) / "eval.json")
    return report

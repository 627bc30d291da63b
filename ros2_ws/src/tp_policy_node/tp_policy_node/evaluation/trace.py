"""The simulator's scene values over one closed-loop episode: where a policy's error arises, not only its end.

The episode is the evaluation's own (`episode.run_episode`: same cell, bridge, scheduler and latency); a lockstep
observer keeps the named values of `/sim/scene_state` (sim/scene_state.py; the values need not be ones the spec
reads: they are computed from the same simulated scene), with the task phase and the fingers' angle beside them.
E.g. on `hang`, the hole's offset across the peg from the transport to the release (docs/results.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tp_policy_node.evaluation.config import EvalConfig
from tp_policy_node.evaluation.episode import EpisodeResult, run_episode
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.control.config import BridgeConfig
from tp_wam_bridge.sim.config import SimCellConfig
from tp_wam_bridge.sim.lockstep import RunObserver
from tp_wam_bridge.sim.scene_state import scene_columns, scene_state


@dataclass(frozen=True)
class ChunkTrace:
    """One chunk the policy produced in the episode: its observation's time and the traced state columns over its
    rows (un-normalized, as the bridge receives them), e.g. the hand's commanded velocity where it should let go."""

    stamp_s: float
    values: np.ndarray  # (H, len(columns))


@dataclass(frozen=True)
class TraceRow:
    t_s: float
    values: np.ndarray  # the traced names, in order
    phase: str
    finger_rad: float


class _SceneTrace(RunObserver):
    def __init__(self, cell, names: tuple[str, ...], every_s: float):
        self.cell, self.every_s = cell, every_s
        self.columns = scene_columns(names)
        self.rows: list[TraceRow] = []
        self._next_s = -np.inf

    def on_scene_state(self, scene) -> None:
        if scene.stamp_s + 1e-9 < self._next_s:
            return
        self._next_s = scene.stamp_s + self.every_s
        cell = self.cell
        values = scene_state(cell.scene, *cell.tool_pose())[self.columns]
        self.rows.append(TraceRow(scene.stamp_s, values, cell.scene.status().phase, float(cell.hand.finger_rad)))


def trace_episode(policy, spec: CellSpec, seed: int, config: EvalConfig, sim_config: SimCellConfig,
                  bridge_config: BridgeConfig, names: tuple[str, ...],
                  every_s: float = 0.2, chunk_columns: tuple[str, ...] = (),
                  chunks: list[ChunkTrace] | None = None) -> tuple[EpisodeResult, list[TraceRow]]:
    """One closed-loop episode on scene `seed` and the values of `names` every `every_s` [s] of simulated time
    (ValueError naming unknown names; the spec must have a `scene` stream, which paces the trace). With
    `chunk_columns` (names of the spec's state columns, `spec.state_names`), every chunk's rows of those columns
    are appended to `chunks`."""
    if spec.scene is None:
        raise ValueError(f"cell spec {spec.name!r} has no scene stream to trace")
    if not every_s > 0:
        raise ValueError(f"every_s must be > 0, got {every_s}")
    scene_columns(names)  # unknown names fail before the episode runs
    state_names = list(spec.state_names)
    unknown = [c for c in chunk_columns if c not in state_names]
    if unknown:
        raise ValueError(f"chunk columns {unknown} are not state columns of spec {spec.name!r} ({state_names})")
    if chunk_columns:
        if chunks is None:
            raise ValueError("chunk_columns given without a `chunks` list to append to")
        policy = _ChunkTap(policy, [state_names.index(c) for c in chunk_columns], chunks)
    traces: list[_SceneTrace] = []

    def observers(cell, _bridge):
        traces.append(_SceneTrace(cell, names, every_s))
        return [traces[-1]]

    result = run_episode(policy, spec, 0, seed, config, sim_config, bridge_config, extra_observers=observers)
    return result, traces[0].rows


class _ChunkTap:
    """The policy with every act() output's traced columns kept (everything else passes through)."""

    def __init__(self, policy, columns: list[int], chunks: list[ChunkTrace]):
        self._policy, self._columns, self._chunks = policy, columns, chunks

    def act(self, obs, *args, **kwargs):
        out = self._policy.act(obs, *args, **kwargs)
        self._chunks.append(ChunkTrace(float(out.stamp_s), np.asarray(out.positions)[:, self._columns].copy()))
        return out

    def __getattr__(self, name):
        return getattr(self._policy, name)

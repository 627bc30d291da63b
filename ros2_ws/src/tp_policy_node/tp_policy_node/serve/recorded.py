"""The policy node's tick on a recorded bag: chunks from recorded observations, and their action error.

Messages are fed in log order through the node's own input routing (PolicyInputs) with the log time as the
clock, and the tick (PolicyTicker) runs on the policy grid, exactly as the live node would have run during the
recording (tools/replay.py --ckpt). The reference for each chunk is what the recording did next: the state
rows of the ticks its executed steps are meant for (the targets training uses), from a second resampler on the
same messages. The action error is per state column, over all executed steps of all chunks, and per step
ahead (1 .. K).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from tp_policy_node.data.bag_reader import BagSource
from tp_policy_node.data.resampler import GridRow, Resampler
from tp_policy_node.serve.inputs import PolicyInputs, input_routes
from tp_policy_node.serve.params import topic_defaults
from tp_policy_node.serve.ticker import PolicyTicker, TickSettings
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.msgs.convert import ChunkData
from tp_wam_bridge.msgs.typestore import jazzy_typestore


@dataclass
class PolicyRun:
    spec: CellSpec
    chunks: list[ChunkData] = field(default_factory=list)
    compute_s: list[float] = field(default_factory=list)  # time in the policy per chunk [s]
    problems: Counter = field(default_factory=Counter)  # why ticks gave no chunk (throttle keys)
    reference: dict[int, np.ndarray] = field(default_factory=dict)  # tick -> recorded state row
    ticks: int = 0


def _states_only(spec: CellSpec) -> CellSpec:
    """The spec without cameras and low-dim conditioning: a resampler of the state rows only (no decoding)."""
    return dataclasses.replace(spec, conditioning=dataclasses.replace(spec.conditioning, cameras=(), low_dim=()))


def run_policy_on_bag(
    bag: str | os.PathLike,
    policy,
    device: str = "cpu",
    settings: TickSettings | None = None,
    every: int = 1,
    spec: CellSpec | None = None,
) -> PolicyRun:
    """Tick `policy` (a Policy or a checkpoint path) through a recorded bag; `every` = tick period in grid steps."""
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    if isinstance(policy, (str, os.PathLike)):
        from tp_policy_node.policy.policy import Policy

        policy = Policy.from_checkpoint(policy, device=device, expected_spec=spec)
    spec = policy.spec or spec
    if spec is None:
        raise ConfigError("spec", "the checkpoint carries no cell spec: pass the recording's spec")
    settings = settings or TickSettings()
    if settings.execute_steps == 0:
        settings = dataclasses.replace(settings, execute_steps=policy.execute_steps)
    routes = input_routes(topic_defaults(spec))
    inputs = PolicyInputs(Resampler(spec))
    states = Resampler(_states_only(spec))
    state_inputs = PolicyInputs(states)
    state_routes = {t: r for t, r in routes.items() if r[0] != "image"}
    now = {"t": -np.inf}
    ticker = PolicyTicker(policy, inputs, clock=lambda: now["t"])
    run = PolicyRun(spec)
    period = every / spec.policy_rate_hz
    next_tick: float | None = None
    store = jazzy_typestore()

    def collect(rows) -> None:
        for row in rows:
            if isinstance(row, GridRow):
                run.reference[row.tick] = row.state

    with BagSource(bag) as src:
        for raw in src.messages(list(routes)):
            msg = store.deserialize_cdr(bytes(raw.data), raw.msgtype)
            t = raw.log_time_ns * 1e-9
            now["t"] = t
            inputs.on_message(raw.topic, msg, t, routes)
            if raw.topic in state_routes:
                state_inputs.on_message(raw.topic, msg, t, state_routes)
                collect(states.rows())
            if next_tick is None:
                next_tick = t
            if t >= next_tick:
                next_tick += period
                run.ticks += 1
                out = ticker.tick(settings)
                if out.chunk is not None:
                    run.chunks.append(out.chunk)
                    run.compute_s.append(out.compute_s)
                elif out.problem is not None:
                    run.problems[out.key] += 1
    collect(states.rows(flush=True))
    return run


@dataclass(frozen=True)
class ActionError:
    names: tuple[str, ...]
    chunks: int
    steps: int  # executed steps compared
    rms: tuple[float, ...]  # per state column, in its units (rad, rad/s)
    max_abs: tuple[float, ...]
    rms_by_step: tuple[float, ...]  # over all columns, for step ahead 1 .. K
    compute_ms_median: float | None

    def table(self) -> str:
        lines = [f"policy action error over {self.chunks} chunks ({self.steps} executed steps) "
                 "against the recording",
                 f"{'column':<20}{'rms':>12}{'max':>12}"]
        for name, r, m in zip(self.names, self.rms, self.max_abs):
            lines.append(f"{name:<20}{r:>12.5f}{m:>12.5f}")
        ahead = " ".join(f"{v:.4f}" for v in self.rms_by_step)
        lines.append(f"rms by step ahead (1..{len(self.rms_by_step)}): {ahead}")
        if self.compute_ms_median is not None:
            lines.append(f"policy compute per chunk: median {self.compute_ms_median:.1f} ms")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)


def action_error(run: PolicyRun) -> ActionError:
    """Executed rows of every chunk against the recorded state rows at the ticks they are meant for."""
    names = run.spec.state_names
    rate = run.spec.policy_rate_hz
    errors: list[np.ndarray] = []
    ahead: dict[int, list[np.ndarray]] = {}
    for chunk in run.chunks:
        times = chunk.row_times_s()
        for k in range(chunk.execute_steps):
            i = chunk.first_future_index + k
            ref = run.reference.get(int(round(times[i] * rate)))
            if ref is None:
                continue  # the recording ends (or has a gap) before this step
            e = chunk.positions[i] - ref
            errors.append(e)
            ahead.setdefault(k, []).append(e)
    if not errors:
        raise ValueError(f"no chunk step could be compared with the recording ({len(run.chunks)} chunks, "
                         f"problems: {dict(run.problems)})")
    err = np.stack(errors)
    by_step = tuple(float(np.sqrt(np.mean(np.square(ahead[k])))) for k in sorted(ahead))
    compute = float(np.median(run.compute_s) * 1e3) if run.compute_s else None
    return ActionError(
        names=tuple(names),
        chunks=len(run.chunks),
        steps=int(err.shape[0]),
        rms=tuple(float(v) for v in np.sqrt(np.mean(err**2, axis=0))),
        max_abs=tuple(float(v) for v in np.max(np.abs(err), axis=0)),
        rms_by_step=by_step,
        compute_ms_median=compute,
    )

"""From a bag's grid rows to demos: where a demo starts and ends, and what is dropped on the way.

A bag holds one episode by default. An episode also ends where the arbitration mode changes (with
`mode_topic`), where a message arrives on `marker_topic`, and ticks outside `keep_modes` belong to no episode.
Inside an episode an incomplete tick (a stream stale or missing) or a break (a joint stream gap between two
ticks) is a gap: with `on_gap: split` the pieces on both sides become separate demos, with `on_gap: drop` the
whole episode is dropped. Incomplete ticks before the first and after the last complete one (streams starting
and stopping at slightly different times) are trimmed, not gaps. Pieces shorter than `min_demo_s` are
dropped. Everything dropped is counted and listed with the input and the reason.

Rows stream into `DatasetWriter.begin_demo` in blocks, so a long demo never sits in memory whole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from tp_policy_node.data.dataset_file import DatasetWriter, DemoAppender
from tp_policy_node.data.resampler import GridRow, NotReady
from tp_wam_bridge.cell_spec import CellSpec

MAX_SPANS = 50  # dropped-tick spans listed per bag (all are counted)


@dataclass(frozen=True)
class EpisodeRule:
    on_gap: Literal["split", "drop"] = "split"
    min_demo_s: float = 1.0  # shorter pieces are dropped
    mode_topic: str = ""  # tp_msgs/ArbitrationState topic whose mode changes end an episode ('' = ignore)
    keep_modes: tuple[str, ...] = ()  # only ticks in these modes (e.g. [TELEOP]); empty = every mode
    marker_topic: str = ""  # any message here ends the episode at its stamp ('' = none)

    def validate(self) -> None:
        if self.min_demo_s < 0:
            raise ValueError(f"min_demo_s must be >= 0, got {self.min_demo_s}")
        if self.keep_modes and not self.mode_topic:
            raise ValueError("keep_modes needs mode_topic (the arbitration topic to read the mode from)")
        from tp_wam_bridge.modes import Mode

        bad = [m for m in self.keep_modes if m not in Mode.__members__]
        if bad:
            raise ValueError(f"keep_modes {bad} are not modes (one of {list(Mode.__members__)})")


@dataclass
class _Span:
    first_s: float
    last_s: float
    ticks: int
    input: str
    reason: str
    kind: str = "gap"  # leading, trailing, gap, excluded, dropped_with_episode, short, break

    def to_dict(self) -> dict:
        return {"t_start_s": self.first_s, "t_end_s": self.last_s, "ticks": self.ticks, "input": self.input,
                "reason": self.reason, "kind": self.kind}


class EpisodeAssembler:
    """Feed grid rows in tick order; demos are written to `writer` as they complete."""

    def __init__(self, spec: CellSpec, rule: EpisodeRule, writer: DatasetWriter, provenance: dict,
                 block_rows: int = 64):
        self.spec = spec
        self.rule = rule
        self.writer = writer
        self.provenance = provenance
        self.block_rows = block_rows
        self.min_ticks = max(1, math.ceil(rule.min_demo_s * spec.policy_rate_hz - 1e-9))
        self._state_keys = [(f.key, len(spec.field_columns(f))) for f in spec.state]
        self._low_keys = [(f.key, len(spec.field_columns(f))) for f in spec.conditioning.low_dim]
        self._cams = [(c.name, c.obs_key) for c in spec.policy_cameras]
        self.demos: list[dict] = []
        self.spans: list[_Span] = []
        self.span_count = 0
        self.dropped = {"leading": 0, "trailing": 0, "gap": 0, "excluded": 0, "episode_dropped": 0, "short": 0}
        self.breaks = 0
        self._episode = 0
        self._piece = 0
        self._app: DemoAppender | None = None
        self._rows: list[GridRow] = []
        self._seg_ticks = 0
        self._seg_first: GridRow | None = None
        self._seg_last: GridRow | None = None
        self._seg_reason = "bag start"
        self._episode_had_rows = False
        self._pending: list[_Span] = []  # incomplete ticks after the last good row: gap or trailing, not yet known
        self._poisoned = False
        self._dropped_since_demo = 0
        self._last_mode: str | None = None

    # ------------------------------------------------------------------------------------------ feeding
    def feed(self, row: GridRow | NotReady, mode: str | None = None, marker: bool = False) -> None:
        """One tick; `mode` is the arbitration mode at it (name), `marker` whether a marker arrived since the
        previous tick."""
        t = row.stamp_s
        if self.rule.mode_topic:
            if self._last_mode is not None and mode != self._last_mode and self._episode_had_rows:
                self._end_episode(f"mode change {self._last_mode} -> {mode}")
            self._last_mode = mode
            if self.rule.keep_modes and mode not in self.rule.keep_modes:
                if self._episode_had_rows:
                    self._end_episode(f"mode {mode}")
                self._drop(t, "arbitration", f"mode {mode or 'unknown'} not in keep_modes", "excluded")
                return
        if marker and self._episode_had_rows:
            self._end_episode("marker")
        if isinstance(row, NotReady):
            if self._episode_had_rows:
                self._pending_tick(row)
            else:
                self._drop(t, row.input, row.reason, "leading")
            return
        # a complete row
        if self._pending:
            self._gap(self._pending[0].input + ": " + self._pending[0].reason)
        elif row.break_before and self._episode_had_rows:
            self.breaks += 1
            self._record(_Span(t, t, 0, row.break_reason.split(" ", 1)[0], row.break_reason, "break"))
            self._gap(row.break_reason)
        self._episode_had_rows = True
        if self._poisoned:
            self._drop(t, "episode", "episode dropped (on_gap: drop)", "episode_dropped")
            return
        self._add(row)

    def _pending_tick(self, row: NotReady) -> None:
        if self.rule.on_gap == "split":
            self._close_piece()  # gap or end of the streams: the piece ends here either way
        last = self._pending[-1] if self._pending else None
        if last is not None and last.input == row.input and last.reason.split(":")[0] == row.reason.split(":")[0]:
            last.last_s, last.ticks = row.stamp_s, last.ticks + 1
        else:
            self._pending.append(_Span(row.stamp_s, row.stamp_s, 1, row.input, row.reason))

    def _gap(self, reason: str) -> None:
        for span in self._pending:
            kind = "episode_dropped" if self._poisoned else "gap"
            span.kind = kind
            self.dropped[kind] += span.ticks
            self._dropped_since_demo += span.ticks
            self._record(span)
        self._pending = []
        if self.rule.on_gap == "drop":
            if not self._poisoned:
                if self._app is not None:
                    n = self._seg_ticks + len(self._rows)
                    self.dropped["episode_dropped"] += n
                    self._record(_Span(self._seg_first.stamp_s, self._seg_last.stamp_s, n, "episode",
                                       f"episode dropped (on_gap: drop) at gap: {reason}", "episode_dropped"))
                    self._discard()
                self._poisoned = True
        else:
            self._close_piece()
            self._seg_reason = f"after gap: {reason}"

    def _add(self, row: GridRow) -> None:
        if self._app is None:
            self._app = self.writer.begin_demo()
            self._seg_ticks = 0
            self._seg_first = row
        self._rows.append(row)
        self._seg_last = row
        if len(self._rows) >= self.block_rows:
            self._flush_rows()

    def _flush_rows(self) -> None:
        if not self._rows:
            return
        n = len(self._rows)
        state = np.stack([r.state for r in self._rows])
        obs = {}
        off = 0
        for key, width in self._state_keys:
            obs[key] = state[:, off : off + width]
            off += width
        if self._low_keys:
            low = np.stack([r.low_dim for r in self._rows])
            off = 0
            for key, width in self._low_keys:
                obs[key] = low[:, off : off + width]
                off += width
        for name, key in self._cams:
            obs[key] = np.stack([r.images[name] for r in self._rows])
        self._app.append(obs, np.array([r.stamp_s for r in self._rows]))
        self._seg_ticks += n
        self._rows = []

    def _close_piece(self) -> None:
        if self._app is None:
            return
        self._flush_rows()
        n = self._seg_ticks
        if n < self.min_ticks:
            self.dropped["short"] += n
            self._record(_Span(self._seg_first.stamp_s, self._seg_last.stamp_s, n, "episode",
                               f"piece of {n} ticks is shorter than min_demo_s = {self.rule.min_demo_s} s", "short"))
            self._discard()
            return
        prov = dict(self.provenance)
        prov.update({
            "episode": self._episode,
            "piece": self._piece,
            "t_start_s": self._seg_first.stamp_s,
            "t_end_s": self._seg_last.stamp_s,
            "ticks": n,
            "starts": self._seg_reason,
            "dropped_ticks_before": self._dropped_since_demo,
        })
        name = self._app.finish(prov)
        self.demos.append({"name": name, **prov})
        self._app = None
        self._piece += 1
        self._dropped_since_demo = 0

    def _discard(self) -> None:
        if self._app is not None:
            self._app.discard()
        self._app = None
        self._rows = []

    def _end_episode(self, reason: str) -> None:
        self._trail()
        self._close_piece()
        self._episode += 1
        self._piece = 0
        self._episode_had_rows = False
        self._poisoned = False
        self._seg_reason = reason

    def _trail(self) -> None:
        for span in self._pending:
            span.kind = "trailing"
            self.dropped["trailing"] += span.ticks
            self._record(span)
        self._pending = []

    def _drop(self, t: float, inp: str, reason: str, kind: str) -> None:
        self.dropped[kind] += 1
        self._dropped_since_demo += 1
        last = self.spans[-1] if self.spans else None
        if last is not None and last.kind == kind and last.input == inp and last.reason.split(":")[0] == \
                reason.split(":")[0]:
            last.last_s, last.ticks = t, last.ticks + 1
            return
        self._record(_Span(t, t, 1, inp, reason, kind))

    def _record(self, span: _Span) -> None:
        self.span_count += 1
        if len(self.spans) < MAX_SPANS:
            self.spans.append(span)

    def finish(self) -> None:
        """End of the bag: close the last demo."""
        self._trail()
        self._close_piece()

    def abort(self) -> None:
        self._discard()

    @property
    def ticks_written(self) -> int:
        return sum(d["ticks"] for d in self.demos)

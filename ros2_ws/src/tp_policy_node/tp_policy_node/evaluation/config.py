"""Closed-loop evaluation settings (frozen dataclass, YAML via config_io, saved beside every result).

Times are simulated seconds. `latency` decides when a chunk reaches the bridge: at the tick time plus
- `wall` (default): the wall time the tick took on this machine (observation build + inference), so a slow
  policy executes late and the executor drops the rows already in the past;
- `cpu`: the CPU time the tick's thread spent, which is what the tick takes on a core of its own (with
  `threads: 1`); on a machine shared with other jobs wall time also counts the waits for a core;
- `fixed`: `fixed_latency_s` (deterministic runs, tests, latency studies).
Both measurements are recorded per chunk whichever decides.
`replan` decides when the policy runs, with the policy node's own schedule (serve/replan.py):
- `execute` (receding horizon, as the paper and the node deploy it: predict 16, execute 8): at the first policy
  tick where waiting for the next tick would let the chunk in use run out of its K executed rows before the
  next chunk can arrive, i.e. when the time left is below the expected delay (an EMA of the measured
  observation-to-delivery delays) plus one tick period; `replan_lead_s` replaces that estimate by a fixed
  lead. K comes from the checkpoint unless `execute_steps` is set;
- `tick`: at every policy tick (the newest chunk replaces the previous one; the node's `-p replan:=tick`).
In both, the policy is single-threaded like the node's tick: no new observation is taken while a chunk is
still being computed. `chunk_timeout_s` replaces the bridge's stale-chunk bound (executor.chunk_timeout_s,
1.5 s in the shipped config); None keeps the bridge's, so the evaluated bridge is the shipped one.
`backend` defaults to the node's (`auto`: what `ros2 run tp_policy_node policy` runs).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from tp_policy_node.serve.params import DEPLOYED_BACKEND
from tp_wam_bridge.config_io import ConfigError

# Evaluation scene seeds start here by default: far above any demo seed the tools write (0, 1, ...), so a
# default evaluation never replays a training scene. Overlaps with the checkpoint's demos are refused anyway.
HELD_OUT_SEED_BASE = 100_000


@dataclass(frozen=True)
class EvalConfig:
    episodes: int = 20
    seed: int = HELD_OUT_SEED_BASE  # scene seed of the first episode; then seed + 1, ...
    nfe: int | None = None  # None: the checkpoint's / method's default
    sampler: str | None = None
    noise_scale: float | None = None
    execute_steps: int = 0  # K; 0 = the checkpoint's
    replan: Literal["execute", "tick"] = "execute"
    replan_lead_s: float | None = None  # fixed lead [s]; None: EMA of the delivery delay + one tick period
    chunk_timeout_s: float | None = None  # bridge executor.chunk_timeout_s; None: the bridge's
    latency: Literal["wall", "cpu", "fixed"] = "wall"
    fixed_latency_s: float = 0.05
    tick_offset_s: float = 0.002  # the policy ticks one control cycle after each grid tick: all streams are in
    max_episode_s: float = 30.0
    success_hold_s: float = 0.5  # an episode ends this long after the mug came to hang on the peg
    backend: str = DEPLOYED_BACKEND  # eager | onnx | int8 | auto (the node's default: policy/policy.py)
    workers: int = 1  # episodes evaluated in parallel processes
    threads: int = 1  # torch threads per worker process
    transport_every: int = 1  # transport cost / straightness of every n-th chunk (0: never)
    videos: tuple[int, ...] = ()  # episode indices (0-based) recorded as mp4 (both cameras side by side)
    video_fps: float = 15.0
    # Record every episode and keep the videos of the first success and the first failure (rendering costs about
    # 2 ms per frame pair: ~1 s per 30 s episode at 15 fps), beside any `videos` asked for by index.
    outcome_videos: bool = False
    contact_sheet_episode: int | None = 0  # episode whose camera frames are kept for a contact sheet
    contact_sheet_times_s: tuple[float, ...] = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0)
    allow_demo_seeds: bool = False  # evaluate on training scenes anyway (never for reported numbers)

    def validate(self) -> None:
        if self.episodes < 1:
            raise ConfigError("episodes", f"must be >= 1, got {self.episodes}")
        if self.seed < 0:
            raise ConfigError("seed", f"must be >= 0, got {self.seed}")
        if self.nfe is not None and self.nfe < 1:
            raise ConfigError("nfe", f"must be >= 1, got {self.nfe}")
        if self.execute_steps < 0:
            raise ConfigError("execute_steps", f"must be >= 0, got {self.execute_steps}")
        if self.replan not in ("execute", "tick"):
            raise ConfigError("replan", f"must be 'execute' or 'tick', got {self.replan!r}")
        if self.latency not in ("wall", "cpu", "fixed"):
            raise ConfigError("latency", f"must be 'wall', 'cpu' or 'fixed', got {self.latency!r}")
        if self.fixed_latency_s < 0:
            raise ConfigError("fixed_latency_s", f"must be >= 0, got {self.fixed_latency_s}")
        if not 0 <= self.tick_offset_s < 0.05:
            raise ConfigError("tick_offset_s", f"must be in [0, 0.05) s, got {self.tick_offset_s}")
        if not self.max_episode_s > 0:
            raise ConfigError("max_episode_s", f"must be > 0, got {self.max_episode_s}")
        if self.backend not in ("auto", "eager", "onnx", "int8"):
            raise ConfigError("backend", f"must be auto, eager, onnx or int8, got {self.backend!r}")
        if self.workers < 1 or self.threads < 1:
            raise ConfigError("workers", f"workers and threads must be >= 1, got {self.workers}, {self.threads}")
        if self.replan_lead_s is not None and self.replan_lead_s < 0:
            raise ConfigError("replan_lead_s", f"must be >= 0, got {self.replan_lead_s}")
        if self.chunk_timeout_s is not None and not self.chunk_timeout_s > 0:
            raise ConfigError("chunk_timeout_s", f"must be > 0, got {self.chunk_timeout_s}")
        if self.transport_every < 0:
            raise ConfigError("transport_every", f"must be >= 0, got {self.transport_every}")
        bad = [v for v in self.videos if not 0 <= v < self.episodes]
        if bad:
            raise ConfigError("videos", f"episode indices {bad} outside 0..{self.episodes - 1}")

    def resolved_chunk_timeout_s(self, bridge_timeout_s: float) -> float:
        return self.chunk_timeout_s if self.chunk_timeout_s is not None else bridge_timeout_s

    def episode_seeds(self) -> list[int]:
        return [self.seed + i for i in range(self.episodes)]

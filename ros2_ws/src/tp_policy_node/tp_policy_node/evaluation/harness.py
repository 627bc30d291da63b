"""The policy side of a closed-loop episode: the cell's streams -> the policy node's tick -> chunks to the bridge.

`PolicyHarness` is a lockstep `RunObserver`. It sees exactly what the policy node subscribes to on the cell,
at the streams' own rates (the privileged scene state too, for a spec that reads it), and feeds it through the
node's own input routing (`PolicyInputs`, the live `Resampler` in push mode): JointState and HandCommand
messages built with the message factory (stamps in integer nanoseconds, as on the wire), camera frames with
their capture stamps. A frame is rendered only when a tick uses it (the resampler takes a callable and calls it
on first use), which is invisible to the policy:
the image is the one the camera would have sent, passed through the spec's transport (a JPEG round trip for
`compressed` cameras) and resized by the resampler's own resize.

The tick is the node's `PolicyTicker` with the node's replanning schedule (serve/replan.py: receding horizon by
default, fed the bridge's arbitration state before each tick as the node's subscription feeds it), clocked by
simulated time. Its chunk reaches the bridge core (`on_chunk`) only after the inference latency has passed in
simulated time: the wall time the tick took (`latency: wall`), its CPU time (`cpu`) or a fixed value; the
chunk's `inference_latency_s` is that whole delay from the observation stamp. While a chunk is in flight no new
tick starts (the node's tick is single-threaded). Every tick that runs reaches the bridge as the node's status
(`on_policy_status`, its liveness signal), at the tick or, for a tick with a chunk, with the chunk.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from tp_policy_node.data.resampler import Resampler
from tp_policy_node.evaluation.config import EvalConfig
from tp_policy_node.metrics.transport import joint_transport_cost, pose_transport_cost
from tp_policy_node.serve.inputs import PolicyInputs
from tp_policy_node.serve.replan import ReplanSchedule
from tp_policy_node.serve.ticker import NOT_DUE, PolicyTicker, TickSettings
from tp_wam_bridge.cell_io import CellState, HandState
from tp_wam_bridge.msgs import convert as cv
from tp_wam_bridge.sim.lockstep import LockstepRunner, RunObserver
from tp_wam_bridge.sim.render import RenderSnapshot
from tp_wam_bridge.sim.scene_state import SceneState


@dataclass
class ChunkRecord:
    """One chunk the policy produced: when it was observed, computed and delivered, and its sample metrics."""

    sequence: int
    observation_s: float
    tick_s: float  # simulated time the tick ran
    compute_s: float  # wall time of the tick: observation build + inference
    compute_cpu_s: float  # CPU time of the tick's thread over the same span
    delivered_s: float  # simulated time the chunk was handed to the bridge
    accepted: bool | None = None  # the bridge's structural check (None until delivered)
    transport_ee: float | None = None
    straightness_ee: float | None = None
    transport_joint: float | None = None
    straightness_joint: float | None = None


@dataclass
class HarnessLog:
    chunks: list[ChunkRecord] = field(default_factory=list)
    problems: dict[str, int] = field(default_factory=dict)  # why ticks gave no chunk (first message per key)
    problem_examples: dict[str, str] = field(default_factory=dict)
    refused_messages: int = 0
    frames_rendered: int = 0
    frames_offered: int = 0


class PolicyHarness(RunObserver):
    """Feeds the policy node's inputs from a lockstep run and delivers its chunks to the bridge after the latency.

    policy: a `tp_policy_node.policy.policy.Policy`; bridge: the `BridgeCore` the runner steps; renderer: called
    as renderer(camera, snapshot) -> uint8 RGB at native size (the SimCell's `render`).
    """

    wants_snapshots = True

    def __init__(self, policy, spec, bridge, renderer, config: EvalConfig, episode_seed: int, fk=None):
        self.policy = policy
        self.spec = spec
        self.bridge = bridge
        self.render = renderer
        self.config = config
        self.fk = fk
        self.factory = cv.RosbagsFactory()
        self.resampler = Resampler(spec)
        self.inputs = PolicyInputs(self.resampler)
        self._now_s = 0.0
        self._adapter = _ActAdapter(policy)
        self.schedule = ReplanSchedule(config.replan, 1.0 / spec.policy_rate_hz, config.replan_lead_s)
        self.ticker = PolicyTicker(self._adapter, self.inputs, clock=lambda: self._now_s, schedule=self.schedule)
        k = config.execute_steps or policy.execute_steps
        self.settings = TickSettings(nfe=config.nfe, sampler=config.sampler, noise_scale=config.noise_scale,
                                     execute_steps=k, max_input_delay_s=0.3)
        self.log = HarnessLog()
        self.episode_seed = int(episode_seed)
        self._needs = set(self.resampler.inputs)
        self._cameras = {c.name: c for c in spec.policy_cameras}
        self._joint_columns = [policy.layout.state_names.index(n) for n in spec.follower.joints
                               if n in policy.layout.state_names]
        self._render_s = 0.0
        self._render_cpu_s = 0.0

    # ------------------------------------------------------------------------------------- streams
    def _joint_msg(self, names, t_s: float, q, dq, tau):
        return cv.arrays_to_joint_state(self.factory, t_s, names, q, dq, tau)

    def _refused(self, problem: str | None) -> None:
        if problem is not None:
            self.log.refused_messages += 1
            self.log.problems["refused message"] = self.log.problems.get("refused message", 0) + 1
            self.log.problem_examples.setdefault("refused message", problem)

    def on_joint_states(self, state: CellState) -> None:
        self._now_s = state.t_s
        for source, arm in (("follower", state.follower), ("leader", state.leader)):
            if source in self._needs:
                names = self.spec.source_joints(source)
                msg = self._joint_msg(names, arm.stamp_s, arm.q_rad, arm.dq_rad_s, arm.tau_nm)
                self._refused(self.inputs.on_joint_state(source, msg))

    def on_hand_state(self, hand: HandState) -> None:
        if "hand" in self._needs:
            msg = self._joint_msg(self.spec.hand.state.joints, hand.stamp_s, hand.q_rad, hand.dq_rad_s, None)
            self._refused(self.inputs.on_joint_state("hand", msg))

    def on_scene_state(self, scene: SceneState) -> None:
        """The simulator's true scene state, as the sim cell publishes it on the spec's scene topic (privileged
        specs only read it)."""
        if "scene" in self._needs:
            msg = self._joint_msg(scene.names, scene.stamp_s, scene.values, None, None)
            self._refused(self.inputs.on_joint_state("scene", msg))

    def on_hand_command_applied(self, command: cv.HandCommandData) -> None:
        if "hand_command_applied" in self._needs:
            self._refused(self.inputs.on_hand_command_applied(cv.hand_command_to_msg(self.factory, command)))

    def on_frame(self, cameras: list[str], t_s: float, snapshot: RenderSnapshot) -> None:
        stamp_s = cv.stamp_to_s(cv.make_time(self.factory, t_s))  # the header stamp a camera message carries
        for name in cameras:
            if name not in self._cameras:
                continue
            self.log.frames_offered += 1
            rejected = self.resampler.push_image(name, stamp_s, self._lazy(name, snapshot))
            self._refused(None if rejected is None else str(rejected))

    def _frame(self, name: str, snapshot: RenderSnapshot) -> np.ndarray:
        self.log.frames_rendered += 1
        t0, c0 = time.perf_counter(), time.thread_time()
        rgb = self.render(name, snapshot)
        self._render_s += time.perf_counter() - t0
        self._render_cpu_s += time.thread_time() - c0
        return rgb

    def _transported(self, name: str, rgb: np.ndarray) -> np.ndarray:
        """What the camera's topic delivers: raw frames as they are, compressed ones after a JPEG round trip."""
        cam = self.spec.camera(name)
        if cam.transport == "raw":
            return rgb
        msg = cv.rgb_to_compressed(self.factory, 0.0, rgb, "jpeg", 90)
        return cv.compressed_to_rgb(msg)

    def _lazy(self, name: str, snapshot: RenderSnapshot):
        def frame(name=name, snapshot=snapshot):
            return self._transported(name, self._frame(name, snapshot))

        return frame

    # ------------------------------------------------------------------------------------- ticks
    def tick(self, runner: LockstepRunner, t_s: float) -> None:
        """A policy tick (called by the runner at the policy rate, just after each grid tick)."""
        self._now_s = t_s
        if t_s < self.schedule.busy_until_s - 1e-9:
            return  # the node's tick is still computing the last chunk: no tick, no status
        arb = self.bridge.arbitration_state()
        self.schedule.on_arbitration(arb.mode, arb.requested_mode, arb.rejected_chunks)
        seq = self.ticker.sequence
        generator = torch.Generator().manual_seed(self.episode_seed * 100_003 + seq)
        want_traj = self.config.transport_every > 0 and seq % self.config.transport_every == 0
        self._adapter.options = {"generator": generator, "return_trajectory": want_traj}
        self._adapter.last_output = None
        render0, render_cpu0 = self._render_s, self._render_cpu_s
        wall0, cpu0 = time.perf_counter(), time.thread_time()
        outcome = self.ticker.tick(self.settings)
        # The tick (observation build + resize + inference), less the simulated cameras' rendering.
        wall = time.perf_counter() - wall0 - (self._render_s - render0)
        cpu = time.thread_time() - cpu0 - (self._render_cpu_s - render_cpu0)
        if outcome.chunk is None:
            self.bridge.on_policy_status(t_s)
            if outcome.key == NOT_DUE:
                return
            if outcome.problem:
                key = outcome.key or "problem"
                self.log.problems[key] = self.log.problems.get(key, 0) + 1
                self.log.problem_examples.setdefault(key, outcome.problem)
            return
        delay = {"wall": wall, "cpu": cpu}.get(self.config.latency, self.config.fixed_latency_s)
        deliver_s = t_s + max(0.0, delay)
        chunk = dataclasses.replace(outcome.chunk, inference_latency_s=deliver_s - outcome.chunk.stamp_s)
        record = ChunkRecord(chunk.sequence, chunk.stamp_s, t_s, wall, cpu, deliver_s)
        out = self._adapter.last_output
        if want_traj and out is not None and out.trajectory is not None:
            self._transport(record, out.trajectory)
        self.log.chunks.append(record)
        self.ticker.delivered(chunk, deliver_s)

        def deliver(chunk=chunk, record=record):
            record.accepted = bool(self.bridge.on_chunk(chunk))
            self.bridge.on_policy_status(deliver_s)

        runner.schedule(deliver_s, deliver)

    def _transport(self, record: ChunkRecord, trajectory: list[np.ndarray]) -> None:
        traj = np.stack(trajectory)  # (N + 1, H, D) normalized
        record.transport_joint, record.straightness_joint = joint_transport_cost(traj)
        if self.fk is not None and self._joint_columns:
            q = self.policy.state_norm.unnormalize(traj)[..., self._joint_columns]
            record.transport_ee, record.straightness_ee = pose_transport_cost(q, self.fk)


class _ActAdapter:
    """The policy as the ticker sees it, with the harness's per-call extras: a seeded generator (SDE, DDPM noise
    reproducible per episode and tick) and the integration trajectory for the transport metrics."""

    def __init__(self, policy):
        self.policy = policy
        self.options: dict = {}
        self.last_output = None

    def act(self, obs, nfe=None, sampler=None, noise_scale=None):
        self.last_output = self.policy.act(obs, nfe=nfe, sampler=sampler, noise_scale=noise_scale, **self.options)
        return self.last_output

    def to_chunk(self, obs, out, sequence):
        return self.policy.to_chunk(obs, out, sequence)

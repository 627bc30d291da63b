"""policy: a trained Temporal Policy on the cell, as a ROS 2 lifecycle node.

    ros2 run tp_policy_node policy --ros-args -p ckpt:=runs/mug/checkpoints/LATEST

configure: load the checkpoint (or, with `replay_demo`, a recorded demo to play back as chunks), declare the
`topics.*` parameters with the checkpoint's cell spec as defaults, build the resampler and subscribe (cameras
with sensor-data QoS; the bridge's /tp/arbitration for the schedule). activate: a timer on its own callback
group ticks once per `rate_hz` period, as soon as that grid tick's observation is complete (TickTrigger); a tick
runs the policy when the receding-horizon schedule says a chunk is due
(serve/replan.py: `replan:=execute`, the default, when the K executed rows of the newest chunk are about to run
out; `replan:=tick` at every tick) and publishes the ActionChunk, stamped with its observation time and its
measured latency. Every tick publishes a tp_msgs/PolicyStatus (the bridge's liveness signal: POLICY holds when
it stops). deactivate: the timer stops and the lifecycle publishers refuse to publish. With `autostart`
(default) the node configures and activates itself; `autostart:=false` leaves that to a lifecycle manager
(`ros2 lifecycle set /policy configure`).

All decisions are in tp_policy_node.serve (parameters, routing, the schedule, the tick), tested without ROS; the
lockstep evaluation drives the same ticker and schedule.
"""

from __future__ import annotations

import gc

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import CompressedImage, Image, JointState
from tp_msgs.msg import ActionChunk, ArbitrationState, HandCommand, PolicyStatus

from tp_policy_node.serve.budget import tick_budget_problem
from tp_policy_node.serve.inputs import PolicyInputs, input_routes
from tp_policy_node.serve.params import (
    PolicyNodeParams,
    check_sampler,
    check_topics,
    execute_steps_for,
    noise_scale_for,
    resolve_device,
    topic_defaults,
)
from tp_policy_node.serve.replan import ReplanSchedule
from tp_policy_node.serve.throttle import WarningThrottle
from tp_policy_node.serve.ticker import PolicyTicker, TickSettings, TickTrigger, default_sampler, warmup_observation
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import MessageError, chunk_to_msg, msg_to_arbitration, policy_status_to_msg
from tp_wam_bridge.nodes.ros_factory import RclpyFactory
from tp_wam_bridge.nodes.ros_main import exit_with, run_node
from tp_wam_bridge.nodes.ros_params import current_values, declare_params, on_set_validator
from tp_wam_bridge.nodes.ros_qos import reliable, sensor_data
from tp_wam_bridge.serve.params import apply_updates, params_from_values

# Joint states arrive at 500 Hz: a deep queue (2 s) rides out the moments the GIL is busy with inference. A
# shallower one drops samples under load, and the interpolated history then differs from the converter's.
JOINT_QOS_DEPTH = 1000
# The tick timer polls this often per tick period for a complete new observation (200 Hz at 10 Hz: a tick starts
# within 5 ms of its data; a poll costs microseconds).
POLLS_PER_TICK = 20


class PolicyNode(LifecycleNode):
    def __init__(self, **kwargs):
        super().__init__("policy", **kwargs)
        declare_params(self, PolicyNodeParams)
        self.params: PolicyNodeParams | None = None  # set while configured
        self.factory = RclpyFactory()
        self.throttle = WarningThrottle()
        self.budget_throttle = WarningThrottle()  # kept apart: every chunk clears the input warnings
        self._tick_group = MutuallyExclusiveCallbackGroup()  # inference never blocks the inputs
        self._input_group = MutuallyExclusiveCallbackGroup()  # one at a time: stamps stay in order per topic
        # Our own names: rclpy's Node keeps _subscriptions, _timers, _publishers, ... for itself.
        self._input_subs: list = []
        self._topic_params: list[str] = []
        self._chunk_pub = None
        self._status_pub = None
        self._arbitration_sub = None
        self._timer = None
        self._trigger: TickTrigger | None = None
        self.policy = None
        self.spec = None
        self.inputs: PolicyInputs | None = None
        self.ticker: PolicyTicker | None = None
        on_set_validator(self, self._on_parameter_change, self.get_logger())

    # ------------------------------------------------------------------ parameters
    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_parameter_change(self, updates: dict) -> None:
        if any(name in self._topic_params for name in updates):
            raise ConfigError(next(n for n in updates if n in self._topic_params),
                              "topics are fixed while configured (cleanup first)")
        if self.params is None:  # unconfigured: anything goes that validates; configure reads it afresh
            params_from_values(PolicyNodeParams, {**current_values(self, PolicyNodeParams), **updates})
            return
        new = apply_updates(self.params, updates, running=True)
        if new.execute_steps != self.params.execute_steps:
            execute_steps_for(new, self.spec, self.policy.execute_steps)
        if new.sampler != self.params.sampler:
            check_sampler(new, self.policy.method)
        self.params = new
        self.get_logger().info(f"parameters now: nfe={new.nfe} sampler={new.sampler or 'default'} "
                               f"noise_scale={new.noise_scale} execute_steps={new.execute_steps or 'checkpoint'}")

    @staticmethod
    def _settings(p, policy, spec) -> TickSettings:
        replay = policy.method == "demo_replay"
        return TickSettings(
            nfe=p.nfe,
            sampler=p.sampler or None,
            noise_scale=None if replay else noise_scale_for(p, default_sampler(policy)),
            execute_steps=execute_steps_for(p, spec, policy.execute_steps),
            max_input_delay_s=p.max_input_delay_s,
        )

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._configure()
        except Exception as exc:  # a bad checkpoint/parameter must leave the node unconfigured, and say why
            self.get_logger().error(f"configure failed: {type(exc).__name__}: {exc}")
            self._release()
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def _configure(self) -> None:
        from tp_policy_node.data.resampler import Resampler
        from tp_policy_node.policy.policy import Policy  # torch loads here, not at import

        params = params_from_values(PolicyNodeParams, current_values(self, PolicyNodeParams))
        params.require_ckpt()
        device = resolve_device(params.device)
        if params.threads:
            import torch

            torch.set_num_threads(params.threads)
        cell = load_cell_spec(params.spec) if params.spec else None
        if params.replay_demo:
            self.policy = self._load_replay(params.replay_demo, cell)
        else:
            # With a cell spec given, a checkpoint that does not fit it is refused, naming the difference.
            self.policy = Policy.from_checkpoint(params.ckpt, device=device, expected_spec=cell,
                                                 backend=params.backend, threads=params.threads or None)
            fell_back = params.backend in ("auto", "int8") and self.policy.backend == "onnx"  # int8 unusable: say why
            (self.get_logger().warning if fell_back else self.get_logger().info)(
                f"backend {self.policy.backend} ({params.backend} asked)"
                + (f": {self.policy.backend_reason}" if self.policy.backend_reason else ""))
            check_sampler(params, self.policy.method)
        spec = self.policy.spec or cell
        if spec is None:
            raise ConfigError("spec", "the checkpoint carries no cell spec (trained on a Robomimic file): "
                              "give this cell's spec, e.g. -p spec:=cell_real")
        self.spec = spec
        execute_steps_for(params, spec, self.policy.execute_steps)

        defaults = topic_defaults(spec)
        topics = {}
        for name, default in defaults.items():
            topics[name] = self.declare_parameter(name, default).value
            self._topic_params.append(name)
        check_topics(topics)

        resampler = Resampler(spec)
        self.inputs = PolicyInputs(resampler)
        schedule = ReplanSchedule(params.replan, 1.0 / params.rate_hz, params.replan_lead_s or None)
        self.ticker = PolicyTicker(self.policy, self.inputs, clock=self._now_s, schedule=schedule)
        for topic, (kind, name) in input_routes(topics).items():
            self._subscribe(topic, kind, name)
        # Reliable and volatile: it matches the bridge's transient-local publisher and a bag player's volatile one.
        self._arbitration_sub = self.create_subscription(
            ArbitrationState, topics["topics.arbitration"], self._on_arbitration, reliable(10),
            callback_group=self._input_group)
        self._chunk_pub = self.create_lifecycle_publisher(ActionChunk, topics["topics.action_chunk"], reliable(10))
        self._status_pub = self.create_lifecycle_publisher(PolicyStatus, topics["topics.policy_status"], reliable(10))
        self.params = params
        self.throttle = WarningThrottle(params.warn_period_s)
        self.budget_throttle = WarningThrottle(params.warn_period_s)
        if params.warmup and not params.replay_demo:
            s = self._settings(params, self.policy, spec)
            out = self.policy.act(warmup_observation(spec), nfe=s.nfe, sampler=s.sampler, noise_scale=s.noise_scale)
            self.get_logger().info(f"warm-up inference: {out.latency_s * 1000:.1f} ms on {device}")
        inputs = ", ".join(f"{k.removeprefix('topics.')}={v}" for k, v in topics.items())
        self.get_logger().info(f"configured {params.ckpt or params.replay_demo} ({self.policy.method}, {spec.name}, "
                               f"replan {params.replan}); {inputs}")

    def _load_replay(self, source: str, cell):
        from tp_policy_node.evaluation.demo_replay import ReplayError, load_demo_replay

        try:
            replay, seed = load_demo_replay(source)
        except (ReplayError, OSError, ValueError) as exc:
            raise ConfigError("replay_demo", str(exc)) from None
        if cell is not None and replay.spec.mismatch(cell):
            raise ConfigError("replay_demo", f"the demo was recorded on cell spec {replay.spec.name!r}, not "
                              f"{cell.name!r}: " + "; ".join(replay.spec.mismatch(cell)))
        self.get_logger().info(f"replaying {source} (its scene: seed {seed}): its own rows as chunks from the "
                               "first tick after POLICY is requested")
        return replay

    def _on_arbitration(self, msg) -> None:
        ticker, policy = self.ticker, self.policy
        if ticker is None or ticker.schedule is None:
            return
        try:
            arb = msg_to_arbitration(msg)
        except MessageError as exc:
            self._report(f"arbitration state refused: {exc}", "arbitration")
            return
        ticker.schedule.on_arbitration(arb.mode, arb.requested_mode, arb.rejected_chunks)
        if arb.requested_mode == Mode.POLICY and hasattr(policy, "begin"):
            policy.begin()  # a demo replay starts from its first rows when POLICY is asked for

    def _subscribe(self, topic: str, kind: str, name: str) -> None:
        def receive_time() -> float:
            return self._now_s()

        if kind == "joint":
            def callback(msg, source=name, topic=topic):
                self._report(self.inputs.on_joint_state(source, msg, receive_time(), topic), source)
            sub = self.create_subscription(JointState, topic, callback, reliable(JOINT_QOS_DEPTH),
                                           callback_group=self._input_group)
        elif kind == "applied":
            def callback(msg, topic=topic):
                self._report(self.inputs.on_hand_command_applied(msg, receive_time(), topic), "hand_command_applied")
            sub = self.create_subscription(HandCommand, topic, callback, reliable(10), callback_group=self._input_group)
        else:
            msg_type = CompressedImage if topic.endswith("/compressed") else Image

            def callback(msg, camera=name, topic=topic):
                self._report(self.inputs.on_image(camera, msg, receive_time(), topic), f"camera {camera}")
            sub = self.create_subscription(msg_type, topic, callback, sensor_data(), callback_group=self._input_group)
        self._input_subs.append(sub)

    def _report(self, problem: str | None, key: str) -> None:
        if problem is not None:
            suffix = self.throttle.check("input " + key, self._now_s())
            if suffix is not None:
                self.get_logger().warning(problem + suffix)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        # Polled, not a timer at the rate: a tick runs as soon as a new grid tick's observation is complete
        # (serve/ticker.py TickTrigger), so its observation is as fresh as the evaluation's.
        self._trigger = TickTrigger(1.0 / self.params.rate_hz)
        self._timer = self.create_timer(1.0 / (self.params.rate_hz * POLLS_PER_TICK), self._poll,
                                        callback_group=self._tick_group)
        self.get_logger().info(f"active: ticking at {self.params.rate_hz} Hz, a chunk when due (replan "
                               f"{self.params.replan})")
        return super().on_activate(state)  # enables the lifecycle publisher

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        self.get_logger().info("inactive: no chunks are published")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _release(self) -> None:
        for sub in self._input_subs:
            self.destroy_subscription(sub)
        self._input_subs.clear()
        if self._arbitration_sub is not None:
            self.destroy_subscription(self._arbitration_sub)
            self._arbitration_sub = None
        for pub in (self._chunk_pub, self._status_pub):
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
        self._chunk_pub = self._status_pub = None
        for name in self._topic_params:
            if self.has_parameter(name):
                self.undeclare_parameter(name)
        self._topic_params.clear()
        self.params, self.policy, self.spec, self.inputs, self.ticker = None, None, None, None, None
        gc.collect()  # give the checkpoint's memory back before a new one is loaded

    # ------------------------------------------------------------------ the tick
    def _poll(self) -> None:
        inputs, trigger = self.inputs, self._trigger
        if inputs is None or trigger is None:
            return
        with inputs.lock:
            ready = inputs.resampler.ready_time_s()
        if trigger.due(self._now_s(), ready):
            self._tick()

    def _tick(self) -> None:
        # Local references: deactivate/cleanup run on the default group and may clear these mid-tick.
        ticker, publisher, status_pub = self.ticker, self._chunk_pub, self._status_pub
        params, policy, spec = self.params, self.policy, self.spec
        if None in (ticker, publisher, status_pub, params, policy, spec):
            return
        outcome = ticker.tick(self._settings(params, policy, spec))
        if outcome.chunk is not None:
            chunk = outcome.chunk
            msg = chunk_to_msg(self.factory, chunk)
            # latency up to the publish call, conversion included (ActionChunk.inference_latency_s)
            now = self._now_s()
            msg.inference_latency_s = max(chunk.inference_latency_s, now - chunk.stamp_s)
            publisher.publish(msg)
            ticker.delivered(chunk, now)
            self.throttle.clear()
            slow = tick_budget_problem(outcome.compute_s, outcome.encode_s, outcome.nfe, params.rate_hz)
            if slow is not None:
                suffix = self.budget_throttle.check("budget", self._now_s())
                if suffix is not None:
                    self.get_logger().warning(slow + suffix)
        elif outcome.problem is not None:
            suffix = self.throttle.check(outcome.key, self._now_s())
            if suffix is not None:
                self.get_logger().warning(f"no chunk: {outcome.problem}{suffix}")
        status_pub.publish(policy_status_to_msg(self.factory, ticker.status(outcome, self._now_s())))


def make_node(**kwargs) -> PolicyNode:
    node = PolicyNode(**kwargs)
    params = params_from_values(PolicyNodeParams, current_values(node, PolicyNodeParams))
    if params.autostart:
        if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            node.get_logger().error("autostart: configure failed; the node stays unconfigured (see above)")
        elif node.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            node.get_logger().error("autostart: activate failed")
    return node


def main(args=None) -> None:
    # One thread per callback group (inputs, tick) plus one for lifecycle and parameter services.
    exit_with(run_node(make_node, args=args, threads=3, name="policy"))


if __name__ == "__main__":
    main()


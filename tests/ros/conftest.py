"""Tests in this folder run the real rclpy nodes: they need a sourced ROS 2 Jazzy and the built workspace.

    source /opt/ros/jazzy/setup.bash && source ros2_ws/install/setup.bash && pytest tests/ros -ra

Each test module starts with `pytest.importorskip("rclpy", reason=...)`, so without ROS every module is
reported as skipped with that reason (also when this folder is run on its own). The fixtures give every
test its own rclpy context and a DDS domain of its own on localhost, spun by a MultiThreadedExecutor on a
background thread, like the nodes' own `main()`.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time

import pytest

ROS_REASON = "rclpy is not installed: these tests need a sourced ROS 2 Jazzy (source /opt/ros/jazzy/setup.bash)"


@pytest.fixture(scope="session", autouse=True)
def _isolated_dds():
    """Keep the tests' DDS traffic on this machine and off the lab's domain."""
    os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    yield


@pytest.fixture()
def ros_context():
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


class Spinner:
    """A MultiThreadedExecutor spinning on a thread; nodes are added and removed while it runs."""

    def __init__(self, context):
        from rclpy.executors import MultiThreadedExecutor

        self.context = context
        self.executor = MultiThreadedExecutor(num_threads=4, context=context)
        self.nodes = []
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        from rclpy.executors import ExternalShutdownException

        try:
            self.executor.spin()
        except ExternalShutdownException:
            pass

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def close(self):
        self.executor.shutdown(timeout_sec=5.0)
        for node in reversed(self.nodes):
            node.destroy_node()
        self.thread.join(5.0)


@pytest.fixture()
def spinner(ros_context):
    s = Spinner(ros_context)
    yield s
    s.close()


@pytest.fixture()
def waiter(wait_until):
    """The suite's poll-until helper (tests/conftest.py), polling every 20 ms as these tests always did."""
    return lambda predicate, timeout_s=10.0, period_s=0.02: wait_until(predicate, timeout_s, period_s)


def write_tiny_checkpoint(path, spec, seed: int = 0, trunk: str = "resnet18"):
    """A real checkpoint (safetensors + JSON) of an untrained small Temporal Policy for `spec`; `trunk="conv"`: the
    cpu preset's camera encoder (shallow keypoint trunk on the spec's policy images as stored, no resize or crop),
    the one the cameras-only main job trains."""
    import dataclasses

    import numpy as np
    import torch

    from tp_policy_node.checkpoint import write_checkpoint
    from tp_policy_node.data.layout import DataLayout
    from tp_policy_node.data.normalizer import Normalizer
    from tp_policy_node.policy.config import EncoderConfig, UNetConfig, preset
    from tp_policy_node.policy.model import PolicyModel

    torch.manual_seed(seed)
    cfg = dataclasses.replace(
        preset("cpu"),
        network="unet",
        unet=UNetConfig(down_dims=(16, 32), kernel_size=5, n_groups=8, time_embed_dim=16),
        encoder=(EncoderConfig(width=8, stages=2, num_keypoints=8, feature_dim=16, resize=(32, 32), crop=(28, 28))
                 if trunk == "resnet18" else
                 EncoderConfig(trunk="conv", conv_channels=(8, 8), conv_strides=(2, 1), num_keypoints=8,
                               feature_dim=16, resize=None, crop=None, shift_px=2)),
    )
    layout = DataLayout.from_spec(spec)
    model = PolicyModel(cfg, layout)
    rng = np.random.default_rng(seed)
    meta = {
        "method": model.method.to_dict(),
        "policy_config": cfg.to_dict(),
        "layout": layout.to_dict(),
        "cell_spec": spec.to_dict(),
        "normalizers": {
            "state": Normalizer.fit(rng.normal(size=(256, layout.state_dim)) * 0.3, names=layout.state_names).to_dict(),
            "low_dim": Normalizer.fit(rng.normal(size=(256, layout.low_dim_dim))).to_dict(),
        },
        "weights": {"kind": "raw"},
    }
    return write_checkpoint(path, meta, model.state_dict())


class BagPlayer:
    """Publishes a recorded bag from a probe node at its recorded pace, with its log time on /clock."""

    def __init__(self, node, bag, qos_for):
        from rclpy.serialization import deserialize_message
        from rosgraph_msgs.msg import Clock

        from tp_policy_node.data.bag_reader import BagSource
        from tp_wam_bridge.nodes.ros_factory import RclpyFactory

        factory = RclpyFactory()
        self.messages = []  # (log_s, topic, rclpy message)
        with BagSource(bag) as src:
            types = {t: info.msgtype for t, info in src.topics.items()}
            for raw in src.messages():
                cls = factory.message_class(types[raw.topic])
                self.messages.append((raw.log_time_ns * 1e-9, raw.topic, deserialize_message(bytes(raw.data), cls)))
        self.publishers = {t: node.create_publisher(factory.message_class(m), t, qos_for(t)) for t, m in types.items()}
        self.clock_pub = node.create_publisher(Clock, "/clock", 10)
        self.node = node
        self.clock_cls = Clock

    def _clock(self, t_s):
        from builtin_interfaces.msg import Time

        sec, nsec = divmod(int(round(t_s * 1e9)), 1_000_000_000)
        self.clock_pub.publish(self.clock_cls(clock=Time(sec=sec, nanosec=nsec)))

    def play_lockstep(self, delivered, topics, start_s=None, stop_s=None, step_s=0.05, timeout_s=20.0,
                      settle=None):
        """Sim time: publish `step_s` of log time at once, then advance /clock to its end only once the reader
        has taken every message of it (`delivered()`: how many messages of `topics` it got so far; None for a
        reader in another process: then `settle` must wait for what it shows, e.g. its chunk). No message
        is lost to a full queue however busy the machine is, and the reader's clock never runs ahead of its
        inputs; `settle(prev_s, clock_s)` (optional) then waits for what the reader does at that clock.
        Returns the number of messages published to `topics`."""
        msgs = [m for m in self.messages if (start_s is None or m[0] >= start_s) and (stop_s is None or m[0] < stop_s)]
        if not msgs:
            return 0
        sent = 0 if delivered is None else delivered()
        t = msgs[0][0] if step_s is None else math.floor(msgs[0][0] / step_s + 1e-9) * step_s
        i = 0
        while i < len(msgs):
            end = t + step_s
            while i < len(msgs) and msgs[i][0] < end:
                log_s, topic, msg = msgs[i]
                self.publishers[topic].publish(msg)
                sent += topic in topics
                i += 1
            deadline = time.monotonic() + timeout_s
            while delivered is not None and delivered() < sent:
                assert time.monotonic() < deadline, f"the reader took {delivered()} of {sent} messages"
                time.sleep(0.002)
            if delivered is None:
                time.sleep(0.05)  # a reader in another process: give it a moment to take the batch
            self._clock(end)
            if settle is not None:
                settle(t, end)
            t = end
        return sent

    def play(self, start_s=None, stop_s=None, on_time=None, rate=1.0):
        """Publish messages with log times in [start_s, stop_s), pacing by the wall clock at `rate`."""
        msgs = [m for m in self.messages if (start_s is None or m[0] >= start_s) and (stop_s is None or m[0] < stop_s)]
        if not msgs:
            return
        wall0, log0 = time.monotonic(), msgs[0][0]
        for log_s, topic, msg in msgs:
            delay = (log_s - log0) / rate - (time.monotonic() - wall0)
            if delay > 0:
                time.sleep(delay)
            self._clock(log_s)
            self.publishers[topic].publish(msg)
            if on_time is not None:
                on_time(log_s)


@pytest.fixture(scope="session")
def tiny_checkpoint():
    """write_tiny_checkpoint(path, spec) -> checkpoint dir."""
    return write_tiny_checkpoint


@pytest.fixture(scope="session")
def bag_player():
    """BagPlayer(node, bag, qos_for): republishes a bag at its recorded pace with /clock."""
    return BagPlayer


class RosProcess:
    """A ROS executable or CLI started like a user would (`ros2 run ...`, `ros2 launch ...`), in its own process
    group, its output in a log file; `stop()` sends SIGINT to the group (Ctrl-C) and escalates only if needed."""

    def __init__(self, cmd, log_path, env=None):
        import subprocess

        self.cmd = [str(c) for c in cmd]
        self.log_path = log_path
        self._log = open(log_path, "wb")
        from tp_policy_node.evaluation.over_ros import default_sigint

        # default_sigint: under a CI runner or `nohup ... &` the tests inherit SIGINT ignored, and Ctrl-C would
        # reach no process of the launch
        self.proc = subprocess.Popen(self.cmd, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     start_new_session=True, env=env, preexec_fn=default_sigint)
        self.pid = self.proc.pid

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return open(self.log_path, "rb").read().decode(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig) -> None:
        import os

        try:
            os.killpg(self.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, timeout_s: float = 20.0) -> int:
        """Ctrl-C to the whole group; returns the exit code (SIGKILL after `timeout_s`, then raises)."""
        import signal
        import subprocess

        if self.alive():
            self.signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self._dump_stacks()
            self.signal(signal.SIGKILL)
            self.proc.wait(10)
            name = " ".join(self.cmd[:4])
            raise AssertionError(f"{name} ignored Ctrl-C for {timeout_s} s:\n{self.output()[-3000:]}") from None
        finally:
            self._log.close()

    def _dump_stacks(self) -> None:
        """Before the SIGKILL of a process that ignored Ctrl-C: SIGUSR1 to the node under `ros2 run` (or to the
        process itself), whose run_node printed every thread's stack on it (faulthandler), so the failure
        shows where it hung."""
        import os
        import signal
        import time

        import psutil

        try:
            targets = [c.pid for c in psutil.Process(self.pid).children(recursive=True)] or [self.pid]
        except psutil.Error:
            return
        for pid in targets:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGUSR1)
        time.sleep(2.0)

    def group_alive(self) -> list[int]:
        """Pids still in this process group (what a launch must not leave behind)."""
        import psutil

        left = []
        for p in psutil.process_iter(["pid"]):
            try:
                if os.getpgid(p.pid) == self.pid:
                    left.append(p.pid)
            except (ProcessLookupError, psutil.Error, OSError):
                continue
        return left


@pytest.fixture()
def ros_process(tmp_path):
    """ros_process(cmd, name) -> RosProcess; every one still running is stopped (Ctrl-C) at teardown."""
    import signal

    started = []

    def start(cmd, name):
        p = RosProcess(cmd, tmp_path / f"{name}.log")
        started.append(p)
        return p

    yield start
    for p in reversed(started):
        if p.alive():
            try:
                p.stop(15.0)
            except AssertionError:
                pass
        p.signal(signal.SIGKILL)  # nothing of the group may outlive the test


def ros2(*args, timeout_s: float = 60.0):
    """Run a `ros2` CLI command to completion (no daemon: nothing is left running); returns CompletedProcess."""
    import subprocess

    return subprocess.run(["ros2", *map(str, args)], capture_output=True, text=True, timeout=timeout_s,
                          stdin=subprocess.DEVNULL)


@pytest.fixture(scope="session")
def ros2_cli():
    """ros2(*args, timeout_s=60) -> CompletedProcess: a `ros2` CLI call without the daemon."""
    return ros2

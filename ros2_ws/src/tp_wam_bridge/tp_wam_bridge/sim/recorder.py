"""Record a lockstep run into a real ROS 2 bag, on the cell spec's topics, as `ros2 bag record` would.

`BagRecorder` is a `RunObserver`: every stream the runner hands it becomes a message with its header stamp
set to the sim time of the measurement, written with that same time as the bag's receive time (a recorder
on the same machine with zero latency). Topics, message types and QoS follow the architecture table:

| topic (cell spec)              | type                           | QoS             | rate            |
|--------------------------------|--------------------------------|-----------------|-----------------|
| follower.topic, leader.topic   | sensor_msgs/JointState         | default         | control rate    |
| hand.state.topic               | sensor_msgs/JointState         | default         | hand state rate |
| hand.applied_topic             | tp_msgs/HandCommand            | default         | applied rate    |
| cameras[].topic                | sensor_msgs/Image or           | sensor_data     | camera fps      |
|                                | sensor_msgs/CompressedImage    |                 |                 |
| topics.arbitration             | tp_msgs/ArbitrationState       | transient_local | 10 Hz + changes |
| scene.topic (if the spec has)  | sensor_msgs/JointState         | default         | scene rate      |

The scene stream is the simulator's true scene state (sim.scene_state, privileged: no real cell has it);
`position` holds the values of the spec's `scene.joints`.

JointState effort carries the applied motor torque of each arm.
"""

from __future__ import annotations

import multiprocessing as mp
import time

import numpy as np

from tp_wam_bridge.cell_io import CellState, HandState
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.msgs import convert as cv
from tp_wam_bridge.msgs.bags import BagWriter
from tp_wam_bridge.sim.config import SimCellConfig
from tp_wam_bridge.sim.lockstep import RunObserver
from tp_wam_bridge.sim.render import CellRenderer, RenderSnapshot
from tp_wam_bridge.sim.scene_state import SceneState

JOINT_STATE = "sensor_msgs/msg/JointState"


def bag_custom_data(sim_config: SimCellConfig) -> dict[str, str]:
    """What a demo bag's metadata says about the simulated cell: its task (tp_policy_node.data.task reads it)."""
    return {"tp.task": sim_config.task}


def demo_topics(spec: CellSpec) -> dict[str, tuple[str, str]]:
    """topic -> (message type, QoS profile name) of a demo bag."""
    topics = {
        spec.follower.topic: (JOINT_STATE, "default"),
        spec.leader.topic: (JOINT_STATE, "default"),
        spec.hand.state.topic: (JOINT_STATE, "default"),
        spec.hand.applied_topic: ("tp_msgs/msg/HandCommand", "default"),
        spec.topics.arbitration: ("tp_msgs/msg/ArbitrationState", "transient_local"),
    }
    if spec.scene is not None:
        topics[spec.scene.topic] = (JOINT_STATE, "default")
    for cam in spec.cameras:
        kind = "sensor_msgs/msg/Image" if cam.transport == "raw" else "sensor_msgs/msg/CompressedImage"
        topics[cam.topic] = (kind, "sensor_data")
    return topics


class RecordSink:
    """Turns the cell's streams into messages on a BagWriter (the part of recording that needs no sim)."""

    def __init__(self, bag: BagWriter, spec: CellSpec, renderer: CellRenderer | None = None, jpeg_quality: int = 90):
        self.bag, self.spec, self.renderer = bag, spec, renderer
        self.factory = cv.RosbagsFactory(bag.typestore)
        self.jpeg_quality = int(jpeg_quality)
        for topic, (msgtype, qos) in demo_topics(spec).items():
            bag.add_topic(topic, msgtype, qos)
        self._cameras = {c.name: c for c in spec.cameras}

    @staticmethod
    def _ns(t_s: float) -> int:
        return int(round(t_s * 1e9))

    def joint_states(self, t_s: float, follower: tuple, leader: tuple) -> None:
        """follower/leader: (q, dq, tau) arrays in cell spec order."""
        t_ns = self._ns(t_s)
        for topic, names, (q, dq, tau) in ((self.spec.follower.topic, self.spec.follower.joints, follower),
                                           (self.spec.leader.topic, self.spec.leader.joints, leader)):
            msg = cv.arrays_to_joint_state(self.factory, t_s, names, q, dq, tau, stamp_ns=t_ns)
            self.bag.write(topic, t_ns, msg)

    def hand_state(self, t_s: float, q: np.ndarray, dq: np.ndarray) -> None:
        t_ns = self._ns(t_s)
        msg = cv.arrays_to_joint_state(self.factory, t_s, self.spec.hand.state.joints, q, dq, stamp_ns=t_ns)
        self.bag.write(self.spec.hand.state.topic, t_ns, msg)

    def scene_state(self, t_s: float, values: np.ndarray) -> None:
        t_ns = self._ns(t_s)
        msg = cv.arrays_to_joint_state(self.factory, t_s, self.spec.scene.joints, values, stamp_ns=t_ns)
        self.bag.write(self.spec.scene.topic, t_ns, msg)

    def hand_applied(self, command: cv.HandCommandData) -> None:
        t_ns = self._ns(command.stamp_s)
        self.bag.write(self.spec.hand.applied_topic, t_ns, cv.hand_command_to_msg(self.factory, command, stamp_ns=t_ns))

    def image(self, camera: str, t_s: float, rgb: np.ndarray) -> None:
        cam = self._cameras[camera]
        t_ns = self._ns(t_s)
        frame = f"{camera}_camera_optical_frame"
        if cam.transport == "raw":
            msg = cv.rgb_to_image(self.factory, t_s, rgb, "rgb8", frame_id=frame, stamp_ns=t_ns)
        else:
            msg = cv.rgb_to_compressed(self.factory, t_s, rgb, "jpeg", self.jpeg_quality, frame_id=frame,
                                       stamp_ns=t_ns)
        self.bag.write(cam.topic, t_ns, msg)

    def frame(self, cameras: list[str], t_s: float, snapshot: RenderSnapshot) -> None:
        for name in cameras:
            self.image(name, t_s, self.renderer.render(name, snapshot))

    def arbitration(self, arbitration: cv.ArbitrationData) -> None:
        t_ns = self._ns(arbitration.stamp_s)
        self.bag.write(self.spec.topics.arbitration, t_ns, cv.arbitration_to_msg(self.factory, arbitration))


class BagRecorder(RunObserver):
    """Records in the simulating process (images rendered by the runner: `render_images=True`)."""

    def __init__(self, bag: BagWriter, spec: CellSpec, jpeg_quality: int = 90):
        self.sink = RecordSink(bag, spec, jpeg_quality=jpeg_quality)

    def on_joint_states(self, state: CellState) -> None:
        f, lead = state.follower, state.leader
        self.sink.joint_states(state.t_s, (f.q_rad, f.dq_rad_s, f.tau_nm), (lead.q_rad, lead.dq_rad_s, lead.tau_nm))

    def on_hand_state(self, hand: HandState) -> None:
        self.sink.hand_state(hand.stamp_s, hand.q_rad, hand.dq_rad_s)

    def on_scene_state(self, scene: SceneState) -> None:
        self.sink.scene_state(scene.stamp_s, scene.values)

    def on_hand_command_applied(self, command: cv.HandCommandData) -> None:
        self.sink.hand_applied(command)

    def on_image(self, camera: str, t_s: float, rgb: np.ndarray) -> None:
        self.sink.image(camera, t_s, rgb)

    def on_arbitration(self, arbitration: cv.ArbitrationData) -> None:
        self.sink.arbitration(arbitration)


class PipelinedBagRecorder(RunObserver):
    """Records in a second process: rendering, message building and bag writing run beside the simulation.

    The simulating process only buffers the streams (and what each due frame would show) and sends them in
    batches through a pipe; a full pipe makes the simulation wait, so nothing is dropped. `close()` returns
    when the bag is complete; `abort()` leaves nothing behind. Same bag as `BagRecorder`, about twice the
    speed on two cores.
    """

    wants_snapshots = True

    def __init__(self, bag_path, spec: CellSpec, sim_config: SimCellConfig, storage: str = "mcap",
                 batch_steps: int = 100, jpeg_quality: int = 90):
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_recorder_main, args=(child, str(bag_path), spec, sim_config, storage,
                                                              jpeg_quality), name="demo-recorder")
        self._proc.start()
        child.close()
        self.wants_snapshots = bool(spec.cameras)  # a spec without cameras: nothing to render
        self._events: list[tuple] = []
        self._batch_steps = int(batch_steps)
        self._steps = 0
        self._closed = False
        self.cpu_s = 0.0  # the recorder process's CPU time, known after close()

    def _push(self, event: tuple) -> None:
        self._events.append(event)

    def _flush(self) -> None:
        if self._events:
            self._conn.send(self._events)
            self._events = []

    def on_joint_states(self, state: CellState) -> None:
        f, lead = state.follower, state.leader
        self._push(("joints", state.t_s, (f.q_rad, f.dq_rad_s, f.tau_nm), (lead.q_rad, lead.dq_rad_s, lead.tau_nm)))
        self._steps += 1
        if self._steps % self._batch_steps == 0:
            self._flush()

    def on_hand_state(self, hand: HandState) -> None:
        self._push(("hand", hand.stamp_s, hand.q_rad, hand.dq_rad_s))

    def on_scene_state(self, scene: SceneState) -> None:
        self._push(("scene", scene.stamp_s, scene.values))

    def on_hand_command_applied(self, command: cv.HandCommandData) -> None:
        self._push(("applied", command))

    def on_frame(self, cameras: list[str], t_s: float, snapshot: RenderSnapshot) -> None:
        self._push(("frame", list(cameras), t_s, snapshot))

    def on_arbitration(self, arbitration: cv.ArbitrationData) -> None:
        self._push(("arb", arbitration))

    def close(self) -> dict:
        """Finish the bag; returns the per-topic message counts."""
        reply = self._finish("close")
        self.cpu_s = float(reply.get("cpu_s", 0.0))
        return reply.get("counts", {})

    def abort(self) -> None:
        if not self._closed:
            self._finish("abort")

    def _finish(self, how: str) -> dict:
        self._closed = True
        try:
            self._flush()
            self._conn.send(how)
            reply = self._conn.recv()
        except (EOFError, BrokenPipeError, OSError) as exc:
            reply = {"error": f"the recorder process died: {exc}"}
        finally:
            self._proc.join(timeout=30)
            self._conn.close()
        if "error" in reply:
            raise RuntimeError(reply["error"])
        return reply


def _recorder_main(conn, bag_path: str, spec: CellSpec, sim_config: SimCellConfig, storage: str,
                   jpeg_quality: int) -> None:
    bag = None
    try:
        bag = BagWriter(bag_path, storage=storage, custom_data=bag_custom_data(sim_config))
        renderer = (CellRenderer(spec.cameras, sim_config.render, sim_config.scene, sim_config.hand_geometry)
                    if spec.cameras else None)
        sink = RecordSink(bag, spec, renderer, jpeg_quality)
        handlers = {
            "joints": sink.joint_states,
            "hand": sink.hand_state,
            "scene": sink.scene_state,
            "applied": sink.hand_applied,
            "frame": sink.frame,
            "arb": sink.arbitration,
        }
        while True:
            item = conn.recv()
            if item == "close":
                bag.close()
                conn.send({"counts": dict(bag.counts), "cpu_s": time.process_time()})
                return
            if item == "abort":
                bag.abort()
                conn.send({"counts": {}})
                return
            for event in item:
                handlers[event[0]](*event[1:])
    except EOFError:
        if bag is not None:
            bag.abort()
    except BaseException as exc:  # report to the simulating process instead of dying silently
        if bag is not None:
            bag.abort()
        try:
            conn.send({"error": f"recorder failed: {type(exc).__name__}: {exc}"})
        except OSError:
            pass

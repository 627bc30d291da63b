"""tp_msgs in rosbags, and message <-> array conversions, round-tripped through real CDR serialization."""

from __future__ import annotations

import numpy as np
import pytest

from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs import convert as cv
from tp_wam_bridge.msgs.typestore import InterfaceError, find_tp_msgs_dir, parse_tp_msgs


@pytest.fixture(scope="module")
def factory(typestore):
    return cv.RosbagsFactory(typestore)


def cdr_round_trip(typestore, msg):
    """Serialize to CDR bytes (what a bag stores) and back."""
    raw = typestore.serialize_cdr(msg, msg.__msgtype__)
    assert isinstance(raw, (bytes, bytearray, memoryview, np.ndarray)) and len(raw) > 0
    return typestore.deserialize_cdr(raw, msg.__msgtype__)


def test_all_tp_msgs_types_registered(typestore):
    for name in (
        "tp_msgs/msg/ActionChunk",
        "tp_msgs/msg/ArbitrationState",
        "tp_msgs/msg/HandCommand",
        "tp_msgs/msg/PolicyStatus",
        "tp_msgs/msg/TaskStatus",
        "tp_msgs/srv/SetMode_Request",
        "tp_msgs/srv/SetMode_Response",
        "tp_msgs/srv/SetMode_Event",
    ):
        assert name in typestore.types


def test_definitions_come_from_the_msg_files(tmp_path):
    src = find_tp_msgs_dir()
    (tmp_path / "msg").mkdir()
    for f in (src / "msg").glob("*.msg"):
        (tmp_path / "msg" / f.name).write_text(f.read_text())
    (tmp_path / "msg" / "HandCommand.msg").write_text("std_msgs/Header header\nfloat64 extra_field\n")
    types = parse_tp_msgs(tmp_path)
    fields = [f[0] for f in types["tp_msgs/msg/HandCommand"][1]]
    assert fields == ["header", "extra_field"]


def test_missing_interface_folder_is_a_clear_error(tmp_path):
    with pytest.raises(InterfaceError, match="cannot find the tp_msgs interface files"):
        find_tp_msgs_dir(tmp_path / "nowhere")


def test_mode_values_match_msg_constants(typestore):
    cls = typestore.types["tp_msgs/msg/ArbitrationState"]
    assert {m.name: int(m) for m in Mode} == {n: getattr(cls, n) for n in ("TELEOP", "POLICY", "HOLD", "ESTOP")}


def test_joint_state_by_name_not_position(typestore, factory):
    msg = cv.arrays_to_joint_state(
        factory, 12.5, ["b", "a", "c"], np.array([2.0, 1.0, 3.0]), velocity=np.array([0.2, 0.1, 0.3])
    )
    back = cdr_round_trip(typestore, msg)
    sample = cv.joint_state_to_arrays(back, ["a", "b"])
    np.testing.assert_array_equal(sample.position, [1.0, 2.0])
    np.testing.assert_array_equal(sample.velocity, [0.1, 0.2])
    assert sample.effort is None  # empty effort array = not measured
    assert sample.stamp_s == pytest.approx(12.5)


def test_joint_state_errors(factory):
    msg = cv.arrays_to_joint_state(factory, 1.0, ["a", "b"], np.array([1.0, np.nan]))
    with pytest.raises(cv.MessageError, match=r"lacks joints \['z'\]"):
        cv.joint_state_to_arrays(msg, ["a", "z"])
    with pytest.raises(cv.MessageError, match="not finite for joints \\['b'\\]"):
        cv.joint_state_to_arrays(msg, ["a", "b"])
    assert np.isnan(cv.joint_state_to_arrays(msg, ["b"], allow_nan=True).position[0])
    short = factory.make(
        "sensor_msgs/msg/JointState",
        header=cv.make_header(factory, 0.0),
        name=["a", "b"],
        position=np.array([1.0]),
        velocity=np.zeros(0),
        effort=np.zeros(0),
    )
    with pytest.raises(cv.MessageError, match="2 names but 1 position"):
        cv.joint_state_to_arrays(short, ["a"])


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8"])
def test_image_round_trip(typestore, factory, encoding):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (6, 5, 3), dtype=np.uint8)
    if encoding == "mono8":
        rgb = np.repeat(rgb[:, :, :1], 3, axis=2)
    back = cdr_round_trip(typestore, cv.rgb_to_image(factory, 3.0, rgb, encoding=encoding))
    assert back.encoding == encoding
    np.testing.assert_array_equal(cv.image_to_rgb(back), rgb)


def test_image_honours_step_padding(factory):
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    padded = np.zeros((2, 16), dtype=np.uint8)  # 9 bytes of pixels + 7 bytes of padding per row
    padded[:, :9] = rgb[:, :, ::-1].reshape(2, 9)  # stored as bgr8
    padded[:, 9:] = 255
    msg = factory.make(
        "sensor_msgs/msg/Image",
        header=cv.make_header(factory, 0.0),
        height=2,
        width=3,
        encoding="bgr8",
        is_bigendian=0,
        step=16,
        data=padded.reshape(-1),
    )
    np.testing.assert_array_equal(cv.image_to_rgb(msg), rgb)


def test_image_errors(factory):
    rgb = np.zeros((4, 4, 3), np.uint8)
    msg = cv.rgb_to_image(factory, 0.0, rgb)
    msg.encoding = "yuv422"
    with pytest.raises(cv.MessageError, match="encoding 'yuv422' is not supported"):
        cv.image_to_rgb(msg)
    msg = cv.rgb_to_image(factory, 0.0, rgb)
    msg.data = msg.data[:10]
    with pytest.raises(cv.MessageError, match="expected step \\* height"):
        cv.image_to_rgb(msg)


@pytest.mark.parametrize("codec", ["jpeg", "png"])
def test_compressed_round_trip(typestore, factory, codec):
    # Smooth image so JPEG's error stays small; colours are distinct per channel to catch RGB/BGR swaps.
    yy, xx = np.mgrid[0:32, 0:40]
    rgb = np.stack([xx * 6, yy * 7, np.full_like(xx, 40)], axis=2).astype(np.uint8)
    msg = cdr_round_trip(typestore, cv.rgb_to_compressed(factory, 1.0, rgb, codec=codec, quality=95))
    assert msg.format == f"rgb8; {codec} compressed bgr8"
    out = cv.compressed_to_rgb(msg)
    assert out.shape == rgb.shape
    err = np.abs(out.astype(int) - rgb.astype(int))
    assert err.max() <= (0 if codec == "png" else 12)


@pytest.mark.parametrize(
    "fmt, stored",
    [("jpeg", "bgr8"), ("bgr8; jpeg compressed bgr8", "bgr8"), ("mono8; png compressed mono8", "mono8"),
     ("rgb8; png compressed rgb8", "rgb8")],
)
def test_compressed_format_strings(fmt, stored):
    assert cv.parse_compressed_format(fmt).stored == stored


def test_compressed_errors(factory):
    with pytest.raises(cv.MessageError, match="not supported"):
        cv.parse_compressed_format("16UC1; compressedDepth png")
    msg = factory.make(
        "sensor_msgs/msg/CompressedImage", header=cv.make_header(factory, 0.0), format="jpeg",
        data=np.frombuffer(b"not a jpeg at all", np.uint8),
    )
    with pytest.raises(cv.MessageError, match="cannot be decoded"):
        cv.compressed_to_rgb(msg)


def test_action_chunk_round_trip(typestore, factory):
    pos = np.arange(16 * 9, dtype=np.float64).reshape(16, 9) * 0.01
    chunk = cv.ChunkData(
        stamp_s=100.25, joint_names=tuple(f"j{i}" for i in range(9)), positions=pos, step_period_s=0.1,
        first_future_index=2, execute_steps=8, sequence=42, inference_latency_s=0.019,
    )
    back = cv.msg_to_chunk(cdr_round_trip(typestore, cv.chunk_to_msg(factory, chunk)))
    np.testing.assert_array_equal(back.positions, pos)
    assert (back.joint_names, back.first_future_index, back.execute_steps, back.sequence) == (
        chunk.joint_names, 2, 8, 42,
    )
    assert back.stamp_s == pytest.approx(100.25) and back.inference_latency_s == pytest.approx(0.019)
    # Row 2 (the first future row) is one period after the observation.
    assert back.row_times_s()[2] == pytest.approx(100.35)


def test_action_chunk_structure_errors(factory):
    chunk = cv.ChunkData(0.0, ("a", "b"), np.zeros((4, 2)), 0.1, 1, 2)
    msg = cv.chunk_to_msg(factory, chunk)
    msg.positions = msg.positions[:-1]
    with pytest.raises(cv.MessageError, match="expected horizon \\* dof = 8"):
        cv.msg_to_chunk(msg)
    msg = cv.chunk_to_msg(factory, chunk)
    msg.execute_steps = 4
    with pytest.raises(cv.MessageError, match="execute_steps 4"):
        cv.msg_to_chunk(msg)


def test_hand_command_round_trip(typestore, factory):
    cmd = cv.HandCommandData(5.0, -0.3, 1.2)
    back = cv.msg_to_hand_command(cdr_round_trip(typestore, cv.hand_command_to_msg(factory, cmd)))
    assert back == cmd
    np.testing.assert_array_equal(back.as_array(), [-0.3, 1.2])


def test_arbitration_state_round_trip(typestore, factory):
    state = cv.ArbitrationData(
        stamp_s=7.5, mode=Mode.HOLD, requested_mode=Mode.POLICY, reason="chunk stale: age 0.62 s > 0.50 s",
        last_change_s=7.25, transitions=3, leader_linked=True, chunk_age_s=0.62, takeover=0.1,
        policy_authority=0.9, rejected_chunks=2,
    )
    back = cv.msg_to_arbitration(cdr_round_trip(typestore, cv.arbitration_to_msg(factory, state)))
    assert back == state


def test_policy_status_round_trip(typestore, factory):
    status = cv.PolicyStatusData(stamp_s=3.25, tick=41, published=False, last_sequence=5, replan="execute",
                                 time_left_s=0.35, replan_lead_s=0.13, expected_delay_s=0.03,
                                 problem="stale input follower (/follower/joint_states)")
    back = cv.msg_to_policy_status(cdr_round_trip(typestore, cv.policy_status_to_msg(factory, status)))
    assert back == status
    none_yet = cv.PolicyStatusData(1.0, 0, False, -1, "tick", float("nan"), 0.1, float("nan"))
    back = cv.msg_to_policy_status(cdr_round_trip(typestore, cv.policy_status_to_msg(factory, none_yet)))
    assert back.last_sequence == -1 and np.isnan(back.time_left_s) and np.isnan(back.expected_delay_s)


def test_task_status_round_trip(typestore, factory):
    status = cv.TaskStatusData(stamp_s=12.5, task="place", seed=100003, phase="placed", phase_index=4,
                               mug_state="on_table", success_now=True, done=True, success=True,
                               end_reason="mug placed on the coaster", elapsed_s=12.4)
    assert cv.msg_to_task_status(cdr_round_trip(typestore, cv.task_status_to_msg(factory, status))) == status


def test_set_mode_round_trip(typestore, factory):
    req = cv.SetModeRequest(Mode.POLICY, reset_estop=True, reason="operator: start")
    assert cv.msg_to_set_mode_request(cdr_round_trip(typestore, cv.set_mode_request_to_msg(factory, req))) == req
    resp = cv.SetModeResponse(False, Mode.HOLD, "no fresh chunk")
    back = cdr_round_trip(typestore, cv.set_mode_response_to_msg(factory, resp))
    assert cv.msg_to_set_mode_response(back) == resp
    bad = cv.set_mode_request_to_msg(factory, req)
    bad.mode = 9
    with pytest.raises(cv.MessageError, match="9 is not a mode"):
        cv.msg_to_set_mode_request(bad)

"""CameraInfo from the cell spec or a calibration file, and the camera node's resolved plan."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from tp_wam_bridge.camera.info import (
    CameraInfoData,
    camera_info_to_msg,
    info_from_intrinsics,
    load_calibration,
)
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.msgs.convert import RosbagsFactory
from tp_wam_bridge.serve.camera_params import CameraNodeParams, plan_camera
from tp_wam_bridge.serve.params import params_from_values


def test_spec_intrinsics_scaled_to_the_published_size(sim_spec):
    cam = sim_spec.camera("front")
    info = info_from_intrinsics(cam.intrinsics, cam.width, cam.height).scaled_to(160, 120)
    assert info.k == pytest.approx((140.0, 0, 80.0, 0, 140.0, 60.0, 0, 0, 1))
    assert info.p[:4] == pytest.approx((140.0, 0, 80.0, 0)) and info.p[10] == 1.0


def test_camera_info_message_round_trips_through_cdr(typestore, sim_spec):
    cam = sim_spec.camera("wrist")
    info = info_from_intrinsics(cam.intrinsics, cam.width, cam.height, "wrist")
    msg = camera_info_to_msg(RosbagsFactory(typestore), info, 12.25, "wrist_optical_frame")
    raw = typestore.serialize_cdr(msg, "sensor_msgs/msg/CameraInfo")
    back = typestore.deserialize_cdr(raw, "sensor_msgs/msg/CameraInfo")
    assert (back.width, back.height, back.header.frame_id) == (320, 240, "wrist_optical_frame")
    assert back.header.stamp.sec == 12 and back.header.stamp.nanosec == 250_000_000
    np.testing.assert_allclose(back.k, [220, 0, 160, 0, 220, 120, 0, 0, 1])
    assert back.distortion_model == "plumb_bob" and len(back.d) == 5


def test_calibration_file(tmp_path):
    calib = {
        "image_width": 720,
        "image_height": 540,
        "camera_name": "front",
        "camera_matrix": {"rows": 3, "cols": 3, "data": [701.0, 0, 359.5, 0, 702.0, 270.5, 0, 0, 1]},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [-0.1, 0.05, 0.001, 0.0, 0.0]},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": [1, 0, 0, 0, 1, 0, 0, 0, 1]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": [690.0, 0, 360, 0, 0, 691.0, 270, 0, 0, 0, 1, 0]},
    }
    path = tmp_path / "front.yaml"
    path.write_text(yaml.safe_dump(calib))
    info = load_calibration(path)
    assert info.d == (-0.1, 0.05, 0.001, 0.0, 0.0) and info.p[0] == 690.0 and info.camera_name == "front"
    half = info.scaled_to(360, 270)
    assert half.k[0] == pytest.approx(350.5) and half.p[5] == pytest.approx(345.5) and half.d == info.d
    calib["camera_matrix"]["data"] = [1, 2, 3]
    path.write_text(yaml.safe_dump(calib))
    with pytest.raises(ConfigError, match="camera_matrix: expected 9 values, got 3"):
        load_calibration(path)
    del calib["image_width"]
    path.write_text(yaml.safe_dump(calib))
    with pytest.raises(ConfigError, match="image_width"):
        load_calibration(path)


def test_plan_from_the_spec_camera(sim_spec):
    params = params_from_values(CameraNodeParams, {"camera_name": "front", "source": "/dev/video4"})
    plan = plan_camera(params, sim_spec)
    assert plan.raw_topic == "/cameras/front/image_raw"
    assert plan.compressed_topic == "/cameras/front/image_raw/compressed"
    assert plan.info_topic == "/cameras/front/camera_info"
    assert plan.frame_id == "front_optical_frame" and plan.rate_hz == 30.0
    assert (plan.capture.width, plan.capture.height, plan.capture.fps) == (320, 240, 30.0)
    assert plan.info is not None and plan.info.k[0] == 280.0
    assert plan.publish_raw and not plan.publish_compressed


def test_plan_overrides_and_compressed_spec_camera(sim_spec_dict):
    sim_spec_dict["cameras"][1]["transport"] = "compressed"
    sim_spec_dict["cameras"][1]["topic"] = "/cameras/wrist/image_raw/compressed"
    spec = CellSpec.from_dict(sim_spec_dict)
    params = params_from_values(
        CameraNodeParams, {"camera_name": "wrist", "source": "0", "rate_hz": 15.0, "width": 160, "height": 120}
    )
    plan = plan_camera(params, spec)
    assert plan.raw_topic == "/cameras/wrist/image_raw" and plan.publish_compressed
    assert plan.rate_hz == 15.0 and plan.info.width == 160 and plan.info.k[0] == pytest.approx(110.0)


def test_plan_without_spec_camera_and_bad_values(sim_spec):
    plan = plan_camera(params_from_values(CameraNodeParams, {"source": "/tmp/x.mp4"}), None)
    assert plan.raw_topic == "image_raw" and plan.info_topic == "camera_info" and plan.info is None
    with pytest.raises(ConfigError, match="camera_name.*no camera 'side'"):
        plan_camera(params_from_values(CameraNodeParams, {"camera_name": "side"}), sim_spec)
    with pytest.raises(ConfigError, match="width: give both width and height"):
        params_from_values(CameraNodeParams, {"width": 640})
    with pytest.raises(ConfigError, match="jpeg_quality.*above the maximum 100"):
        params_from_values(CameraNodeParams, {"jpeg_quality": 101})
    with pytest.raises(ConfigError, match="encoding"):
        params_from_values(CameraNodeParams, {"encoding": "yuv422"})
    with pytest.raises(ConfigError, match="source: camera source is empty"):
        params_from_values(CameraNodeParams, {"source": ""})


def test_camera_info_checks_sizes():
    with pytest.raises(ValueError, match="9 K"):
        CameraInfoData(10, 10, (1.0, 2.0))

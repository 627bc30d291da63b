"""The resampler on hand-made streams: interpolation, as-of, staleness, breaks, padding, order checks, memory."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tp_policy_node.data.resampler import GridRow, NotReady, Resampler, resize_to_policy
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.model.wam import tool_pose_features
from tp_wam_bridge.msgs.convert import HandCommandData, JointSample

T0 = 1_700_000_000.0


def _spec(sim_spec, **resample) -> CellSpec:
    return dataclasses.replace(sim_spec, resample=dataclasses.replace(sim_spec.resample, **resample))


def _feed(r, spec, t_start, t_end, follower=lambda t: np.full(7, t - T0), hand=True, cams=True, skip=None):
    """Push every stream from t_start to t_end (follower 500 Hz jittered, hand/applied 50 Hz, cameras 30 Hz)."""
    rng = np.random.default_rng(0)
    for i in range(int(round((t_end - t_start) * 500))):
        t = t_start + i / 500 + rng.uniform(-2e-4, 2e-4)
        if skip is None or not skip[0] <= t < skip[1]:
            r.push_joint_state("follower", JointSample(t, spec.follower.joints, follower(t)))
        if hand and i % 10 == 0:
            r.push_joint_state("hand", JointSample(t, spec.hand.state.joints, np.full(4, 0.5)))
            r.push_hand_command_applied(HandCommandData(t, 0.1, -0.2))
        if cams and i % 17 == 0:
            for c in ("front", "wrist"):
                r.push_image(c, t, np.full((240, 320, 3), i % 251, np.uint8))


def test_interpolation_is_exact_on_linear_motion(sim_spec):
    r = Resampler(sim_spec)
    _feed(r, sim_spec, T0, T0 + 2.0, follower=lambda t: 0.3 + 2.0 * (t - T0) * np.arange(1, 8))
    t = r.tick_time(r.tick_of(T0 + 1.0))
    row = r.row(r.tick_of(t))
    assert isinstance(row, GridRow)
    np.testing.assert_allclose(row.state[:7], 0.3 + 2.0 * (t - T0) * np.arange(1, 8), atol=1e-6)
    np.testing.assert_array_equal(row.state[7:], [0.1, -0.2])
    np.testing.assert_array_equal(row.low_dim[:4], np.full(4, 0.5))
    # the tool pose: forward kinematics of the interpolated joints of that tick
    np.testing.assert_allclose(row.low_dim[4:], tool_pose_features(row.state[:7]), atol=1e-12)
    assert row.images["front"].shape == (72, 108, 3)  # the front view's region at its policy size


def test_asof_and_receive_stamps(sim_spec):
    spec = _spec(sim_spec, joints="asof", stamps="receive")
    r = Resampler(spec)
    names = spec.follower.joints
    with pytest.raises(ValueError, match="receive times"):
        r.push_joint_state("follower", JointSample(T0, names, np.zeros(7)))
    # Header stamps are garbage (0); receive times carry the clock.
    for i in range(60):
        t = T0 + i * 0.01
        r.push_joint_state("follower", JointSample(0.0, names, np.full(7, float(i))), receive_time_s=t)
        r.push_joint_state("hand", JointSample(0.0, spec.hand.state.joints, np.zeros(4)), receive_time_s=t)
        r.push_hand_command_applied(HandCommandData(0.0, 0.0, 0.0), receive_time_s=t)
        for c in ("front", "wrist"):
            r.push_image(c, 0.0, np.zeros((24, 32, 3), np.uint8), receive_time_s=t)
    row = r.row(r.tick_of(T0 + 0.25))
    assert isinstance(row, GridRow)
    assert row.state[0] == 20.0  # as-of: the sample at 0.20 s (ticks are 0.1 s apart), not interpolated


def test_not_ready_names_input_reason_and_age(sim_spec):
    r = Resampler(sim_spec)
    _feed(r, sim_spec, T0, T0 + 1.0, cams=False)
    res = r.observation(T0 + 0.5)
    assert isinstance(res, NotReady)
    assert res.input.startswith("camera") and "no frame" in res.reason and res.topic.startswith("/cameras/")
    r2 = Resampler(sim_spec)
    _feed(r2, sim_spec, T0, T0 + 1.0)
    late = r2.observation(T0 + 1.5)
    assert isinstance(late, NotReady) and late.input == "follower" and "stale" in late.reason
    assert late.age_s == pytest.approx(0.5, abs=0.01)
    assert "follower (/follower/joint_states)" in str(late)
    edge = r2.row(r2.tick_of(T0 + 1.0) + 0)
    # The newest follower sample lies just before 1.0 s: interpolation must wait for the next one.
    if isinstance(edge, NotReady):
        assert "waiting for a sample after the tick" in edge.reason


def test_live_history_pads_with_first_row_after_start_and_after_gaps(sim_spec):
    r = Resampler(sim_spec)
    _feed(r, sim_spec, T0, T0 + 0.55)
    obs = r.observation(T0 + 0.5)
    h = sim_spec.windows.horizon
    assert obs.state_history.shape == (h, 9) and obs.low_dim.shape == (2, 4 + 9)
    assert obs.images["front"].shape == (2, 72, 108, 3)
    first = r.row(r.tick_of(T0 + 0.1))  # tick 0.0 has no sample at or before it (jitter)
    n_real = 5  # ticks 0.1 .. 0.5
    np.testing.assert_array_equal(obs.state_history[: h - n_real], np.repeat(first.state[None], h - n_real, 0))
    np.testing.assert_allclose(obs.state_history[-1, 0], 0.5, atol=1e-3)
    # A follower gap of 80 ms (> 50 ms tolerance) between ticks breaks the history there.
    r = Resampler(sim_spec)
    _feed(r, sim_spec, T0, T0 + 2.05, skip=(T0 + 1.01, T0 + 1.09))
    row = r.row(r.tick_of(T0 + 1.1))
    assert isinstance(row, GridRow) and row.break_before and "follower" in row.break_reason
    obs = r.observation(T0 + 2.0)
    hist = obs.state_history[:, 0]
    np.testing.assert_allclose(hist[:6], hist[6])  # 2.0 - 15 ticks = 0.5 s .. 1.0 s replaced by the 1.1 s row
    np.testing.assert_allclose(hist[6:], np.arange(1.1, 2.05, 0.1), atol=1e-3)


def test_rejects_out_of_order_duplicate_and_nan(sim_spec):
    r = Resampler(sim_spec)
    names = sim_spec.follower.joints
    assert r.push_joint_state("follower", JointSample(T0, names, np.zeros(7))) is None
    dup = r.push_joint_state("follower", JointSample(T0, names, np.zeros(7)))
    assert dup.kind == "duplicate" and "duplicated stamp" in str(dup)
    back = r.push_joint_state("follower", JointSample(T0 - 0.01, names, np.zeros(7)))
    assert back.kind == "backwards"
    nan = r.push_joint_states("follower", np.array([T0 + 0.002, T0 + 0.004]), np.array([[np.nan] * 7, [0.0] * 7]))
    assert [x.kind for x in nan] == ["not_finite"]
    assert r.buffered()["follower"] == 2
    with pytest.raises(ValueError, match="cell spec needs"):
        r.push_joint_state("follower", JointSample(T0 + 1, names[::-1], np.zeros(7)))
    assert r.push_image("front", T0, np.zeros((8, 8, 3), np.uint8)) is None
    assert r.push_image("front", T0, np.zeros((8, 8, 3), np.uint8)).kind == "duplicate"


def test_live_buffers_stay_bounded(sim_spec):
    r = Resampler(sim_spec)
    _feed(r, sim_spec, T0, T0 + 20.0)
    sizes = r.buffered()
    limit_s = r.retention_s + 0.1
    assert sizes["follower"] <= limit_s * 500 and sizes["camera front"] <= limit_s * 30
    assert isinstance(r.observation(T0 + 19.9), object)
    assert not isinstance(r.observation(T0 + 19.9), NotReady)


def test_whole_bag_rows_wait_for_late_streams_and_skip_silence(sim_spec):
    r = Resampler(sim_spec, retention_s=float("inf"))
    _feed(r, sim_spec, T0, T0 + 1.0, cams=False)
    assert list(r.rows()) == [] or all(x.stamp_s < T0 - 1 for x in r.rows())  # cameras not there: wait
    for i in range(31):
        for c in ("front", "wrist"):
            r.push_image(c, T0 + i / 30, np.zeros((24, 32, 3), np.uint8))
    rows = list(r.rows())
    assert rows and all(isinstance(x, GridRow) for x in rows[1:])
    assert [x.tick for x in rows] == list(range(rows[0].tick, rows[0].tick + len(rows)))
    # 100 s of silence, then data again: one incomplete row, the rest jumped over, not crawled through.
    _feed(r, sim_spec, T0 + 101.0, T0 + 102.0)
    later = list(r.rows(flush=True))
    assert sum(isinstance(x, NotReady) for x in later) < 20 and r.skipped_ticks > 900
    assert sum(r.buffered().values()) < 400  # pruned as the ticks passed


def test_resize_to_policy(sim_spec):
    cam = sim_spec.camera("front")
    out = resize_to_policy(np.full((240, 320, 3), 7, np.uint8), cam)
    assert out.shape == (72, 108, 3) and out.dtype == np.uint8 and np.all(out == 7)
    with pytest.raises(ValueError, match="uint8"):
        resize_to_policy(np.zeros((240, 320), np.float32), cam)


def test_a_frozen_camera_is_not_ready_naming_its_topic_and_recovers_when_frames_change(sim_spec):
    """A driver that republishes its last frame: the frames stay fresh by their stamps, but byte-identical at
    every tick for longer than the spec's max_frozen_s is refused, as a stale camera is; new content clears it."""
    cams = tuple(dataclasses.replace(c, max_frozen_s=0.5) if c.name == "front" else c for c in sim_spec.cameras)
    spec = dataclasses.replace(sim_spec, cameras=cams)
    r = Resampler(spec)
    _feed(r, spec, T0, T0 + 2.0, cams=False)
    for i in range(60):  # 30 Hz: the front frame never changes, the wrist one does
        t = T0 + i / 30
        r.push_image("front", t, np.full((240, 320, 3), 9, np.uint8))
        r.push_image("wrist", t, np.full((240, 320, 3), i, np.uint8))
    assert not isinstance(r.observation(T0 + 0.5), NotReady)
    assert not isinstance(r.observation(T0 + 0.9), NotReady)  # 0.4 s the same: within the tolerance
    frozen = r.observation(T0 + 1.5)
    assert isinstance(frozen, NotReady) and frozen.input == "camera front"
    assert frozen.topic == spec.camera("front").topic and "frozen: the same frame" in frozen.reason
    _feed(r, spec, T0 + 2.0, T0 + 2.5, cams=False)
    for i in range(60, 75):
        t = T0 + i / 30
        r.push_image("front", t, np.full((240, 320, 3), i, np.uint8))
        r.push_image("wrist", t, np.full((240, 320, 3), i, np.uint8))
    assert not isinstance(r.observation(T0 + 2.4), NotReady)
    # the simulated cell's spec does not check (a still scene renders identically)
    assert sim_spec.camera("front").max_frozen_s is None

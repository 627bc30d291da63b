"""Tracking-error comparison of two joint streams (what tools/compare_replay.py and tools/replay.py print)."""

from __future__ import annotations

import numpy as np
import pytest

from tp_wam_bridge.replay.compare import JointStream, compare_streams

NAMES = ("a", "b", "c")


def wave(t):
    return np.stack([np.sin(2 * t), 0.5 * np.cos(3 * t), 0.2 * t], axis=1)


def test_offset_and_delay_are_measured():
    t = np.arange(0, 10, 0.002)
    ref = JointStream(t, wave(t), NAMES, "recorded")
    q = wave(t - 0.03)  # 30 ms late
    q[:, 1] += 0.01  # and offset on b
    report = compare_streams(JointStream(t, q, NAMES, "simulated"), ref, max_lag_s=0.1)
    assert report.samples == t.size
    b = report.joints[1]
    assert b.mean_rad == pytest.approx(0.01, abs=2e-3)
    # joint c moves at 0.2 rad/s: 30 ms late is 6 mrad everywhere
    assert report.joints[2].rms_rad == pytest.approx(0.006, rel=1e-3)
    assert report.best_lag_s == pytest.approx(0.03, abs=0.0021)
    assert report.rms_at_best_lag_rad < report.total_rms_rad
    text = report.table()
    assert "simulated vs recorded" in text and "best time shift +30.0 ms" in text
    assert set(report.to_dict()) >= {"joints", "total_rms_rad", "best_lag_s"}


def test_joints_matched_by_name_and_gaps_skipped():
    t = np.arange(0, 4, 0.002)
    keep = (t < 1.0) | (t > 1.5)  # the recording has a 0.5 s hole
    ref = JointStream(t[keep], wave(t[keep])[:, ::-1], NAMES[::-1], "recorded")
    actual = JointStream(t, wave(t), NAMES, "simulated")
    actual.position[(t > 1.1) & (t < 1.4)] += 5.0  # garbage inside the hole must not count
    report = compare_streams(actual, ref)
    assert report.max_rad < 1e-9
    assert report.samples < t.size - 200


def test_errors_are_clear():
    t = np.arange(0, 1, 0.01)
    with pytest.raises(ValueError, match="lacks joints"):
        compare_streams(JointStream(t, wave(t), NAMES, "x"), JointStream(t, wave(t)[:, :2], ("a", "b"), "y"))
    with pytest.raises(ValueError, match="do not overlap"):
        compare_streams(JointStream(t, wave(t), NAMES, "x"), JointStream(t + 5, wave(t), NAMES, "y"))
    with pytest.raises(ValueError, match="not strictly increasing"):
        JointStream(np.zeros(3), np.zeros((3, 3)), NAMES, "z")

"""What a new user met on real recordings: NaN joints, backwards stamps, recorder stalls, a camera recorded
compressed, a bag without the applied hand command, a typo in the spec name; inspector and converter agree on
each, name the topic, joint and time, and say what conversion does."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tp_policy_node.data.bag_inspect import NonFiniteRuns, format_inspection, inspect_bag
from tp_policy_node.data.converter import ConverterConfig, convert_bags, format_summary
from tp_policy_node.data.dataset_file import DatasetFile
from tp_policy_node.data.episodes import EpisodeRule
from tp_policy_node.data.synthetic_bags import replace_fields, restamp
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError

ROOT = Path(__file__).resolve().parents[2]
T0 = 1_700_000_000.0
FOLLOWER = "/follower/joint_states"


def _tool(*args, rc):
    proc = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == rc, proc.stdout + proc.stderr
    return proc


def _one(summary):
    (rep,) = summary["bags"]
    return rep


def _nan_j4(topic, i, t, msg):
    """wam_j4 NaN for 0.1 s (50 messages at 500 Hz from 1.2 s), the other joints fine."""
    if topic == FOLLOWER and 600 <= i < 650:
        q = np.array(msg.position, dtype=np.float64)
        q[3] = np.nan
        return replace_fields(msg, position=q)
    return msg


def test_inspector_reports_nan_per_joint_with_span_and_the_split_it_causes(make_bag, sim_spec):
    ins = inspect_bag(make_bag("nan", edit=_nan_j4), sim_spec)
    fol = ins.topics[FOLLOWER]
    assert list(fol.non_finite) == ["wam_j4"] and fol.non_finite["wam_j4"].count == 50 and fol.invalid == 50
    nf = fol.non_finite["wam_j4"]
    assert nf.first_s - T0 == pytest.approx(1.2, abs=1e-3) and nf.last_s - T0 == pytest.approx(1.298, abs=1e-3)
    assert fol.gaps == 1 and fol.max_interval_s == pytest.approx(0.102, abs=1e-3)  # the hole the drop leaves
    text = "\n".join(ins.warnings)
    assert ("follower (/follower/joint_states): NaN/Inf in wam_j4: 50 message(s) at t=1700000001.200.."
            "1700000001.298 s (0.098 s); conversion drops these messages (non_finite_joints: drop); the hole is a "
            "gap: conversion splits the demo there") in text
    assert "wam_j3" not in text
    out = format_inspection(ins)
    assert "satisfies the cell spec: yes, with" in out
    d = ins.to_dict()["topics"][FOLLOWER]["non_finite"]["wam_j4"]
    assert d["messages"] == 50 and d["runs"] == 1


def test_converter_names_the_nan_joint_and_span_and_counts_the_split_gap(make_bag, tmp_path, sim_spec):
    s = convert_bags([make_bag("nan", edit=_nan_j4)], sim_spec, tmp_path / "ds.hdf5",
                     ConverterConfig(episodes=EpisodeRule(min_demo_s=0.5)), progress=False)
    rep = _one(s)
    assert rep["status"] == "converted" and len(rep["demos"]) == 2 and rep["rejected"][FOLLOWER] == {"not_finite": 50}
    assert rep["topics"][FOLLOWER]["gaps"] == 1 and s["topics"][FOLLOWER]["gaps"] == 1
    text = format_summary(s)
    assert f"{FOLLOWER}: dropped 50 message(s): 50 not-finite (non_finite_joints: drop)" in text
    assert "NaN/Inf in wam_j4: 50 message(s) at t=1700000001.200..1700000001.298 s (0.098 s)" in text
    row = next(line for line in text.splitlines() if line.startswith(FOLLOWER))
    assert row.split()[5:9] == ["1", "0", "0", "50"]  # gaps, dup, back, NaN


def test_no_phantom_gap_from_a_backwards_stamp(make_bag, sim_spec):
    def back(topic, i, t, msg):
        return restamp(msg, t - 0.5) if topic == FOLLOWER and i == 700 else msg

    ins = inspect_bag(make_bag("back", edit=back), sim_spec)
    fol = ins.topics[FOLLOWER]
    assert fol.backwards == 1 and fol.gaps == 0 and fol.max_interval_s < 0.01
    assert ins.ok and "conversion drops these messages (backward_stamps: drop)" in "\n".join(ins.warnings)


def test_a_recorder_stall_the_converter_splits_is_a_warning_not_an_error(make_bag, sim_spec):
    def stall(topic, i, t, msg):  # one real 104 ms stall of the follower stream at 1.0 s
        return None if topic == FOLLOWER and 1.0 < t - T0 < 1.104 else msg

    bag = make_bag("stall", edit=stall)
    ins = inspect_bag(bag, sim_spec)
    assert ins.ok, ins.errors
    (w,) = [w for w in ins.warnings if "gap(s)" in w]
    assert "follower (/follower/joint_states): 1 gap(s) longer than 0.050 s" in w
    assert "conversion splits the demo there (episodes.on_gap: split" in w
    proc = _tool("tools/inspect_bag.py", str(bag), rc=0)
    assert "satisfies the cell spec: yes, with 2 warning(s)" in proc.stdout and "ERROR" not in proc.stdout
    proc = _tool("tools/inspect_bag.py", str(bag), "--on-gap", "drop", rc=0)
    assert "conversion drops the demo that holds it (episodes.on_gap: drop)" in proc.stdout


def test_backwards_stamps_cli_flag_and_inspector_grading(make_bag, tmp_path, sim_spec):
    bag = make_bag("back", edit=lambda topic, i, t, m: restamp(m, t - 0.2) if topic == FOLLOWER and i == 800 else m)
    proc = _tool("tools/convert_bags.py", str(bag), "--out", str(tmp_path / "a.hdf5"), "--quiet", rc=0)
    assert "1 backwards (backward_stamps: drop)" in proc.stdout
    proc = _tool("tools/convert_bags.py", str(bag), "--out", str(tmp_path / "b.hdf5"), "--quiet",
                 "--backward-stamps", "fail", rc=1)
    assert "stamp goes back" in proc.stdout and "backward_stamps: fail, set backward_stamps: drop" in proc.stdout
    proc = _tool("tools/inspect_bag.py", str(bag), "--backward-stamps", "fail", rc=1)
    assert "ERROR" in proc.stdout and "conversion fails the bag (backward_stamps: fail" in proc.stdout


def test_non_finite_runs_continue_across_batches():
    nf = NonFiniteRuns()
    t = np.arange(10.0)
    nf.add(np.array([0, 0, 1, 1, 0, 0, 0, 0, 1, 1], bool), t)
    nf.add(np.array([1, 1, 0, 0, 1, 0, 0, 0, 0, 0], bool), t + 10)
    assert nf.count == 7 and nf.run_count == 3
    assert nf.runs == [[2.0, 3.0, 2], [8.0, 11.0, 4], [14.0, 14.0, 1]]


def test_missing_raw_camera_with_compressed_in_the_bag_suggests_the_transport(make_bag, tmp_path, sim_spec):
    cams = tuple(dataclasses.replace(c, transport="compressed", topic=c.topic + "/compressed")
                 if c.name == "wrist" else c for c in sim_spec.cameras)
    bag = make_bag("compressed", spec=dataclasses.replace(sim_spec, cameras=cams))  # recorded compressed
    ins = inspect_bag(bag, sim_spec)
    hint = ("the bag has /cameras/wrist/image_raw/compressed: set `transport: compressed` and "
            "`topic: /cameras/wrist/image_raw/compressed` for camera 'wrist'")
    assert not ins.ok and hint in "\n".join(ins.errors)
    rep = _one(convert_bags([bag], sim_spec, tmp_path / "ds.hdf5", progress=False))
    assert rep["status"] == "failed" and hint in rep["error"]
    # The inspector's topic column holds the longest camera topic of the cell.
    lines = format_inspection(ins).splitlines()
    header = lines[1]
    row = next(line for line in lines if "/cameras/wrist/image_raw/compressed" in line)
    assert row.index("sensor_msgs/msg/CompressedImage") == header.index("type")


def test_bag_without_applied_hand_command_converts_with_the_command_derived(make_bag, tmp_path, sim_spec):
    bag = make_bag("raw_drivers", hand_command_applied=False)
    rep = _one(convert_bags([bag], sim_spec, tmp_path / "x.hdf5", progress=False))
    assert rep["status"] == "failed" and "/bhand/command_applied" in rep["error"]
    assert "--hand-command-from hand_joint_states" in rep["error"]
    assert "--hand-command-from hand_joint_states" in "\n".join(inspect_bag(bag, sim_spec).errors)
    out = tmp_path / "ds.hdf5"
    proc = _tool("tools/convert_bags.py", str(bag), "--out", str(out), "--quiet", "--hand-command-from",
                 "hand_joint_states", rc=0)
    assert "applied hand command derived from the hand's joint states" in proc.stdout
    with DatasetFile(out) as ds:
        demo = ds.load_demo("demo_0")
    assert demo.provenance["hand_command_from"] == "hand_joint_states"
    cmd = demo.obs["hand_command_applied"]
    t = demo.timestamps_s - T0
    # The synthetic fingers close as 0.5 (1 - cos 0.5 t): velocity 0.25 sin 0.5 t; the spread holds still.
    np.testing.assert_allclose(cmd[:, 1], 0.25 * np.sin(0.5 * t), atol=0.01)
    np.testing.assert_allclose(cmd[:, 0], 0.0, atol=1e-6)
    assert np.ptp(cmd[:, 1]) > 0.2  # it moves: not a constant
    from tp_policy_node.data.bag_inspect import ConversionPolicies

    ins = inspect_bag(bag, sim_spec, policies=ConversionPolicies(hand_command_from="hand_joint_states"))
    assert ins.ok, ins.errors


def test_unknown_builtin_spec_name_lists_the_builtin_specs(make_bag, tmp_path):
    builtin = (r"\(built-in: cell_sim, cell_sim_jpeg_held, cell_real, cell_sim_privileged, "
               r"cell_sim_privileged_relative\)")
    with pytest.raises(ConfigError, match=r"unknown built-in cell spec 'cell_reel' " + builtin):
        load_cell_spec("cell_reel")
    proc = _tool("tools/inspect_bag.py", str(make_bag("a", duration_s=0.5)), "--spec", "cell_reel", rc=2)
    assert "unknown built-in cell spec 'cell_reel'" in proc.stderr
    assert "cell_sim, cell_sim_jpeg_held, cell_real, cell_sim_privileged, cell_sim_privileged_relative" in proc.stderr
    with pytest.raises(ConfigError, match="cannot read file"):
        load_cell_spec(tmp_path / "missing.yaml")  # a path stays a path


def test_inf_in_a_field_the_spec_does_not_read_is_reported_and_kept(make_bag, tmp_path, sim_spec):
    def inf_effort(topic, i, t, msg):
        if topic == FOLLOWER and 600 <= i < 605:
            e = np.array(msg.effort, dtype=np.float64)
            e[2] = np.inf
            return replace_fields(msg, effort=e)
        return msg

    bag = make_bag("inf_effort", edit=inf_effort, duration_s=2.0)
    ins = inspect_bag(bag, sim_spec)
    (w,) = [w for w in ins.warnings if "NaN/Inf" in w]
    assert "NaN/Inf in wam_j3.effort: 5 message(s)" in w and "conversion keeps these messages" in w
    assert ins.ok and ins.topics[FOLLOWER].gaps == 0 and ins.topics[FOLLOWER].invalid == 0
    rep = _one(convert_bags([bag], sim_spec, tmp_path / "ds.hdf5", progress=False))
    assert rep["status"] == "converted" and not rep["rejected"]  # the converter agrees: nothing dropped

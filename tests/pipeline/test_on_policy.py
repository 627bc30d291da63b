"""On-policy one-step distillation (train/on_policy.py, tools/distill_on_policy.py) of the quick run's Temporal
Policy: real closed-loop rollouts on the simulated cell, real teacher labels, real fine-tuning, real checkpoints.
Each round keeps exactly the observations its rollouts acted on, labelled with the teacher's 10-NFE ODE; the
student is a 1-NFE checkpoint naming its teacher and its rollout scenes, which evaluations then refuse; an
interrupted run resumed after its first round ends with the uninterrupted run's weights."""

from __future__ import annotations

import json

import pytest
import torch

from tp_policy_node.checkpoint import WEIGHTS_FILE, read_tensors
from tp_policy_node.evaluation.config import EvalConfig
from tp_policy_node.evaluation.runner import evaluate, load_policy
from tp_policy_node.evaluation.seeds import HeldOutError
from tp_policy_node.train.on_policy import (
    ExistingRunError,
    ObservationRecorder,
    distill_on_policy,
    fine_tune,
    load_on_policy_config,
    model_batch,
)

# Short deterministic rollouts: a fixed inference latency makes the closed loop repeat exactly.
ROLLOUT = {"latency": "fixed", "fixed_latency_s": 0.05, "max_episode_s": 1.5, "backend": "eager"}


def config(teacher, **over):
    base = {"teacher": str(teacher), "rounds": 2, "rollout_episodes": 1, "steps": 4, "batch_size": 8,
            "rollout": ROLLOUT}
    return load_on_policy_config(None, {**base, **over})


@pytest.fixture(scope="module")
def teacher(quick_run):
    return quick_run[0] / "train" / "temporal"


@pytest.fixture(scope="module")
def two_rounds(teacher, sim_spec, tmp_path_factory):
    out = tmp_path_factory.mktemp("on_policy") / "student"
    return out, distill_on_policy(config(teacher), out, sim_spec, echo=lambda _: None)


def test_each_round_keeps_the_observations_acted_on_with_the_teachers_ode_labels(two_rounds, teacher, sim_spec):
    out, result = two_rounds
    assert [r["round"] for r in result.rounds] == [0, 1]
    total = 0
    teacher_policy = load_policy(teacher, sim_spec)
    for r in result.rounds:
        rollout = json.loads((out / "rollouts" / f"round_{r['round']:03d}" / "eval.json").read_text())
        assert rollout["nfe"] == 1 and rollout["seeds"]["first"] == 200_000 + r["round"]
        states = read_tensors(out / "states" / f"round_{r['round']:03d}.safetensors")
        # One recorded observation per chunk the rollout's policy produced.
        assert states["x0"].shape[0] == rollout["summary"]["chunks"] == r["new_observations"] > 0
        total += r["new_observations"]
        assert r["observations"] == total
        with torch.no_grad():
            want = teacher_policy.model.sample(model_batch(states, slice(0, 3)), nfe=10, sampler="ode").sample
        torch.testing.assert_close(states["x1"][:3], want)
        assert set(states) >= {"x0", "x1"} and any(k.startswith("image.") for k in states)  # cell_sim's cameras


def test_the_student_runs_at_one_nfe_names_its_teacher_and_refuses_its_rollout_scenes(two_rounds, teacher, sim_spec):
    out, result = two_rounds
    student = load_policy(out, sim_spec)
    meta = student.meta
    assert student.config.inference.nfe == 1
    assert meta["distilled"]["kind"] == "on_policy" and meta["distilled"]["teacher_nfe"] == 10
    assert meta["distilled"]["rollout_seeds"] == [200_000, 200_001]
    assert meta["step"] == 8 and result.checkpoint.name == "step_0000008"
    teacher_weights = load_policy(teacher, sim_spec).model.state_dict()
    changed = [k for k, v in student.model.state_dict().items() if not torch.equal(v, teacher_weights[k])]
    assert changed, "fine-tuning changed no weight"
    with pytest.raises(HeldOutError, match="200001"):
        evaluate(out, EvalConfig(episodes=1, seed=200_001, **ROLLOUT), sim_spec, policy=student)


def test_a_run_resumed_after_its_first_round_ends_as_the_uninterrupted_one(two_rounds, teacher, sim_spec, tmp_path):
    out, result = two_rounds
    part = tmp_path / "student"
    distill_on_policy(config(teacher, rounds=1), part, sim_spec, echo=lambda _: None)
    with pytest.raises(ExistingRunError, match="finished rounds"):
        distill_on_policy(config(teacher), part, sim_spec, echo=lambda _: None)
    with pytest.raises(ExistingRunError, match=r"\['steps'\]"):
        distill_on_policy(config(teacher, steps=5), part, sim_spec, resume=True, echo=lambda _: None)
    lines = []
    resumed = distill_on_policy(config(teacher), part, sim_spec, resume=True, echo=lines.append)
    assert "resuming after round 0" in lines[0]
    assert [r["observations"] for r in resumed.rounds] == [r["observations"] for r in result.rounds]
    a, b = read_tensors(resumed.checkpoint / WEIGHTS_FILE), read_tensors(result.checkpoint / WEIGHTS_FILE)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_fine_tuning_moves_the_one_step_prediction_onto_the_labels(two_rounds, teacher, sim_spec):
    """The distillation loss at lam = 0: after fine-tuning, x0 + b(x0, 0) is near the labels it was fitted on
    (here a shifted history, on the real recorded observations and camera frames)."""
    out, _ = two_rounds
    policy = load_policy(teacher, sim_spec)
    recorder = ObservationRecorder(policy)
    assert recorder.execute_steps == policy.execute_steps and recorder.model is policy.model  # delegated
    model = policy.model
    data = read_tensors(out / "states" / "round_000.safetensors")
    data["x1"] = data["x0"] + 0.3

    def error() -> float:
        with torch.no_grad():
            one_step = model.sample(model_batch(data), nfe=1, sampler="ode").sample
        return float((one_step - data["x1"]).pow(2).mean())

    before = error()
    losses = fine_tune(model, data, steps=60, batch_size=16, lr=3e-3, weight_decay=0.0,
                       generator=torch.Generator().manual_seed(0))
    assert len(losses) == 60 and not model.training
    assert error() < 0.3 * before, (before, error())


def test_the_tool_refuses_a_baseline_teacher_and_unknown_keys_naming_them(quick_run, tmp_path, tool):
    cfm = tool("distill_on_policy.py", "--teacher", str(quick_run[0] / "train" / "cfm"), "--out", str(tmp_path / "s"))
    assert cfm.returncode == 2 and "needs a Temporal Policy teacher" in cfm.stderr and "'cfm'" in cfm.stderr
    bad = tool("distill_on_policy.py", "--teacher", "x", "--out", str(tmp_path / "s"), "--set", "roundz=2")
    assert bad.returncode == 2 and "config error" in bad.stderr and "roundz" in bad.stderr
    assert not (tmp_path / "s" / "checkpoints").exists()

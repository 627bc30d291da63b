"""One-step distillation of Temporal Policy (train/distill.py): on a two-mode toy the student's single Euler step lands
where the teacher's many-step ODE does (not on the conditional mean the teacher's own one step returns); through the
library the student starts from the teacher, learns the teacher's cached ODE samples, and its checkpoint runs at
1 NFE and names its teacher; a student of another network, or of a baseline, is refused naming both."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
import torch

from tp_policy_node.checkpoint import CheckpointError
from tp_policy_node.generative import make_method
from tp_policy_node.models.film_mlp import FiLMMLP
from tp_policy_node.train.distill import one_step_targets
from tp_wam_bridge.config_io import ConfigError


def fit(net, method, pairs, steps: int, lr: float, seed: int):
    """Eq. 3 on the (x0, x1, lam) that `pairs(n, gen)` gives (lam None: drawn; the distillation pairs: all 0)."""
    opt = torch.optim.AdamW(net.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    for step in range(steps):
        for group in opt.param_groups:
            group["lr"] = lr * 0.5 * (1 + math.cos(math.pi * step / steps))
        x0, x1, lam = pairs(256, gen)
        noise = method.draw_training_noise(256, (1, 2), gen)
        if lam is not None:
            noise["lam"] = lam
        ex = method.training_example(x0, x1, noise)
        loss = (net(ex.sample, ex.time, x0) - ex.target).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return net.eval()


def sampler(net, method, x0):
    def field(x, lam, step=0.0):
        return net(x, torch.full((x.shape[0],), float(lam)), x0)

    return lambda nfe: method.sample(field, x0, nfe=nfe).sample


def test_the_distillation_loss_is_eq3_at_the_source():
    method = make_method("temporal", eps=0.1)
    gen = torch.Generator().manual_seed(0)
    x0, x_teacher = torch.randn(5, 4, 3, generator=gen), torch.randn(5, 4, 3, generator=gen)
    x1, lam = one_step_targets(x0, x_teacher)
    noise = method.draw_training_noise(5, (4, 3), gen)
    noise["lam"] = lam
    ex = method.training_example(x0, x1, noise)
    # At lam = 0 the network sees the source itself and must output teacher - x0: its Euler step from the source
    # (x0 + 1 * b(x0, 0)) is then the teacher's sample.
    torch.testing.assert_close(ex.sample, x0)
    torch.testing.assert_close(ex.target, x_teacher - x0)
    assert torch.all(ex.time == 0)


def test_the_student_steps_once_where_the_teacher_integrates(learn):
    torch.manual_seed(0)
    toy_pairs, MODE = learn.toy_two_modes, learn.toy_mode
    method = make_method("temporal", eps=0.1)
    teacher = fit(FiLMMLP(1, 2, source_dim=2, width=128, blocks=2), method,
                  lambda n, g: (*toy_pairs(n, g), None), steps=1000, lr=2e-3, seed=1)

    # The teacher's 32-step samples of a fixed pool of sources, computed once (as TeacherTargets caches them).
    pool, _ = toy_pairs(4096, torch.Generator().manual_seed(3))
    with torch.no_grad():
        pool_x1 = sampler(teacher, method, pool)(32)

    def teacher_pairs(n, g):
        rows = torch.randint(0, len(pool), (n,), generator=g)
        return (pool[rows], *one_step_targets(pool[rows], pool_x1[rows]))

    student = fit(copy.deepcopy(teacher).train(), method, teacher_pairs, steps=400, lr=1e-3, seed=2)
    x0 = torch.randn(256, 1, 2, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        ode, mean = sampler(teacher, method, x0)(32) - x0, sampler(teacher, method, x0)(1) - x0
        once = sampler(student, method, x0)(1) - x0
    # The teacher's ODE commits to a mode (+-MODE), its one step is the conditional mean 0.3 MODE between them.
    assert ode[..., 0].abs().median() > 0.8 * MODE
    assert (mean[..., 0] - 0.3 * MODE).abs().median() < 0.1
    # The student's one step lands on the teacher's mode, sample by sample.
    assert (once - ode).norm(dim=-1).median() < 0.25 * (mean - ode).norm(dim=-1).median()


def test_student_trains_from_the_teacher_and_runs_at_one_nfe(tmp_path, learn, sim_spec_dict):
    from tp_policy_node.data.dataset_file import DatasetFile
    from tp_policy_node.data.windows import observation_at
    from tp_policy_node.policy.policy import Policy
    from tp_policy_node.train.trainer import Trainer

    spec = learn.tiny_spec(sim_spec_dict, cameras=())
    path = learn.write_dataset(tmp_path / "d.hdf5", spec, demos=4, length=30)
    policy_cfg = {"method": {"name": "temporal", "eps": 0.1, "source": "aligned"}, "network": "film_mlp",
                  "film_mlp": {"width": 32, "blocks": 2, "time_embed_dim": 16, "dropout": 0.1}}
    Trainer(learn.tiny_config(path, steps=6, policy=policy_cfg), tmp_path / "teacher").run()
    teacher = Policy.from_checkpoint(tmp_path / "teacher")

    distill = {"teacher": str(tmp_path / "teacher"), "teacher_nfe": 4}
    student = Trainer(learn.tiny_config(path, steps=3, policy=policy_cfg, distill=distill), tmp_path / "student")
    # It starts as the teacher, on the teacher's split and normalizers.
    for key, value in teacher.model.state_dict().items():
        torch.testing.assert_close(student.model.state_dict()[key], value)
    tmeta = teacher.meta
    assert student.train_names == tmeta["dataset"]["train_demos"]
    assert student.state_norm.to_dict() == tmeta["normalizers"]["state"]
    # Each window's target is the teacher's 4-step ODE sample, computed once.
    targets = student.teacher_targets["train"]
    pos = np.array([0, 3, 5, 3])
    batch = student._to_model(student.train_set.batch(pos))
    want = teacher.model.sample(batch, nfe=4, sampler="ode").sample
    torch.testing.assert_close(targets(pos), want)
    assert targets.filled == 3
    # A training step regresses the student's drift at the source onto teacher - x0.
    positions, noise = student._global_noise(0)
    batch = student._to_model(student.train_set.batch(positions))
    noise = student._to_model(noise)
    student._distilled("train", positions, batch, noise)
    assert torch.all(noise["lam"] == 0)
    torch.testing.assert_close(batch["x1"], targets(positions))
    result = student.run()
    meta = json.loads((result.checkpoint / "policy.json").read_text())
    assert meta["distilled"]["teacher_nfe"] == 4 and meta["distilled"]["teacher_step"] == tmeta["step"]
    assert meta["policy_config"]["inference"]["nfe"] == 1
    policy = Policy.from_checkpoint(tmp_path / "student")
    with DatasetFile(path) as ds:
        obs = observation_at(ds.load_demo("demo_0"), 12, spec)
    out = policy.act(obs)
    assert out.nfe == 1 and np.all(np.isfinite(out.positions))

    # Another network than the teacher's is refused, naming both; so is a baseline teacher.
    other = {**policy_cfg, "film_mlp": {**policy_cfg["film_mlp"], "width": 64}}
    with pytest.raises(CheckpointError, match=r"differs from the teacher's in \['film_mlp'\]"):
        Trainer(learn.tiny_config(path, steps=3, policy=other, distill=distill), tmp_path / "s2")
    cfm_cfg = {**policy_cfg, "method": {"name": "cfm"}}
    Trainer(learn.tiny_config(path, "cfm", steps=3, policy=cfm_cfg), tmp_path / "cfm").run()
    with pytest.raises(ValueError, match="must be a Temporal Policy"):
        Trainer(learn.tiny_config(path, "cfm", steps=3, policy=cfm_cfg,
                                  distill={"teacher": str(tmp_path / "cfm")}), tmp_path / "s3")
    with pytest.raises(ConfigError, match="teacher_nfe"):
        learn.tiny_config(path, steps=3, policy=policy_cfg, distill={**distill, "teacher_nfe": 1})

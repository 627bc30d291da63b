"""The task judge: when an episode of the simulated cell is over, for the evaluation and the sim_cell node."""

from __future__ import annotations

import numpy as np

from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import SimCellConfig, with_task
from tp_wam_bridge.sim.task_judge import FELL_OFF, SUCCESS_REASONS, TaskJudge


def test_success_must_hold_before_the_episode_ends(sim_spec, monkeypatch):
    cell = SimCell(with_task(SimCellConfig(), "place"), sim_spec, seed=1)
    judge = TaskJudge(cell, success_hold_s=0.5, seed=1)
    verdict = {"ok": False}
    monkeypatch.setattr(cell.scene, "success_now", lambda: verdict["ok"])
    hold = np.array([0.0, 0.75, 0.0, 1.95, 0.0, 0.44, 0.0])
    from tp_wam_bridge.cell_io import ArmCommand, CellCommand

    command = CellCommand(ArmCommand(q_ref_rad=hold, dq_ref_rad_s=np.zeros(7)),
                          ArmCommand(q_ref_rad=cell.leader.q.copy(), dq_ref_rad_s=np.zeros(7)), None)

    def run(seconds):
        for _ in range(int(round(seconds / cell.dt_s))):
            cell.step(command)
            judge.update()

    run(0.2)
    assert not judge.done and judge.status().success is False
    verdict["ok"] = True
    run(0.3)
    assert not judge.done and judge.status().success_now  # true, but not for 0.5 s yet
    verdict["ok"] = False
    run(0.1)  # it stopped holding: the hold starts again
    verdict["ok"] = True
    run(0.45)
    assert not judge.done
    run(0.1)
    assert judge.done and judge.success and judge.end_reason == SUCCESS_REASONS["place"]
    status = judge.status()
    assert status.done and status.success and status.end_reason == "mug placed on the coaster"
    verdict["ok"] = False
    run(0.1)  # once over, it stays over, as it ended
    assert judge.status().success and judge.update() == SUCCESS_REASONS["place"]


def test_the_mug_off_the_table_ends_the_episode_as_a_failure(sim_spec):
    cell = SimCell(with_task(SimCellConfig(), "hang"), sim_spec, seed=2)
    judge = TaskJudge(cell, seed=2)
    assert judge.update() is None
    cell.scene.mug_state = "off_table"
    assert judge.update() == FELL_OFF and judge.done and not judge.success
    status = judge.status()
    assert (status.task, status.seed, status.done, status.success) == ("hang", 2, True, False)

"""When an episode of the simulated cell is over, and how: one judge for the lockstep evaluation and the ROS cell.

An episode ends at the first of:
- `success_hold_s` after the task's success test came true, while it still holds: success (hang: the mug hangs
  on the peg; lift: it has been held up for the task's hold time; place: it stands on the coaster, the hand open
  and clear; `Scene.success_now`);
- the mug fell off the table (nothing can recover it).
The closed-loop evaluation (tp_policy_node.evaluation.episode) stops there; the sim_cell node publishes the same
verdict on the task topic (tp_msgs/TaskStatus), so an episode run over ROS is judged by the same test.
"""

from __future__ import annotations

from tp_wam_bridge.msgs.convert import TaskStatusData

SUCCESS_REASONS = {"hang": "mug hangs on the peg", "lift": "mug held up", "place": "mug placed on the coaster"}
FELL_OFF = "mug fell off the table"


class TaskJudge:
    """Watches a SimCell's scene after every step (`update`) and says when and why the episode ended."""

    def __init__(self, cell, success_hold_s: float = 0.5, seed: int = 0):
        self.cell = cell
        self.success_hold_s = float(success_hold_s)
        self.seed = int(seed)
        self.start_s = float(cell.t_s)
        self.end_reason: str | None = None
        self.success = False
        self._success_since: float | None = None

    @property
    def done(self) -> bool:
        return self.end_reason is not None

    def update(self) -> str | None:
        """Judge the scene as it is now; the end reason once the episode is over (and ever after), else None."""
        if self.end_reason is not None:
            return self.end_reason
        scene, t = self.cell.scene, self.cell.t_s
        if scene.success_now():
            self._success_since = t if self._success_since is None else self._success_since
            if t - self._success_since >= self.success_hold_s - 1e-9:
                self.end_reason, self.success = SUCCESS_REASONS[self.cell.task], True
        else:
            self._success_since = None
            if scene.mug_state == "off_table":
                self.end_reason = FELL_OFF
        return self.end_reason

    def status(self, stamp_s: float | None = None) -> TaskStatusData:
        """The verdict as tp_msgs/TaskStatus carries it (stamp: the cell's time unless given)."""
        st = self.cell.task_status()
        t = self.cell.t_s
        # While it runs `success` is the scene's test now (what an episode cut off by a time limit is judged by,
        # as the evaluation does); once over, how it ended.
        return TaskStatusData(
            stamp_s=t if stamp_s is None else stamp_s, task=st.task, seed=self.seed, phase=st.phase,
            phase_index=st.phase_index, mug_state=st.mug_state, success_now=st.success,
            done=self.done, success=self.success if self.done else st.success, end_reason=self.end_reason or "",
            elapsed_s=t - self.start_s,
        )

"""The scripted teleoperator: a simulated human who does the cell's task (lift, place, hang) through the LEADER arm.

Like a person at the cell, it never commands the follower. It plans the task in the follower's workspace
(inverse kinematics on the follower model), turns the plan into a leader trajectory (J1-J4 equal, the wrist
exoskeleton angles that give the same orientation, through the leader model), and pushes the leader toward it
with the impedance of a human hand (stiffness, damping, a tremor torque), correcting slowly for what it sees
the follower do. The bridge couples the leader to the follower; the operator presses the hand buttons
(/bhand/command) at the teleop device's rate.

It is closed-loop where a person is: it waits until the follower is over the handle before closing the hand,
re-plans the hang from the grasp it actually got, and opens the hand only once the handle is around the peg.

Styles:
- `ph` (proficient human): one strategy, small timing variation and tremor.
- `mh` (multi-human): several distinct strategies drawn per episode, more timing variation, pauses and tremor.
  hang: high arc vs. direct transport, which side the wrist turns to at the peg, grasp height on the handle,
  approach offset. lift: a side vs. an oblique power grasp, lifting straight up vs. up and back toward the
  robot, approach direction, grasp height, lift height, hold. place: high arc vs. direct transport, backing out
  vs. rising first after letting go, approach direction and pitch, grasp height, where on the coaster and how
  low it is let go.

lift and place grasp the mug around its body from its robot-facing side (BodyGraspTolerances), the wrist
camera on top of the hand; hang grasps the handle's bar from above.

An unreachable plan (IK failure) fails the episode before it starts, with the reason in `failure`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pinocchio as pin

from tp_wam_bridge.cell_io import CellState, OperatorAction
from tp_wam_bridge.model.ik import orientation_ik, solve_ik
from tp_wam_bridge.model.wam import ArmModel
from tp_wam_bridge.msgs.convert import HandCommandData
from tp_wam_bridge.sim.config import SimCellConfig
from tp_wam_bridge.sim.scene import SceneLayout, rot_z

Style = Literal["ph", "mh"]
DOWN = np.diag([1.0, -1.0, -1.0])  # tool z pointing down, tool x along the world x at yaw 0


@dataclass(frozen=True)
class HumanConfig:
    """The operator's hand on the leader: joint-space impedance, tremor, visual correction."""

    stiffness_nm_rad: tuple[float, ...] = (300.0, 300.0, 150.0, 100.0, 4.0, 4.0, 1.5)
    damping_nm_s_rad: tuple[float, ...] = (30.0, 30.0, 12.0, 8.0, 0.12, 0.12, 0.04)
    max_torque_nm: tuple[float, ...] = (30.0, 30.0, 15.0, 15.0, 2.0, 2.0, 1.0)
    tremor_nm: tuple[float, ...] = (0.3, 0.3, 0.15, 0.1, 0.01, 0.01, 0.004)
    tremor_time_constant_s: float = 0.15
    correction_gain_per_s: float = 3.0  # integral correction of the follower's J1-J4 error
    correction_limit_rad: float = 0.15


@dataclass(frozen=True)
class TeleoperatorConfig:
    style: Style = "ph"
    speed_m_s: float = 0.22  # hand speed on free moves
    fine_speed_m_s: float = 0.08  # descent onto the handle, insertion onto the peg
    turn_speed_rad_s: float = 1.0
    min_move_s: float = 0.5
    timing_jitter: float = 0.1  # relative std of each move's duration (mh: x2.5)
    pause_s: tuple[float, float] = (0.05, 0.25)  # uniform pause after each move (mh: x2)
    approach_height_m: float = 0.10  # above the handle before descending
    lift_m: float = 0.12  # straight up after the grasp
    transport_clearance_m: float = 0.05  # above the peg while crossing to it (mh high arc: + 0.1)
    pre_hang_m: float = 0.06  # before the peg's tip, on its axis
    hang_depth_m: float = 0.065  # hole centre along the peg from the trunk (ph)
    # hang, ph: the operator arrives before the peg's tip with the handle's hole off the peg's axis by up to this
    # much across and half as much vertically (uniform, drawn per episode), then lines it up and slides it on;
    # 0: on the axis at once. A person sighting the peg from the side corrects such an offset; demos that show
    # the correction teach a policy to correct its own (as DART's injected noise, Laskey et al., CoRL 2017).
    hang_approach_offset_m: float = 0.0
    grasp_height_m: float = 0.055  # on the handle bar above the mug's bottom (ph)
    retreat_m: float = 0.10
    grasp_velocity_rad_s: float = 1.2
    open_velocity_rad_s: float = 1.5
    settle_tolerance_m: float = 0.004  # follower grasp point within this of the plan before closing/opening
    settle_timeout_s: float = 2.0
    # Once settled, a person looks before pressing the button: the follower stays put this long (uniform) before
    # the hand closes or opens. Besides realism it gives a policy that replays the demo through the chunk
    # executor (which lags the recorded follower by its tracking delay) time to arrive before the hand acts.
    settle_dwell_s: tuple[float, float] = (0.3, 0.5)
    hand_command_rate_hz: float = 50.0
    cartesian_step_m: float = 0.01  # IK waypoint spacing along each move
    human: HumanConfig = field(default_factory=HumanConfig)


@dataclass
class _Move:
    label: str
    q_f: np.ndarray  # (N, 7) follower joint path
    q_l: np.ndarray  # (N, 7) leader joint path
    duration_s: float
    pause_s: float
    s_knots: np.ndarray = field(default=None)  # path parameter of each waypoint in [0, 1]

    def __post_init__(self):
        seg = np.linalg.norm(np.diff(self.q_f, axis=0), axis=1)
        total = float(seg.sum())
        self.s_knots = (np.concatenate([[0.0], np.cumsum(seg)]) / total if total > 1e-12
                        else np.linspace(0.0, 1.0, len(self.q_f)))

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Follower and leader (q, dq) on the path at time t_s into the move (minimum-jerk timing)."""
        tau = min(max(t_s / self.duration_s, 0.0), 1.0)
        s = tau**3 * (10 - 15 * tau + 6 * tau**2)
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / self.duration_s
        knots = self.s_knots
        i = int(np.clip(np.searchsorted(knots, s, side="right") - 1, 0, len(knots) - 2))
        span = knots[i + 1] - knots[i]
        w = 0.0 if span <= 0 else (s - knots[i]) / span
        out = []
        for path in (self.q_f, self.q_l):
            q = path[i] + w * (path[i + 1] - path[i])
            dq = (path[i + 1] - path[i]) / span * ds if span > 0 else np.zeros(7)
            out += [q, dq]
        return out[0], out[1], out[2], out[3]


@dataclass
class _HandStep:
    label: str  # close | open
    pause_s: float


@dataclass
class _Settle:
    label: str
    target_point: np.ndarray  # where the follower's grasp point should be
    dwell_s: float = 0.0  # held still this long once settled
    settled_at_s: float | None = None


class PlanError(RuntimeError):
    """The task cannot be planned (an IK target is out of reach)."""


@dataclass(frozen=True)
class Strategy:
    """The choices one episode's operator makes (fixed for ph, drawn for mh)."""

    grasp_height_m: float
    high_arc: bool
    hang_flip: bool  # turn the wrist the other way at the peg
    approach_offset_m: float  # sideways offset of the pre-hang point
    hang_depth_m: float
    speed_scale: float
    name: str
    # lift and place (body grasp): the approach's yaw off the line from the robot's base and its pitch below
    # the horizontal, what the operator does after the grasp and when letting go.
    approach_yaw_rad: float = 0.0
    approach_pitch_rad: float = 0.75
    lift_m: float = 0.15  # lift: mug raised this far; place: carried this far up before crossing
    lift_back_m: float = 0.0  # lift: also drawn back toward the robot while raising
    hold_s: float = 0.6  # lift: held this long beyond the task's hold time
    high_arc_m: float = 0.07  # place: mug bottom above the coaster while crossing
    coaster_offset_m: tuple[float, float] = (0.0, 0.0)  # place: aim point off the coaster's centre
    release_height_m: float = 0.008  # place: mug bottom above the table when letting go
    rise_first: bool = False  # place: after letting go, rise clear of the rim first (else back out first)
    approach_rise_m: float = 0.0  # hang: vertical offset of the pre-hang point


class ScriptedTeleoperator:
    """An `Operator` (cell_io) that teleoperates the mug-hang task through the leader."""

    def __init__(self, config: TeleoperatorConfig, cell_config: SimCellConfig, follower: ArmModel,
                 leader: ArmModel, layout: SceneLayout, seed: int, q_start_rad: np.ndarray):
        self.config, self.cell_config = config, cell_config
        self.follower, self.leader = follower, leader
        self.layout = layout
        self.rng = np.random.default_rng([int(seed), 7321])  # independent of the scene's stream
        self.style = config.style
        self.strategy = self._draw_strategy()
        h = config.human
        self.kh, self.dh = np.array(h.stiffness_nm_rad), np.array(h.damping_nm_s_rad)
        self.max_tau = np.array(h.max_torque_nm)
        tremor_scale = 2.0 if self.style == "mh" else 1.0
        self.tremor_sigma = np.array(h.tremor_nm) * tremor_scale
        self._tremor = np.zeros(7)
        self._correction = np.zeros(7)
        self._push_count = 0
        self._correction_every = max(1, round(1.0 / (config.hand_command_rate_hz
                                                     * cell_config.dynamics.control_period_s)))
        self.segments: list = []
        self.failure: str | None = None
        self.log: list[str] = []
        self.done = False
        self._seg_index = 0
        self._seg_start: float | None = None
        self._hand_velocity = (0.0, 0.0)
        self._next_hand_cmd_t = -np.inf
        self._hold_q_l = np.asarray(q_start_rad, dtype=np.float64).copy()
        self._hold_q_f = self._hold_q_l.copy()
        self._finger_hist: list[float] = []
        self._grasp_q: np.ndarray | None = None
        try:
            self.segments = self._plan_grasp(np.asarray(q_start_rad, dtype=np.float64))
        except PlanError as exc:
            self.failure = f"unreachable: {exc}"
            self.log.append(self.failure)

    # -------------------------------------------------------------------- strategy
    def _draw_strategy(self) -> Strategy:
        task = self.cell_config.task
        if task == "lift":
            return self._draw_lift_strategy()
        if task == "place":
            return self._draw_place_strategy()
        c, r = self.config, self.rng
        if self.style == "ph":
            speed = float(np.clip(r.normal(1.0, 0.05), 0.9, 1.1))
            across = rise = 0.0
            if c.hang_approach_offset_m > 0:  # drawn after the speed: without it the ph stream is unchanged
                across = float(r.uniform(-1.0, 1.0) * c.hang_approach_offset_m)
                rise = float(r.uniform(-0.5, 0.5) * c.hang_approach_offset_m)
            return Strategy(c.grasp_height_m, False, False, across, c.hang_depth_m, speed, "ph",
                            approach_rise_m=rise)
        mug = self.cell_config.scene.mug
        high = bool(r.random() < 0.5)
        flip = bool(r.random() < 0.5)
        return Strategy(
            grasp_height_m=float(r.uniform(mug.handle_bottom_m + 0.012, mug.handle_top_m - 0.012)),
            high_arc=high,
            hang_flip=flip,
            approach_offset_m=float(r.choice([-1.0, 1.0]) * r.uniform(0.0, 0.04)),
            hang_depth_m=float(r.uniform(0.045, 0.085)),
            speed_scale=float(r.uniform(0.75, 1.3)),
            name=f"mh-{'arc' if high else 'direct'}-{'flip' if flip else 'near'}",
        )

    def _draw_lift_strategy(self) -> Strategy:
        c, r = self.config, self.rng
        if self.style == "ph":
            return Strategy(0.06, False, False, 0.0, c.hang_depth_m, float(np.clip(r.normal(1.0, 0.05), 0.9, 1.1)),
                            "ph")
        side = bool(r.random() < 0.5)
        back = bool(r.random() < 0.5)
        return Strategy(
            grasp_height_m=float(r.uniform(0.045, 0.075)), high_arc=False, hang_flip=False, approach_offset_m=0.0,
            hang_depth_m=c.hang_depth_m, speed_scale=float(r.uniform(0.75, 1.3)),
            name=f"mh-{'side' if side else 'oblique'}-{'back' if back else 'up'}",
            approach_yaw_rad=float(r.uniform(-0.3, 0.3)),
            approach_pitch_rad=float(r.uniform(0.68, 0.78) if side else r.uniform(0.86, 1.0)),
            lift_m=float(r.uniform(0.13, 0.2)), lift_back_m=float(r.uniform(0.04, 0.1)) if back else 0.0,
            hold_s=float(r.uniform(0.3, 1.2)),
        )

    def _draw_place_strategy(self) -> Strategy:
        c, r = self.config, self.rng
        if self.style == "ph":
            return Strategy(0.06, False, False, 0.0, c.hang_depth_m, float(np.clip(r.normal(1.0, 0.05), 0.9, 1.1)),
                            "ph", lift_m=0.10, rise_first=True)
        high = bool(r.random() < 0.5)
        rise = bool(r.random() < 0.5)
        ang, rad = float(r.uniform(0, 2 * np.pi)), float(r.uniform(0.0, 0.012))
        return Strategy(
            grasp_height_m=float(r.uniform(0.045, 0.075)), high_arc=high, hang_flip=False, approach_offset_m=0.0,
            hang_depth_m=c.hang_depth_m, speed_scale=float(r.uniform(0.75, 1.3)),
            name=f"mh-{'arc' if high else 'direct'}-{'rise' if rise else 'back'}",
            approach_yaw_rad=float(r.uniform(-0.2, 0.2)), approach_pitch_rad=float(r.uniform(0.72, 1.0)),
            lift_m=float(r.uniform(0.06, 0.12)),
            high_arc_m=float(r.uniform(0.14, 0.2) if high else r.uniform(0.05, 0.08)),
            coaster_offset_m=(rad * np.cos(ang), rad * np.sin(ang)), release_height_m=float(r.uniform(0.003, 0.018)),
            rise_first=rise,
        )

    # -------------------------------------------------------------------- scene geometry (what the human sees)
    def _mug_pose(self) -> tuple[np.ndarray, np.ndarray]:
        lay = self.layout
        return np.array([*lay.mug_xy_m, self.cell_config.scene.table_height_m]), rot_z(lay.mug_yaw_rad)

    def _peg(self) -> tuple[np.ndarray, np.ndarray]:
        sc = self.cell_config.scene
        origin = np.array([*self.layout.tree_xy_m, sc.table_height_m + sc.tree.peg_height_m])
        return origin, rot_z(self.layout.peg_yaw_rad)[:, 0]

    def _offset(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.cell_config.hand_geometry.grasp_offset_m])

    def grasp_point_of(self, q_f: np.ndarray) -> np.ndarray:
        pos, rot = self.follower.fk(q_f)
        return pos + rot @ self._offset()

    # -------------------------------------------------------------------- planning
    def _ik(self, pos: np.ndarray, rot: np.ndarray, seed: np.ndarray, what: str) -> np.ndarray:
        res = solve_ik(self.follower, pos, rot, seed, offset_m=self._offset(), q_rest=seed)
        if not res.success:
            raise PlanError(f"{what} at {np.round(pos, 3).tolist()}: {res.reason}")
        return res.q_rad

    def _leader_q(self, q_f: np.ndarray, seed_l: np.ndarray) -> np.ndarray:
        """Leader joints that put the operator's handle where the follower's tool should be (same orientation)."""
        _, rot = self.follower.fk(q_f)
        seed = np.concatenate([q_f[:4], seed_l[4:]])
        res = orientation_ik(self.leader, rot, seed, slice(4, 7), q_seed=seed)
        if not res.success:
            raise PlanError(f"leader wrist for follower wrist {np.round(q_f[4:], 3).tolist()}: {res.reason}")
        return res.q_rad

    def _move(self, label: str, q_seed: np.ndarray, start: tuple[np.ndarray, np.ndarray],
              goal: tuple[np.ndarray, np.ndarray], speed_m_s: float) -> tuple[_Move, np.ndarray]:
        """A straight-line move of the grasp point (orientation slerped), sampled by IK every few mm."""
        c = self.config
        (p0, r0), (p1, r1) = start, goal
        dist = float(np.linalg.norm(p1 - p0))
        turn = float(np.linalg.norm(pin.log3(r1 @ r0.T)))
        n = max(2, int(np.ceil(max(dist / c.cartesian_step_m, turn / 0.1))) + 1)
        qs, q = [], q_seed
        for k in range(n):
            a = k / (n - 1)
            rot = r0 @ pin.exp3(a * pin.log3(r0.T @ r1))
            q = self._ik(p0 + a * (p1 - p0), rot, q, label)
            qs.append(q)
        q_f = np.array(qs)
        ql, seed_l = [], np.concatenate([q_f[0, :4], q_f[0, 4:]])
        for qf in q_f:
            seed_l = self._leader_q(qf, seed_l)
            ql.append(seed_l)
        jitter = c.timing_jitter * (2.5 if self.style == "mh" else 1.0)
        nominal = max(c.min_move_s, dist / speed_m_s + turn / c.turn_speed_rad_s) / self.strategy.speed_scale
        duration = nominal * float(np.clip(self.rng.normal(1.0, jitter), 0.6, 1.6))
        pause = self._pause()
        return _Move(label, q_f, np.array(ql), duration, pause), q_f[-1]

    def _pause(self) -> float:
        lo, hi = self.config.pause_s
        scale = 2.0 if self.style == "mh" else 1.0
        return float(self.rng.uniform(lo, hi) * scale)

    def _dwell(self) -> float:
        lo, hi = self.config.settle_dwell_s
        return float(self.rng.uniform(lo, hi))

    def _grasp_rotation(self, q_seed: np.ndarray) -> np.ndarray:
        """Hand pointing down, closing across the handle (tool x along the hole axis), mug body on the tool's
        +y side (away from the wrist camera)."""
        _, mug_rot = self._mug_pose()
        hole_axis, toward_handle = mug_rot[:, 1], mug_rot[:, 0]
        for sign in (1.0, -1.0):
            x = sign * hole_axis
            rot = rot_z(float(np.arctan2(x[1], x[0]))) @ DOWN
            if float(rot[:, 1] @ (-toward_handle)) > 0:
                return rot
        raise AssertionError("unreachable")

    def _plan_grasp(self, q0: np.ndarray) -> list:
        if self.cell_config.task != "hang":
            return self._plan_body_grasp(q0)
        c, st = self.config, self.strategy
        mug_pos, mug_rot = self._mug_pose()
        bar = mug_pos + mug_rot @ np.array([self.cell_config.scene.mug.handle_reach_m, 0.0, st.grasp_height_m])
        rot_g = self._grasp_rotation(q0)
        above = bar + np.array([0.0, 0.0, c.approach_height_m])
        p0, r0 = self.follower.fk(q0)
        start = (p0 + r0 @ self._offset(), r0)
        segs = []
        m, q = self._move("approach", q0, start, (above, rot_g), c.speed_m_s)
        segs.append(m)
        m, q = self._move("descend", q, (above, rot_g), (bar, rot_g), c.fine_speed_m_s)
        segs.append(m)
        self._grasp_q = q
        segs.append(_Settle("settle over the handle", bar, self._dwell()))
        segs.append(_HandStep("close", self._pause()))
        # Check the rest of the task is reachable with the planned grasp (re-planned after the real grasp).
        self._plan_after_grasp(q, self._nominal_hand_to_hole(q))
        return segs

    # -------------------------------------------------------------------- lift and place: the body grasp
    def _body_rotation(self, toward_xy: np.ndarray, extra_yaw_rad: float = 0.0) -> np.ndarray:
        """Approach from the robot's side of `toward_xy`, pitched down, closing across the mug (tool x horizontal),
        the wrist camera (tool -y) on top."""
        st = self.strategy
        a = float(np.arctan2(toward_xy[1], toward_xy[0])) + st.approach_yaw_rad + extra_yaw_rad
        p = st.approach_pitch_rad
        d = np.array([np.cos(a) * np.cos(p), np.sin(a) * np.cos(p), -np.sin(p)])
        ex = np.array([np.sin(a), -np.cos(a), 0.0])
        return np.column_stack([ex, np.cross(d, ex), d])

    def _plan_body_grasp(self, q0: np.ndarray) -> list:
        c, st = self.config, self.strategy
        mug_pos, _ = self._mug_pose()
        target = mug_pos + np.array([0.0, 0.0, st.grasp_height_m])  # on the mug's axis
        rot_g = self._body_rotation(mug_pos[:2])
        # Back along the approach and up: the fingers come around the body from above its side.
        pre = target - rot_g[:, 2] * 0.8 * c.approach_height_m + np.array([0.0, 0.0, 0.05])
        p0, r0 = self.follower.fk(q0)
        start = (p0 + r0 @ self._offset(), r0)
        segs = []
        m, q = self._move("approach", q0, start, (pre, rot_g), c.speed_m_s)
        segs.append(m)
        m, q = self._move("reach around the mug", q, (pre, rot_g), (target, rot_g), c.fine_speed_m_s)
        segs.append(m)
        self._grasp_q = q
        segs.append(_Settle("settle around the mug", target, self._dwell()))
        segs.append(_HandStep("close", self._pause()))
        self._plan_after_grasp(q, self._nominal_hand_to_bottom(q))
        return segs

    def _nominal_hand_to_bottom(self, q_grasp: np.ndarray) -> np.ndarray:
        """The mug's bottom centre in the tool frame for a grasp at q_grasp (the human sees it)."""
        mug_pos, _ = self._mug_pose()
        pos, rot = self.follower.fk(q_grasp)
        return rot.T @ (mug_pos - pos)

    def _plan_after_grasp(self, q_grasp: np.ndarray, hand_to_target: np.ndarray) -> list:
        task = self.cell_config.task
        if task == "lift":
            return self._plan_lift(q_grasp)
        if task == "place":
            return self._plan_place(q_grasp, hand_to_target)
        return self._plan_hang(q_grasp, hand_to_target)

    def _plan_lift(self, q: np.ndarray) -> list:
        c, st = self.config, self.strategy
        pos_g, rot_g = self.follower.fk(q)
        grasp_pt = pos_g + rot_g @ self._offset()
        back = np.array([*grasp_pt[:2], 0.0])
        back = -back / max(float(np.linalg.norm(back)), 1e-9) * st.lift_back_m
        up = grasp_pt + np.array([0.0, 0.0, st.lift_m]) + back
        m, q = self._move("lift", q, (grasp_pt, rot_g), (up, rot_g), c.fine_speed_m_s * 1.5)
        hold = self.cell_config.scene.lift.hold_s + st.hold_s
        return [m, _Settle("hold it up", up, hold)]

    def _plan_place(self, q: np.ndarray, bottom_in_tool: np.ndarray) -> list:
        c, st = self.config, self.strategy
        sc = self.cell_config.scene
        pos_g, rot_g = self.follower.fk(q)
        grasp_pt = pos_g + rot_g @ self._offset()
        from_grasp = bottom_in_tool - self._offset()  # mug bottom from the grasp point, tool frame
        mug_pos, _ = self._mug_pose()
        coaster = np.array([*self.layout.coaster_xy_m, sc.table_height_m]) + np.array([*st.coaster_offset_m, 0.0])
        turn = float(np.arctan2(coaster[1], coaster[0]) - np.arctan2(mug_pos[1], mug_pos[0]))
        rot_p = rot_z(turn) @ rot_g  # turned about the vertical only: the mug stays upright

        def grasp_for_bottom(bottom, rot):
            return bottom - rot @ from_grasp

        lift = grasp_pt + np.array([0.0, 0.0, st.lift_m])
        above = grasp_for_bottom(coaster + np.array([0.0, 0.0, st.high_arc_m]), rot_p)
        down = grasp_for_bottom(coaster + np.array([0.0, 0.0, st.release_height_m]), rot_p)
        segs = []
        m, q = self._move("lift", q, (grasp_pt, rot_g), (lift, rot_g), c.fine_speed_m_s * 1.5)
        segs.append(m)
        m, q = self._move("carry to the coaster", q, (lift, rot_g), (above, rot_p), c.speed_m_s)
        segs.append(m)
        m, q = self._move("set down", q, (above, rot_p), (down, rot_p), c.fine_speed_m_s)
        segs.append(m)
        segs.append(_Settle("settle on the coaster", down, self._dwell()))
        segs.append(_HandStep("open", self._pause()))
        # Backing out goes back along the approach and a little up (straight back runs into the arm's limits).
        out = -rot_p[:, 2] * 0.7 * c.retreat_m + np.array([0.0, 0.0, 0.5 * c.retreat_m])
        up = np.array([0.0, 0.0, c.retreat_m])
        last_error = None
        for rise in (st.rise_first, not st.rise_first):  # where backing out is out of reach, rise first
            first, second = (up, out) if rise else (out, up)
            mid = down + first
            try:
                m1, q1 = self._move("rise clear" if rise else "back out", q, (down, rot_p), (mid, rot_p),
                                    c.fine_speed_m_s * 1.5)
                m2, _ = self._move("retreat", q1, (mid, rot_p), (mid + second, rot_p), c.speed_m_s)
                return [*segs, m1, m2]
            except PlanError as exc:
                last_error = exc
        raise last_error

    def _nominal_hand_to_hole(self, q_grasp: np.ndarray) -> np.ndarray:
        """The handle hole's centre in the tool frame for a grasp at q_grasp (the human sees it)."""
        mug_pos, mug_rot = self._mug_pose()
        mug = self.cell_config.scene.mug
        hole = mug_pos + mug_rot @ np.array([0.5 * (mug.radius_m + mug.handle_reach_m - mug.handle_bar_radius_m),
                                             0.0, 0.5 * (mug.handle_bottom_m + mug.handle_top_m)])
        pos, rot = self.follower.fk(q_grasp)
        return rot.T @ (hole - pos)

    def _plan_hang(self, q_grasp: np.ndarray, hole_in_tool: np.ndarray) -> list:
        st = self.strategy
        sc = self.cell_config.scene
        origin, axis = self._peg()
        tree = sc.tree
        pos_g, rot_g = self.follower.fk(q_grasp)
        grasp_pt = pos_g + rot_g @ self._offset()
        hole_from_grasp = hole_in_tool - self._offset()  # tool frame
        # Hang orientation: tool x along the peg (hole axis = tool x); of the two, the smaller wrist turn.
        yaw_g = float(np.arctan2(rot_g[1, 0], rot_g[0, 0]))
        base = float(np.arctan2(axis[1], axis[0]))
        options = sorted((base, base + np.pi), key=lambda y: abs(np.angle(np.exp(1j * (y - yaw_g)))))
        if st.hang_flip:
            options = options[::-1]
        last_error = None
        for yaw_h in options:
            rot_h = rot_z(yaw_h) @ DOWN
            try:
                return self._hang_moves(q_grasp, grasp_pt, rot_g, rot_h, hole_from_grasp, origin, axis, tree)
            except PlanError as exc:
                last_error = exc
        raise PlanError(f"hang: {last_error}")

    def _hang_moves(self, q, grasp_pt, rot_g, rot_h, hole_from_grasp, origin, axis, tree) -> list:
        c, st = self.config, self.strategy
        across = np.cross([0.0, 0.0, 1.0], axis)

        def grasp_for_hole(hole):  # where the grasp point goes so that the hole centre is at `hole`
            return hole - rot_h @ hole_from_grasp

        hole_in = origin + axis * (tree.trunk_radius_m + st.hang_depth_m)
        beyond_tip = tree.trunk_radius_m + tree.peg_length_m + c.pre_hang_m
        hole_pre = origin + axis * beyond_tip + across * st.approach_offset_m + np.array([0.0, 0.0, st.approach_rise_m])
        lift = grasp_pt + np.array([0.0, 0.0, c.lift_m])
        clearance = c.transport_clearance_m + (0.10 if st.high_arc else 0.0)
        cross = grasp_for_hole(hole_pre) + np.array([0.0, 0.0, clearance])
        segs = []
        m, q = self._move("lift", q, (grasp_pt, rot_g), (lift, rot_g), c.fine_speed_m_s * 1.5)
        segs.append(m)
        m, q = self._move("transport", q, (lift, rot_g), (cross, rot_h), c.speed_m_s)
        segs.append(m)
        m, q = self._move("lower to the peg", q, (cross, rot_h), (grasp_for_hole(hole_pre), rot_h), c.fine_speed_m_s)
        segs.append(m)
        aligned = grasp_for_hole(origin + axis * (tree.trunk_radius_m + tree.peg_length_m + c.pre_hang_m))
        m, q = self._move("line up with the peg", q, (grasp_for_hole(hole_pre), rot_h), (aligned, rot_h),
                          c.fine_speed_m_s)
        segs.append(m)
        m, q = self._move("slide onto the peg", q, (aligned, rot_h), (grasp_for_hole(hole_in), rot_h),
                          c.fine_speed_m_s)
        segs.append(m)
        segs.append(_Settle("settle on the peg", grasp_for_hole(hole_in), self._dwell()))
        segs.append(_HandStep("open", self._pause()))
        out = grasp_for_hole(hole_in) + np.array([0.0, 0.0, 0.02])
        m, q = self._move("lift off", q, (grasp_for_hole(hole_in), rot_h), (out, rot_h), c.fine_speed_m_s)
        segs.append(m)
        back = out + axis * (tree.peg_length_m + c.pre_hang_m) + np.array([0.0, 0.0, c.retreat_m])
        m, q = self._move("retreat", q, (out, rot_h), (back, rot_h), c.speed_m_s)
        segs.append(m)
        return segs

    # -------------------------------------------------------------------- acting (500 Hz)
    def act(self, state: CellState) -> OperatorAction:
        t = state.t_s
        if self.failure is not None or self.done:
            return OperatorAction(self._push(state, self._hold_q_l, np.zeros(7), self._hold_q_f, 0.0), None,
                                  done=True)
        if self._seg_start is None:
            self._seg_start = t
        seg = self.segments[self._seg_index]
        elapsed = t - self._seg_start
        q_l, dq_l, q_f = self._hold_q_l, np.zeros(7), self._hold_q_f
        finished = False
        if isinstance(seg, _Move):
            q_f, dq_f, q_l, dq_l = seg.sample(elapsed)
            if elapsed >= seg.duration_s:
                dq_l = np.zeros(7)
                finished = elapsed >= seg.duration_s + seg.pause_s
                self._hold_q_l, self._hold_q_f = seg.q_l[-1], seg.q_f[-1]
        elif isinstance(seg, _Settle):
            err = float(np.linalg.norm(self.grasp_point_of(state.follower.q_rad) - seg.target_point))
            slow = float(np.max(np.abs(state.follower.dq_rad_s))) < 0.05
            if seg.settled_at_s is None and ((err <= self.config.settle_tolerance_m and slow)
                                             or elapsed >= self.config.settle_timeout_s):
                self._note(t, f"{seg.label}: follower {err * 1000:.1f} mm from the plan")
                seg.settled_at_s = t
            finished = seg.settled_at_s is not None and t - seg.settled_at_s >= seg.dwell_s - 1e-9
        elif isinstance(seg, _HandStep):
            finished = self._hand_step(seg, state, elapsed)
        push = self._push(state, q_l, dq_l, q_f, self.config.human.correction_gain_per_s)
        hand_cmd = self._hand_command(t)
        if finished and self.failure is None:
            self._advance(t, state)
        return OperatorAction(push, hand_cmd, done=self.done or self.failure is not None)

    def _advance(self, t: float, state: CellState) -> None:
        self._seg_index += 1
        self._seg_start = t
        if self._seg_index >= len(self.segments):
            self.done = True
            self._note(t, "done")

    def _hand_step(self, seg: _HandStep, state: CellState, elapsed: float) -> bool:
        finger = float(np.mean(state.hand.q_rad[1:]))
        contact = self.cell_config.hand.contact_angle_rad
        if seg.label == "close":
            self._hand_velocity = (0.0, self.config.grasp_velocity_rad_s)
            self._finger_hist.append(finger)
            stalled = len(self._finger_hist) > 25 and abs(self._finger_hist[-1] - self._finger_hist[-25]) < 1e-3
            if finger >= self.cell_config.hand.finger_range_rad[1] - 0.05:
                self._hand_velocity = (0.0, 0.0)
                self.failure = "missed the handle: the fingers closed on nothing"
                self._note(state.t_s, self.failure)
                return False
            if stalled and finger >= contact - 0.05:
                if elapsed < 0.6 + seg.pause_s:  # keep squeezing a moment, as a person does
                    return False
                self._hand_velocity = (0.0, 0.0)
                self._finger_hist.clear()
                self._note(state.t_s, "grasped")
                try:
                    q_now = state.follower.q_rad
                    seen = (self._nominal_hand_to_hole(q_now) if self.cell_config.task == "hang"
                            else self._nominal_hand_to_bottom(q_now))
                    self.segments[self._seg_index + 1:] = self._plan_after_grasp(q_now, seen)
                except PlanError as exc:
                    self.failure = f"unreachable after the grasp: {exc}"
                    self._note(state.t_s, self.failure)
                    return False
                self._hold_q_l, self._hold_q_f = state.leader.q_rad.copy(), state.follower.q_rad.copy()
                return True
            return False
        # open
        self._hand_velocity = (0.0, -self.config.open_velocity_rad_s)
        if finger <= 0.3:
            if elapsed < 0.3 + seg.pause_s:
                return False
            self._hand_velocity = (0.0, 0.0)
            return True
        return False

    def _hand_command(self, t: float) -> HandCommandData | None:
        if t + 1e-9 < self._next_hand_cmd_t:
            return None
        self._next_hand_cmd_t = t + 1.0 / self.config.hand_command_rate_hz
        return HandCommandData(t, *self._hand_velocity)

    def _push(self, state: CellState, q_l: np.ndarray, dq_l: np.ndarray, q_f: np.ndarray, gain: float) -> np.ndarray:
        """The human hand's torque on the leader: impedance toward the plan (+ correction) and tremor.

        The correction is what a person does watching the follower: it slowly adds the follower's remaining
        error to where they hold the leader (J1-J4 joint by joint; the wrist by orientation, mapped through
        the exoskeleton's Jacobian, whatever its axes).
        """
        h = self.config.human
        dt = self.cell_config.dynamics.control_period_s
        self._push_count += 1
        if gain > 0 and self._push_count % self._correction_every == 0:
            # Seen and corrected at the teleop device rate, not every 2 ms (a person is slower still).
            ddt = dt * self._correction_every
            err = np.zeros(7)
            err[:4] = q_f[:4] - state.follower.q_rad[:4]
            _, rot_plan = self.follower.fk(q_f)
            _, rot_now = self.follower.fk(state.follower.q_rad)
            w_err = pin.log3(rot_plan @ rot_now.T)
            jac = self.leader.jacobian(state.leader.q_rad)[3:, 4:7]
            err[4:] = jac.T @ np.linalg.solve(jac @ jac.T + 0.05**2 * np.eye(3), w_err)
            self._correction = np.clip(self._correction + gain * ddt * err, -h.correction_limit_rad,
                                       h.correction_limit_rad)
        a = np.exp(-dt / h.tremor_time_constant_s)
        self._tremor = a * self._tremor + np.sqrt(1 - a * a) * self.rng.normal(size=7) * self.tremor_sigma
        lead = state.leader
        tau = self.kh * (q_l + self._correction - lead.q_rad) + self.dh * (dq_l - lead.dq_rad_s) + self._tremor
        return np.clip(tau, -self.max_tau, self.max_tau)

    def _note(self, t: float, text: str) -> None:
        self.log.append(f"t={t:.3f}s {text}")

    @property
    def planned_duration_s(self) -> float:
        total = 0.0
        for seg in self.segments:
            if isinstance(seg, _Move):
                total += seg.duration_s + seg.pause_s
            else:
                total += 0.8
        return total

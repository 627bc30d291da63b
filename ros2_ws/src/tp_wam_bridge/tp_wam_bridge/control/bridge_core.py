"""The bridge core: one 500 Hz control cycle for the whole cell, ROS-free.

`BridgeCore.control(state)` (the cell_io Controller) turns the measured CellState into a CellCommand:
- TELEOP: bilateral coupling (coupling.py); POLICY: the chunk executor (executor.py), sharing J1-J4 with the
  operator through the lab's authority law (authority.py); HOLD / ESTOP: a jerk-limited stop from the last
  setpoint, then hold. The leader follows the follower in every mode but ESTOP.
- Arbitration (arbitration.py) runs at 10 Hz of the state's own clock (`t_s`), and at once on urgent events:
  a mode request, an e-stop, the leader link dropping or coming back, the follower state going stale.
- Transitions never make the setpoint jump: entering POLICY seeds the executor with the measured state (its
  first setpoint is the measured position); entering HOLD/ESTOP brakes from the last setpoint; entering TELEOP
  approaches the leader jerk-limited from the last setpoint; gains move linearly to the new mode's over
  `gain_ramp_s`. Link loss zeroes the coupling and holds in the cycle it is detected.

The other entry points are thread-safe (the ROS node calls them from callbacks while the loop thread runs
`control`): `on_chunk`, `on_policy_status` (the policy node's liveness: POLICY holds when it stops, see
arbitration.py), `on_hand_command`, `request_mode`, `estop`, and the snapshots `arbitration_state`,
`applied_hand_command`, `status`. Inputs take effect at the next cycle.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from tp_wam_bridge.cell_io import ArmState, CellCommand, CellState
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.control.arbitration import ArbitrationInputs, Arbitrator, ModeChange, chunk_problem
from tp_wam_bridge.control.authority import TakeoverEstimator
from tp_wam_bridge.control.config import BridgeConfig
from tp_wam_bridge.control.coupling import ARM, TeleopCoupling
from tp_wam_bridge.control.diagnostics import RingRecord, Summary
from tp_wam_bridge.control.executor import ChunkExecutor, ChunkRejected, ExecutorStatus
from tp_wam_bridge.control.link import LinkMonitor
from tp_wam_bridge.control.setpoint import (
    JointReference,
    blend_references,
    clamp_for_torque,
    clamp_to_limits,
    clip,
    reference,
)
from tp_wam_bridge.control.trajectory import JerkLimitedStream
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import (
    ArbitrationData,
    ChunkData,
    HandCommandData,
    SetModeRequest,
    SetModeResponse,
)

log = logging.getLogger("tp_wam_bridge.bridge")

COST_COLUMNS = ("t_s", "coupling_s", "executor_s", "arbitration_s", "total_s")


@dataclass(frozen=True)
class BridgeStatus:
    """A snapshot of everything the bridge knows about itself, for diagnostics and tests."""

    t_s: float
    mode: Mode
    requested_mode: Mode
    reason: str
    cycles: int
    leader_linked: bool
    follower_fresh: bool  # fresh follower state within arbitration.follower_timeout_s
    leader_engaged: bool
    link_losses: int
    coupling_phase: str
    executor: ExecutorStatus
    chunks_accepted: int
    chunks_rejected: int
    rejected_by_kind: dict
    last_reject_reason: str
    authority: np.ndarray  # per joint J1-J4
    takeover: float
    wrist_error_rad: float  # leader vs follower wrist orientation
    follower_reference: JointReference | None


class BridgeCore:
    def __init__(self, config: BridgeConfig, spec: CellSpec, follower_model, leader_model):
        self.config = config
        self.spec = spec
        self.follower_model = follower_model
        self.leader_model = leader_model
        nf, nl = len(spec.follower.joints), len(spec.leader.joints)
        if follower_model.nq != nf or nf != 7:
            raise ValueError(f"cell spec {spec.name!r} names {nf} follower joints, the follower model has "
                             f"{follower_model.nq}; the bridge drives a 7-DoF follower")
        if leader_model.nq != nl or nl != 7:
            raise ValueError(f"cell spec {spec.name!r} names {nl} leader joints, the leader model has "
                             f"{leader_model.nq}; the bridge expects 4 arm + 3 wrist leader joints")
        rate = config.loop.rate_hz or spec.control_rate_hz
        self.period_s = 1.0 / rate
        self.lower = np.asarray(follower_model.lower_rad, dtype=np.float64)
        self.upper = np.asarray(follower_model.upper_rad, dtype=np.float64)
        hand_max = config.hand.max_velocity_rad_s or spec.hand.max_velocity_rad_s
        self.hand_max_velocity_rad_s = float(hand_max)

        arb = config.arbitration
        self.coupling = TeleopCoupling(config.teleop, follower_model, leader_model, self.period_s,
                                       push_model_compensation=arb.push_model_compensation,
                                       push_accel_filter_s=arb.push_accel_filter_s)
        self.executor = ChunkExecutor(config.executor, spec.follower.joints, self.lower, self.upper,
                                      self.period_s, self.hand_max_velocity_rad_s, follower_model)
        self.takeover = TakeoverEstimator(arb.takeover_tau_max_nm, arb.takeover_authority, arb.push_filter_s,
                                          self.period_s, arb.authority_normalized, arb.push_deadband_nm)
        self.arbitrator = Arbitrator(Mode[arb.initial_mode], arb.auto_resume_teleop)
        self.leader_link = LinkMonitor(config.teleop.link_timeout_s, config.teleop.relink_after_s, "leader")
        self.follower_link = LinkMonitor(arb.follower_timeout_s, 0.0, "follower")
        hold = config.hold
        self.hold_stream = JerkLimitedStream(7, self.period_s, np.full(7, 10.0), hold.max_acceleration_rad_s2,
                                             hold.max_jerk_rad_s3)
        self._caps = {
            Mode.TELEOP: np.asarray(config.teleop.follower_torque_cap_nm, dtype=np.float64),
            Mode.POLICY: np.asarray(config.executor.torque_cap_nm, dtype=np.float64),
            Mode.HOLD: np.asarray(hold.torque_cap_nm, dtype=np.float64),
            Mode.ESTOP: np.asarray(hold.torque_cap_nm, dtype=np.float64),
        }
        self._hold_kp = np.asarray(hold.kp, dtype=np.float64)
        self._hold_kd = np.asarray(hold.kd, dtype=np.float64)
        self._tel_kp = np.asarray(config.teleop.follower_kp, dtype=np.float64)
        self._tel_kd = np.asarray(config.teleop.follower_kd, dtype=np.float64)

        # Inputs from other threads, taken at the start of each cycle.
        self._lock = threading.Lock()
        self._pending_chunks: deque = deque(maxlen=8)
        self._device_hand: HandCommandData | None = None
        self._policy_status_s = -math.inf  # when the policy node's last status arrived (bridge clock)
        self._forget_chunk = False  # POLICY requested: drop the chunk in use at the next cycle
        self._urgent = True

        # Cycle state.
        self.cycles = 0
        self._t = math.nan
        self._next_tick_s = -math.inf
        self._last_ref: JointReference | None = None
        self._ramp_from: tuple[np.ndarray, np.ndarray] | None = None
        self._ramp_t0 = 0.0
        self._leader_engaged = False
        self._leader_scale = 0.0
        self._wrist_error = 0.0
        self._policy_authority = 0.0
        self._applied_hand = HandCommandData(0.0, 0.0, 0.0)
        self.costs = RingRecord(COST_COLUMNS, config.loop.record_cycles)
        self._arbitration = self._arbitration_snapshot(0.0)
        self._reject_log_t: dict[str, float] = {}
        self._policy_first: JointReference | None = None
        self._shared_cap: np.ndarray | None = None
        self._finite: dict[str, ArmState] = {}

    # ================================================================================== thread-safe inputs
    def on_chunk(self, chunk: ChunkData) -> bool:
        """Queue a chunk for the next cycle; a structurally invalid one is rejected (counted, logged) here."""
        try:
            prepared = self.executor.check_structure(chunk)
        except ChunkRejected as exc:
            with self._lock:
                self.executor.reject(exc)
            self._log_reject(exc)
            return False
        with self._lock:
            self._pending_chunks.append(prepared)
        return True

    def on_policy_status(self, received_s: float) -> None:
        """The policy node's status arrived at `received_s` (the bridge's clock, not the sender's: a policy on
        another PC may have another clock). Without one for arbitration.policy_timeout_s POLICY holds."""
        if math.isfinite(received_s):
            with self._lock:
                self._policy_status_s = max(self._policy_status_s, float(received_s))

    def on_hand_command(self, command: HandCommandData) -> None:
        """The teleop device's hand command (/bhand/command), applied in TELEOP."""
        if not (math.isfinite(command.spread_velocity_rad_s) and math.isfinite(command.grasp_velocity_rad_s)):
            log.warning("hand command ignored: not finite (%s)", command)
            return
        with self._lock:
            self._device_hand = command

    def request_mode(self, request: SetModeRequest) -> SetModeResponse:
        with self._lock:
            arb = self._arbitration
            t = self._t if math.isfinite(self._t) else 0.0
            refused = self.arbitrator.estop_latched and not request.reset_estop
            if request.mode == Mode.POLICY and self.arbitrator.mode != Mode.POLICY and not refused:
                # The chunks so far were planned while another source drove the arm (an operator, HOLD): they
                # assume motion that did not happen. POLICY starts from a chunk that arrives after this request.
                self._forget_chunk = True
                self._pending_chunks.clear()
                problem = "waiting for a chunk planned after this request"
            else:
                problem = chunk_problem(self._arbitration_inputs(t))
            response = self.arbitrator.request(request, arb.leader_linked, problem)
            self._urgent = True
        log.info("SetMode %s (reset_estop=%s, %r): %s", request.mode.name, request.reset_estop, request.reason,
                 response.message)
        return response

    def estop(self, reason: str = "e-stop") -> None:
        """Latch ESTOP (effective from the next cycle); only SetMode with reset_estop leaves it."""
        with self._lock:
            self.arbitrator.latch_estop(reason)
            self._urgent = True
        log.warning("e-stop latched: %s", reason)

    # ================================================================================== snapshots
    def arbitration_state(self) -> ArbitrationData:
        return self._arbitration

    def applied_hand_command(self) -> HandCommandData:
        return self._applied_hand

    @property
    def mode(self) -> Mode:
        return self.arbitrator.mode

    def mode_history(self) -> list[ModeChange]:
        with self._lock:
            return list(self.arbitrator.history)

    def status(self) -> BridgeStatus:
        with self._lock:
            ex = self.executor
            t = self._t
            return BridgeStatus(
                t_s=t,
                mode=self.arbitrator.mode,
                requested_mode=self.arbitrator.requested,
                reason=self.arbitrator.reason,
                cycles=self.cycles,
                leader_linked=self.leader_link.linked,
                follower_fresh=self.follower_link.linked,
                leader_engaged=self._leader_engaged,
                link_losses=self.leader_link.losses,
                coupling_phase=self.coupling.phase,
                executor=ex.status(t),
                chunks_accepted=ex.counters.accepted,
                chunks_rejected=ex.counters.rejected,
                rejected_by_kind=dict(ex.counters.rejected_by_kind),
                last_reject_reason=ex.counters.last_reject_reason,
                authority=self.takeover.authority.copy(),
                takeover=self.takeover.takeover,
                wrist_error_rad=self._wrist_error,
                follower_reference=self._last_ref,
            )

    def cost_summary(self) -> dict[str, Summary]:
        """Per-cycle compute cost of each part [s] over the recorded cycles."""
        return {c: self.costs.summary(c) for c in COST_COLUMNS[1:]}

    # ================================================================================== the cycle
    def control(self, state: CellState) -> CellCommand:
        t0 = time.perf_counter()
        t = float(state.t_s)
        # The link monitors judge the raw samples (a non-finite one is not fresh); the control laws only ever
        # see the last finite one, so a sensor glitch cannot put a NaN into a command.
        link_event = self.leader_link.update(t, state.leader)
        follower_event = self.follower_link.update(t, state.follower)
        fol = self._last_finite("follower", state.follower)
        lead = self._last_finite("leader", state.leader)
        if fol is None:
            raise ValueError(f"the first follower state (t={t:.3f} s) is not finite: {state.follower}")
        if lead is None:
            lead = ArmState(-math.inf, np.zeros(len(self.spec.leader.joints)), np.zeros(len(self.spec.leader.joints)))
        state = CellState(t, fol, lead, state.hand)
        with self._lock:
            if self._forget_chunk:
                self.executor.forget()
                self._forget_chunk = False
            chunks = list(self._pending_chunks)
            self._pending_chunks.clear()
            device_hand = self._device_hand
            urgent = self._urgent
            self._urgent = False
        self._t = t
        if self._last_ref is None:
            # First cycle: HOLD starts where the arm is.
            self.hold_stream.reset(clamp_to_limits(fol.q_rad, self.lower, self.upper))
            self.hold_stream.brake()

        if link_event.lost:
            log.warning("%s", self.leader_link.last_reason)
            self.arbitrator.on_link_lost()
        urgent = urgent or link_event.lost or link_event.restored or follower_event.lost or follower_event.restored

        # ---------------------------------------------------------------- chunks
        te = time.perf_counter()
        for prepared in chunks:
            try:
                with self._lock:
                    self.executor.offer(prepared, t)
                # A policy waiting in HOLD for its chunk starts now, not at the next 10 Hz tick.
                urgent = urgent or (self.arbitrator.requested == Mode.POLICY and self.arbitrator.mode != Mode.POLICY)
            except ChunkRejected as exc:
                self._log_reject(exc)
        executor_s = time.perf_counter() - te

        # ---------------------------------------------------------------- arbitration
        ta = time.perf_counter()
        timeout = self.config.arbitration.policy_timeout_s
        if timeout > 0 and self.arbitrator.mode == Mode.POLICY and t - self._policy_status_s > timeout:
            urgent = True  # a silent policy node holds the arm in this cycle, not at the next 10 Hz step
        tick = t >= self._next_tick_s - 1e-9
        if tick:
            period = 1.0 / self.config.arbitration.rate_hz
            self._next_tick_s = max(self._next_tick_s + period, t + 0.5 * period) if math.isfinite(
                self._next_tick_s) else t + period
        if tick or urgent:
            with self._lock:
                change = self.arbitrator.step(self._arbitration_inputs(t))
            if change is not None:
                self._enter(change, state)
        arbitration_s = time.perf_counter() - ta
        mode = self.arbitrator.mode

        # ---------------------------------------------------------------- follower
        tc = time.perf_counter()
        coupling_s = 0.0
        if mode == Mode.TELEOP:
            ref = self.coupling.follower_reference(t, lead, fol)
            coupling_s += time.perf_counter() - tc
            self._policy_authority = 0.0
        elif mode == Mode.POLICY:
            tx = time.perf_counter()
            if self._policy_first is not None:
                pol = self._policy_first
                self._policy_first = None
            else:
                pol = self.executor.step(t, fol.q_rad, fol.dq_rad_s, integrate=self._integrate_mask())
            executor_s += time.perf_counter() - tx
            tc = time.perf_counter()
            ref = self._share_with_operator(t, pol, lead, fol)
            coupling_s += time.perf_counter() - tc
        else:
            self._policy_first = None
            sp = self.hold_stream.step()
            ref = reference(sp.q_rad, sp.dq_rad_s, self._hold_kp, self._hold_kd)
            self._policy_authority = 0.0
        cap = self._shared_cap if mode == Mode.POLICY and self._shared_cap is not None else self._caps[mode]
        ref = self._finish(t, ref, fol, cap)
        self._last_ref = ref

        # ---------------------------------------------------------------- leader
        tl = time.perf_counter()
        active = self.leader_link.linked and mode != Mode.ESTOP
        out = self.coupling.leader_output(t, lead, fol, active)
        self._leader_engaged = out.engaged
        self._leader_scale = out.scale
        self._wrist_error = out.wrist_error_rad
        self.takeover.update(out.push_nm if out.engaged else np.zeros(4))
        coupling_s += time.perf_counter() - tl

        # ---------------------------------------------------------------- hand
        hand = self._hand_command(t, mode, device_hand)
        self._applied_hand = hand

        self.cycles += 1
        self._arbitration = self._arbitration_snapshot(t)
        self.costs.append(t, coupling_s, executor_s, arbitration_s, time.perf_counter() - t0)
        return CellCommand(follower=ref.to_command(), leader=out.command, hand=hand)

    # ================================================================================== transitions
    def _enter(self, change: ModeChange, state: CellState) -> None:
        t = change.t_s
        fol = state.follower
        last = self._last_ref
        seed_q = fol.q_rad.copy() if last is None else last.q_rad.copy()
        seed_dq = np.zeros_like(seed_q) if last is None else last.dq_rad_s.copy()
        if not (np.isfinite(seed_q).all() and np.isfinite(seed_dq).all()):
            seed_q, seed_dq = fol.q_rad.copy(), np.zeros_like(fol.q_rad)
        if change.previous == Mode.POLICY:
            self.executor.deactivate()
        if change.mode != Mode.TELEOP:
            self.coupling.disengage()
        if change.mode == Mode.POLICY:
            self._policy_first = self.executor.activate(t, fol.q_rad, fol.dq_rad_s)
            # The push estimate restarts from zero so the first POLICY setpoint is the measured state.
            self.takeover.reset()
        elif change.mode == Mode.TELEOP:
            self.coupling.engage(seed_q, seed_dq)
        else:
            self.hold_stream.reset(clamp_to_limits(seed_q, self.lower, self.upper), seed_dq)
            self.hold_stream.brake()
        if last is not None:
            self._ramp_from = (last.kp.copy(), last.kd.copy(), self._caps[change.previous])
            self._ramp_t0 = t

    def _integrate_mask(self) -> np.ndarray | bool:
        """Where the executor's integral may grow this cycle (elsewhere it only unwinds): not while the gains
        still ramp in after a mode change, and not on a joint the operator leans on (J1-J4 with the policy's
        authority below executor.integral_min_authority): the policy must not wind up against the operator."""
        if self._ramp_from is not None:
            return False
        if not (self.leader_link.linked and self._leader_engaged):
            return True
        a = self.takeover.authority
        floor = self.config.executor.integral_min_authority
        if a.min() >= floor:
            return True
        mask = np.ones(7, dtype=bool)
        mask[ARM] = a >= floor
        return mask

    def _share_with_operator(self, t: float, pol: JointReference, lead: ArmState, fol: ArmState) -> JointReference:
        """Lab authority law: J1-J4 get a of the policy's PD torque and 1 - a of the teleop coupling's."""
        self._shared_cap = None
        if not (self.leader_link.linked and self._leader_engaged):
            self._policy_authority = 1.0
            return pol
        a = self.takeover.authority
        self._policy_authority = float(np.min(a))
        if self._policy_authority > 1.0 - 1e-3:
            # Nobody pushes: a teleop share under 0.1 % is not worth computing.
            return pol
        # Only J1-J4 are shared (the wrist's weight is 0), so the teleop side needs no wrist solution.
        q_t = pol.q_rad.copy()
        dq_t = pol.dq_rad_s.copy()
        q_t[ARM] = lead.q_rad[ARM]
        dq_t[ARM] = lead.dq_rad_s[ARM]
        tel = reference(q_t, dq_t, self._tel_kp, self._tel_kd)
        w = np.zeros(7)
        w[ARM] = 1.0 - a
        # The torque cap is shared like the torque: the operator's share may use the teleop caps.
        self._shared_cap = (1.0 - w) * self._caps[Mode.POLICY] + w * self._caps[Mode.TELEOP]
        return blend_references(w, pol, tel)

    def _finish(self, t: float, ref: JointReference, fol: ArmState, cap: np.ndarray) -> JointReference:
        """Gain ramp after a mode change, then the last safety pass: torque cap and joint limits."""
        if self._ramp_from is not None:
            ramp_s = self.config.arbitration.gain_ramp_s
            s = 1.0 if ramp_s <= 0 else min(1.0, (t - self._ramp_t0) / ramp_s)
            if s >= 1.0:
                self._ramp_from = None
            else:
                kp0, kd0, cap0 = self._ramp_from
                ref = JointReference(ref.q_rad, ref.dq_rad_s, (1 - s) * kp0 + s * ref.kp, (1 - s) * kd0 + s * ref.kd,
                                     ref.tau_ff_nm)
                cap = (1 - s) * cap0 + s * cap
        ref, _ = clamp_for_torque(ref, fol.q_rad, fol.dq_rad_s, cap)
        return ref.with_q(clamp_to_limits(ref.q_rad, self.lower, self.upper))

    # ================================================================================== helpers
    def _last_finite(self, which: str, arm: ArmState) -> ArmState | None:
        if np.isfinite(arm.q_rad).all() and np.isfinite(arm.dq_rad_s).all():
            self._finite[which] = arm
            return arm
        return self._finite.get(which)

    def _arbitration_inputs(self, t: float) -> ArbitrationInputs:
        return ArbitrationInputs(
            t_s=t,
            leader_linked=self.leader_link.linked,
            follower_ok=self.follower_link.linked,
            follower_reason=self.follower_link.last_reason,
            chunk_age_s=self.executor.chunk_age_s(t),
            chunk_timeout_s=self.config.executor.chunk_timeout_s,
            taken_over=self.takeover.taken_over and self._leader_engaged,
            takeover_reason=self.takeover.describe(),
            chunk_time_left_s=self.executor.time_left_s(t),
            used_up_grace_s=self.config.executor.used_up_grace_s,
            policy_silent_s=t - self._policy_status_s,
            policy_timeout_s=self.config.arbitration.policy_timeout_s,
        )

    def _hand_command(self, t: float, mode: Mode, device: HandCommandData | None) -> HandCommandData:
        spread = grasp = 0.0
        if mode == Mode.TELEOP and device is not None:
            timeout = self.config.hand.command_timeout_s
            if timeout <= 0 or t - device.stamp_s <= timeout:
                spread, grasp = device.spread_velocity_rad_s, device.grasp_velocity_rad_s
        elif mode == Mode.POLICY:
            cmd = self.executor.hand_command(t)
            if cmd is not None:
                spread, grasp = float(cmd[0]), float(cmd[1])
        vmax = self.hand_max_velocity_rad_s
        return HandCommandData(t, float(clip(spread, -vmax, vmax)), float(clip(grasp, -vmax, vmax)))

    def _arbitration_snapshot(self, t: float) -> ArbitrationData:
        arb = self.arbitrator
        return ArbitrationData(
            stamp_s=t,
            mode=arb.mode,
            requested_mode=arb.requested,
            reason=arb.reason,
            last_change_s=arb.last_change_s,
            transitions=arb.transitions,
            leader_linked=self.leader_link.linked,
            chunk_age_s=float(self.executor.chunk_age_s(t)),
            takeover=self.takeover.takeover,
            policy_authority=self._policy_authority if arb.mode == Mode.POLICY else 0.0,
            rejected_chunks=self.executor.counters.rejected,
        )

    def _log_reject(self, exc: ChunkRejected) -> None:
        # At 10 Hz a stale policy would log every chunk: once per kind per second (wall clock) is enough.
        now = time.monotonic()
        last = self._reject_log_t.get(exc.kind, -math.inf)
        if now - last >= 1.0:
            self._reject_log_t[exc.kind] = now
            log.warning("%s (%d rejected so far)", exc, self.executor.counters.rejected)

"""Arbitration: which source commands the follower (TELEOP, POLICY, HOLD, ESTOP), and why.

`decide_mode` is the whole policy, a pure function of the requested mode and the cell's condition, in priority
order: a latched e-stop; a stale follower state; an explicit HOLD; TELEOP (needs the leader link); POLICY (an
operator takeover hands the arm to TELEOP; it holds without a chunk, when the policy node went silent, when the
chunk in use is stale, and when its executed rows are used up with no successor). The `Arbitrator` keeps the state
around it: the requested mode (SetMode), the e-stop latch (only `reset_estop` clears it), the current mode, the
reason and time of the last change and the number of changes. The bridge core steps it at 10 Hz and at once on
urgent events (requests, e-stop, link changes).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import SetModeRequest, SetModeResponse

log = logging.getLogger("tp_wam_bridge.arbitration")


@dataclass(frozen=True)
class ArbitrationInputs:
    t_s: float
    leader_linked: bool
    follower_ok: bool
    follower_reason: str
    chunk_age_s: float  # negative: no valid chunk yet
    chunk_timeout_s: float
    taken_over: bool
    takeover_reason: str = ""
    # Receding horizon: time until the last executed row of the chunk in use (negative: past it; nan: none) and
    # how long past it the chunk may still run.
    chunk_time_left_s: float = math.nan
    used_up_grace_s: float = math.inf
    # Liveness of the policy node: time since its last status arrived (inf: never) and the limit (0: no check).
    policy_silent_s: float = 0.0
    policy_timeout_s: float = 0.0


def chunk_problem(inputs: ArbitrationInputs) -> str | None:
    """Why the chunk in use cannot drive the arm now (None: it can): none yet, a silent policy node, a stale chunk,
    executed rows used up."""
    if inputs.chunk_age_s < 0:
        return "waiting for a first valid chunk (one planned after the request)"
    if inputs.policy_timeout_s > 0 and not inputs.policy_silent_s <= inputs.policy_timeout_s:
        silent = ("no policy status received yet" if math.isinf(inputs.policy_silent_s)
                  else f"no policy status for {inputs.policy_silent_s:.2f} s")
        return f"policy node silent: {silent} (limit {inputs.policy_timeout_s:.2f} s)"
    if inputs.chunk_age_s > inputs.chunk_timeout_s:
        return f"chunk stale: age {inputs.chunk_age_s:.2f} s > {inputs.chunk_timeout_s:.2f} s"
    if inputs.chunk_time_left_s < -inputs.used_up_grace_s:
        return (f"chunk used up: its executed rows ended {-inputs.chunk_time_left_s:.2f} s ago with no successor "
                f"(grace {inputs.used_up_grace_s:.2f} s)")
    return None


@dataclass(frozen=True)
class ModeChange:
    t_s: float
    previous: Mode
    mode: Mode
    reason: str


def decide_mode(requested: Mode, estop_latched: bool, inputs: ArbitrationInputs) -> tuple[Mode, str, Mode]:
    """(mode, reason, requested mode afterwards) for the current condition of the cell."""
    if estop_latched:
        return Mode.ESTOP, "e-stop latched", requested
    if not inputs.follower_ok:
        return Mode.HOLD, inputs.follower_reason or "follower state stale", requested
    if requested == Mode.HOLD:
        return Mode.HOLD, "HOLD requested", requested
    if requested == Mode.TELEOP:
        if not inputs.leader_linked:
            return Mode.HOLD, "TELEOP requested but the leader link is down", requested
        return Mode.TELEOP, "TELEOP: leader linked", requested
    # POLICY requested
    if inputs.taken_over and inputs.leader_linked:
        return Mode.TELEOP, inputs.takeover_reason or "operator takeover", Mode.TELEOP
    problem = chunk_problem(inputs)
    if problem is not None:
        return Mode.HOLD, f"POLICY requested: {problem}" if inputs.chunk_age_s < 0 else problem, requested
    return Mode.POLICY, f"POLICY: fresh chunk (age {inputs.chunk_age_s:.2f} s)", requested


class Arbitrator:
    def __init__(self, initial_request: Mode, auto_resume_teleop: bool = True, history: int = 256):
        self.requested = Mode(initial_request)
        self.mode = Mode.HOLD
        self.reason = "bridge started"
        self.last_change_s = 0.0
        self.transitions = 0
        self.estop_latched = False
        self.auto_resume_teleop = auto_resume_teleop
        self.history: deque[ModeChange] = deque(maxlen=history)
        self._request_reason = ""

    # ------------------------------------------------------------------------------------------ requests
    def request(self, req: SetModeRequest, leader_linked: bool, chunk_problem: str | None) -> SetModeResponse:
        """chunk_problem: why the chunk in use could not drive the arm now (None: it could)."""
        who = f" ({req.reason})" if req.reason else ""
        if req.mode == Mode.ESTOP:
            self.latch_estop(f"e-stop requested{who}")
            return SetModeResponse(True, Mode.ESTOP, "e-stop latched; leave it with reset_estop")
        if self.estop_latched:
            if not req.reset_estop:
                return SetModeResponse(False, Mode.ESTOP, "e-stop is latched: set reset_estop to leave it")
            self.estop_latched = False
            self._request_reason = f"e-stop reset{who}"
        else:
            self._request_reason = f"{req.mode.name} requested{who}"
        self.requested = Mode(req.mode)
        if req.mode == Mode.POLICY and chunk_problem is not None:
            note = f"accepted: holding until a fresh valid chunk from a live policy arrives ({chunk_problem})"
        elif req.mode == Mode.TELEOP and not leader_linked:
            note = "accepted: holding until the leader link is up"
        else:
            note = "accepted"
        return SetModeResponse(True, self.requested, note)

    def latch_estop(self, reason: str) -> None:
        self.estop_latched = True
        self._request_reason = reason

    def on_link_lost(self) -> None:
        if not self.auto_resume_teleop and self.requested == Mode.TELEOP:
            self.requested = Mode.HOLD

    # ------------------------------------------------------------------------------------------ decisions
    def step(self, inputs: ArbitrationInputs) -> ModeChange | None:
        mode, reason, self.requested = decide_mode(self.requested, self.estop_latched, inputs)
        handled_request = bool(self._request_reason)
        if handled_request and mode != self.mode:
            reason = f"{reason} [{self._request_reason}]"
        self._request_reason = ""
        if mode == self.mode:
            if handled_request:
                # A request that leaves the mode as it is still changes why it is so ("waiting for a chunk").
                self.reason = reason
            return None
        change = ModeChange(inputs.t_s, self.mode, mode, reason)
        self.mode = mode
        self.reason = reason
        self.last_change_s = inputs.t_s
        self.transitions += 1
        self.history.append(change)
        log.info("mode %s -> %s at t=%.3f s: %s", change.previous.name, mode.name, inputs.t_s, reason)
        return change

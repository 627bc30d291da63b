"""BarrettHand BH8-262 serial protocol: supervisory command lines, replies, errors, RealTime velocity blocks.

Supervisory mode (wam_facts.md): ASCII commands ending in CR; the hand echoes the command, prints its answer
(if any) and then the prompt "=> "; an error is answered "ERR <n>". A command is an optional motor prefix
(1, 2, 3 = fingers, S = spread, G = all fingers, none = all motors) and a verb: HI (initialize; must come
first), C / O (close / open), M <counts> (move), IC / IO <counts> (step close / open), T (stop), TC / TO
(torque close / open), FGET / FSET <property> [value] (motor properties, e.g. P = position in encoder counts),
PGET / PSET (global properties), RESET, LOOP (enter RealTime mode).

RealTime mode is where velocity control works on the BH8-262. The block layout used here, with the loop
properties set to velocity control (LCV 1) and absolute-position feedback (LFAP 1) for the motors F1, F2, F3,
S in that order:
    host -> hand   b"C" + one signed byte per motor: velocity in units of LCVC encoder counts per 10 ms
    hand -> host   b"*" + one big-endian uint16 per motor: absolute position [encoder counts]
    host -> hand   b"\x1b" (ESC) leaves RealTime mode; the hand answers with the prompt.
The block layout follows the BH8-262 manual's RealTime chapter as summarised in the lab's notes; check it
against the manual of the hand on the cell before the first run (it lives in `RealTimeFormat` only).
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass

import numpy as np

PROMPT = b"=> "
CR = b"\r"
MOTORS = ("1", "2", "3", "S")  # order of positions and velocities everywhere in this package
ALL_PREFIX = "123S"
ESC = b"\x1b"
_ERR = re.compile(r"ERR\s*(-?\d+)")


class BH8Error(RuntimeError):
    """The hand answered ERR n."""

    def __init__(self, code: int, command: str, reply: str = ""):
        self.code = code
        self.command = command
        super().__init__(f"BarrettHand answered ERR {code} to {command!r}" + (f" ({reply})" if reply else ""))


class BH8Timeout(TimeoutError):
    """No complete reply within the timeout."""


class BH8Disconnected(ConnectionError):
    """The serial port is gone (unplugged, closed, hung up)."""


@dataclass(frozen=True)
class HandCalibration:
    """Encoder counts <-> joint angles of the BH8-262 (fingers: proximal joint; spread: both outer fingers)."""

    finger_counts: int = 17800  # fully closed
    finger_range_rad: float = 2.443
    spread_counts: int = 3150  # fully spread
    spread_range_rad: float = 3.14159

    def counts_per_rad(self) -> np.ndarray:
        f = self.finger_counts / self.finger_range_rad
        return np.array([f, f, f, self.spread_counts / self.spread_range_rad])

    def max_counts(self) -> np.ndarray:
        return np.array([self.finger_counts] * 3 + [self.spread_counts])


def format_command(verb: str, prefix: str = "", *args) -> bytes:
    """b'<prefix><verb> <args>\\r', e.g. format_command('FGET', '123S', 'P') -> b'123SFGET P\\r'."""
    text = f"{prefix}{verb}" + "".join(f" {a}" for a in args)
    if "\r" in text or "\n" in text:
        raise ValueError(f"a BarrettHand command cannot contain line breaks: {text!r}")
    return text.encode("ascii") + CR


def parse_reply(command: str, raw: bytes) -> str:
    """The answer part of a supervisory reply (echo and prompt removed); raises BH8Error on ERR n."""
    text = raw.decode("ascii", errors="replace")
    if text.endswith(PROMPT.decode()):
        text = text[: -len(PROMPT)]
    text = text.replace("\r", "\n")
    lines = [ln.strip() for ln in text.split("\n")]
    if lines and lines[0] == command.strip():
        lines = lines[1:]
    answer = " ".join(ln for ln in lines if ln)
    m = _ERR.search(answer)
    if m:
        raise BH8Error(int(m.group(1)), command, answer)
    return answer


def parse_ints(answer: str, expected: int, command: str) -> list[int]:
    try:
        values = [int(v) for v in answer.split()]
    except ValueError:
        raise BH8Error(-1, command, f"expected {expected} integers, got {answer!r}") from None
    if len(values) != expected:
        raise BH8Error(-1, command, f"expected {expected} values, got {len(values)}: {answer!r}")
    return values


@dataclass(frozen=True)
class RealTimeFormat:
    """RealTime block layout (see the module docstring); velocities in LCVC units, positions in counts."""

    motors: tuple[str, ...] = MOTORS
    lcvc: int = 1  # loop control velocity coefficient: counts per cycle per velocity unit
    # One velocity unit = lcvc counts per this period: 100 counts/s, i.e. ~0.014 rad/s on a finger, 0.1 rad/s on
    # the spread, and at most 127 units = 1.74 rad/s on a finger.
    control_period_s: float = 0.01

    @property
    def feedback_size(self) -> int:
        return 1 + 2 * len(self.motors)

    def setup_commands(self) -> list[bytes]:
        prefix = "".join(self.motors)
        return [
            format_command("FSET", prefix, "LCV", 1, "LCVC", self.lcvc, "LCPG", 0, "LFV", 0, "LFAP", 1, "LFS", 0,
                           "LFT", 0),
        ]

    def loop_command(self) -> bytes:
        return format_command("LOOP", "".join(self.motors))

    def counts_s_per_unit(self) -> float:
        return self.lcvc / self.control_period_s

    def encode_control(self, velocity_counts_s: np.ndarray) -> bytes:
        units = np.clip(np.round(np.asarray(velocity_counts_s, dtype=np.float64) / self.counts_s_per_unit()), -127,
                        127).astype(np.int8)
        return b"C" + units.tobytes()

    def decode_control(self, block: bytes) -> np.ndarray:
        """Velocity [counts/s] of a control block (the simulated hand's side)."""
        if len(block) != 1 + len(self.motors) or block[:1] != b"C":
            raise ValueError(f"bad RealTime control block {block!r}")
        return np.frombuffer(block[1:], dtype=np.int8).astype(np.float64) * self.counts_s_per_unit()

    def encode_feedback(self, positions_counts: np.ndarray) -> bytes:
        pos = np.clip(np.round(positions_counts), 0, 65535).astype(">u2")
        return b"*" + pos.tobytes()

    def decode_feedback(self, block: bytes) -> np.ndarray:
        if len(block) != self.feedback_size or block[:1] != b"*":
            raise BH8Error(-2, "RealTime block", f"bad feedback block {block!r}")
        return np.array(struct.unpack(f">{len(self.motors)}H", block[1:]), dtype=np.float64)

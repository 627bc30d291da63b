"""The bridge <-> real-time server datagram protocol, version 1 (specification: docs/udp_protocol.md).

One STATE datagram per server cycle (server -> bridge) and one COMMAND datagram per bridge cycle
(bridge -> server), both little-endian, each self-contained, with a sequence number (newest wins: a datagram
not newer than the last accepted one is dropped), the sender's stamp, an acknowledgement of the other side's
newest sequence and a CRC-32 over everything before it.

    header  (32 B)  magic b"TPWB" | version u16 = 1 | kind u16 (1 STATE, 2 COMMAND, 3 HELLO) |
                    sequence u64 | stamp_ns i64 | ack u64
    HELLO           (no body) the bridge asks the server to stream STATE to its address
    STATE           flags u32 | n_follower u8 | n_leader u8 | n_hand u8 | reserved u8 |
                    follower q, dq, tau (3 n_follower f64) | leader q, dq, tau (3 n_leader f64) |
                    hand q, dq (2 n_hand f64)
    COMMAND         flags u32 | n_follower u8 | n_leader u8 | follower fields u8 | leader fields u8 |
                    follower arrays (n_follower f64 each, in field-bit order) | leader arrays |
                    [hand spread, grasp velocity (2 f64) if HAND_COMMAND]
    trailer (4 B)   crc32 u32 (zlib.crc32 of all preceding bytes)

Field bits of an arm command (ArmCommand of cell_io): TAU 1, Q_REF 2, DQ_REF 4, KP 8, KD 16; an absent field is
None (no PD term without q_ref, the server's stock gains without kp/kd).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

from tp_wam_bridge.cell_io import ArmCommand, ArmState, CellCommand, CellState, HandState
from tp_wam_bridge.msgs.convert import HandCommandData

MAGIC = b"TPWB"
VERSION = 1
KIND_STATE = 1
KIND_COMMAND = 2
KIND_HELLO = 3  # header only: "send your STATE datagrams to me" (applies nothing)

HEADER = struct.Struct("<4sHHQqQ")
STATE_BODY = struct.Struct("<IBBBB")
COMMAND_BODY = struct.Struct("<IBBBB")
CRC = struct.Struct("<I")
MAX_DATAGRAM = 2048

# STATE flags
FOLLOWER_VALID = 1 << 0
LEADER_VALID = 1 << 1
HAND_VALID = 1 << 2
COMMAND_TIMEOUT = 1 << 3  # the server is holding: no fresh command within its timeout
SERVER_FAULT = 1 << 4
# COMMAND flags
FOLLOWER_GRAVITY = 1 << 0
LEADER_GRAVITY = 1 << 1
HAND_COMMAND = 1 << 2
# arm command field bits
FIELD_TAU, FIELD_Q_REF, FIELD_DQ_REF, FIELD_KP, FIELD_KD = 1, 2, 4, 8, 16
_FIELDS = ((FIELD_TAU, "tau_nm"), (FIELD_Q_REF, "q_ref_rad"), (FIELD_DQ_REF, "dq_ref_rad_s"), (FIELD_KP, "kp"),
           (FIELD_KD, "kd"))


class ProtocolError(ValueError):
    """A datagram that is not a valid version-1 message (dropped and counted by the receiver)."""


@dataclass(frozen=True)
class Header:
    kind: int
    sequence: int
    stamp_ns: int
    ack: int


@dataclass(frozen=True)
class StateMessage:
    header: Header
    flags: int
    follower_q: np.ndarray
    follower_dq: np.ndarray
    follower_tau: np.ndarray
    leader_q: np.ndarray
    leader_dq: np.ndarray
    leader_tau: np.ndarray
    hand_q: np.ndarray
    hand_dq: np.ndarray

    def to_cell_state(self, t_s: float, stamp_s: float, previous: CellState | None = None) -> CellState:
        """CellState at bridge time t_s; arms stamped stamp_s (an invalid part keeps its previous value)."""

        def arm(valid, q, dq, tau, prev):
            if valid or prev is None:
                return ArmState(stamp_s, q, dq, tau)
            return prev

        f = arm(self.flags & FOLLOWER_VALID, self.follower_q, self.follower_dq, self.follower_tau,
                None if previous is None else previous.follower)
        ld = arm(self.flags & LEADER_VALID, self.leader_q, self.leader_dq, self.leader_tau,
                 None if previous is None else previous.leader)
        if self.flags & HAND_VALID or previous is None:
            hand = HandState(stamp_s, self.hand_q, self.hand_dq)
        else:
            hand = previous.hand
        return CellState(t_s, f, ld, hand)


@dataclass(frozen=True)
class CommandMessage:
    header: Header
    command: CellCommand


def _header(kind: int, sequence: int, stamp_ns: int, ack: int) -> bytes:
    return HEADER.pack(MAGIC, VERSION, kind, sequence, stamp_ns, ack)


def _seal(payload: bytes) -> bytes:
    return payload + CRC.pack(zlib.crc32(payload) & 0xFFFFFFFF)


def _arr(values, n: int, label: str) -> np.ndarray:
    arr = np.zeros(n) if values is None else np.asarray(values, dtype="<f8").reshape(-1)
    if arr.size != n:
        raise ProtocolError(f"{label} has {arr.size} values, expected {n}")
    return arr


# ------------------------------------------------------------------------------------------------ encode
def encode_state(sequence: int, stamp_ns: int, ack: int, follower: ArmState | None, leader: ArmState | None,
                 hand: HandState | None, flags: int = 0, n_follower: int = 7, n_leader: int = 7,
                 n_hand: int = 4) -> bytes:
    if follower is not None:
        flags |= FOLLOWER_VALID
    if leader is not None:
        flags |= LEADER_VALID
    if hand is not None:
        flags |= HAND_VALID
    parts = [_header(KIND_STATE, sequence, stamp_ns, ack), STATE_BODY.pack(flags, n_follower, n_leader, n_hand, 0)]
    for arm, n, label in ((follower, n_follower, "follower"), (leader, n_leader, "leader")):
        for field in ("q_rad", "dq_rad_s", "tau_nm"):
            parts.append(_arr(None if arm is None else getattr(arm, field), n, f"{label}.{field}").tobytes())
    parts.append(_arr(None if hand is None else hand.q_rad, n_hand, "hand.q_rad").tobytes())
    parts.append(_arr(None if hand is None else hand.dq_rad_s, n_hand, "hand.dq_rad_s").tobytes())
    return _seal(b"".join(parts))


def encode_command(sequence: int, stamp_ns: int, ack: int, command: CellCommand, n_follower: int = 7,
                   n_leader: int = 7) -> bytes:
    flags = 0
    if command.follower.gravity_comp:
        flags |= FOLLOWER_GRAVITY
    if command.leader.gravity_comp:
        flags |= LEADER_GRAVITY
    if command.hand is not None:
        flags |= HAND_COMMAND
    arrays = []
    masks = []
    for arm, n, label in ((command.follower, n_follower, "follower"), (command.leader, n_leader, "leader")):
        mask = 0
        for bit, field in _FIELDS:
            value = getattr(arm, field)
            if value is not None:
                mask |= bit
                arrays.append(_arr(value, n, f"{label}.{field}").tobytes())
        masks.append(mask)
    parts = [_header(KIND_COMMAND, sequence, stamp_ns, ack),
             COMMAND_BODY.pack(flags, n_follower, n_leader, masks[0], masks[1]), *arrays]
    if command.hand is not None:
        parts.append(struct.pack("<dd", command.hand.spread_velocity_rad_s, command.hand.grasp_velocity_rad_s))
    return _seal(b"".join(parts))


def encode_hello(sequence: int, stamp_ns: int) -> bytes:
    return _seal(_header(KIND_HELLO, sequence, stamp_ns, 0))


# ------------------------------------------------------------------------------------------------ decode
def decode_header(data: bytes) -> Header:
    if len(data) < HEADER.size + CRC.size:
        raise ProtocolError(f"datagram of {len(data)} bytes is shorter than header + CRC")
    (crc,) = CRC.unpack_from(data, len(data) - CRC.size)
    if zlib.crc32(data[: -CRC.size]) & 0xFFFFFFFF != crc:
        raise ProtocolError("CRC mismatch")
    magic, version, kind, sequence, stamp_ns, ack = HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {magic!r}")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version}, this side speaks {VERSION}")
    if kind not in (KIND_STATE, KIND_COMMAND, KIND_HELLO):
        raise ProtocolError(f"unknown message kind {kind}")
    return Header(kind, sequence, stamp_ns, ack)


class _Reader:
    def __init__(self, data: bytes, offset: int):
        self.data, self.offset = data, offset
        self.end = len(data) - CRC.size

    def floats(self, n: int, label: str) -> np.ndarray:
        size = 8 * n
        if self.offset + size > self.end:
            raise ProtocolError(f"datagram too short for {label} ({n} values)")
        arr = np.frombuffer(self.data, dtype="<f8", count=n, offset=self.offset).astype(np.float64)
        self.offset += size
        return arr

    def done(self) -> None:
        if self.offset != self.end:
            raise ProtocolError(f"{self.end - self.offset} unexpected trailing bytes")


def decode_state(data: bytes) -> StateMessage:
    header = decode_header(data)
    if header.kind != KIND_STATE:
        raise ProtocolError(f"expected a STATE datagram, got kind {header.kind}")
    if len(data) < HEADER.size + STATE_BODY.size + CRC.size:
        raise ProtocolError("STATE datagram too short")
    flags, nf, nl, nh, _ = STATE_BODY.unpack_from(data, HEADER.size)
    r = _Reader(data, HEADER.size + STATE_BODY.size)
    fq, fdq, ftau = (r.floats(nf, f"follower {f}") for f in ("q", "dq", "tau"))
    lq, ldq, ltau = (r.floats(nl, f"leader {f}") for f in ("q", "dq", "tau"))
    hq, hdq = r.floats(nh, "hand q"), r.floats(nh, "hand dq")
    r.done()
    return StateMessage(header, flags, fq, fdq, ftau, lq, ldq, ltau, hq, hdq)


def decode_command(data: bytes) -> CommandMessage:
    header = decode_header(data)
    if header.kind != KIND_COMMAND:
        raise ProtocolError(f"expected a COMMAND datagram, got kind {header.kind}")
    if len(data) < HEADER.size + COMMAND_BODY.size + CRC.size:
        raise ProtocolError("COMMAND datagram too short")
    flags, nf, nl, fmask, lmask = COMMAND_BODY.unpack_from(data, HEADER.size)
    r = _Reader(data, HEADER.size + COMMAND_BODY.size)
    arms = []
    for n, mask, grav, label in ((nf, fmask, FOLLOWER_GRAVITY, "follower"), (nl, lmask, LEADER_GRAVITY, "leader")):
        fields = {field: (r.floats(n, f"{label} {field}") if mask & bit else None) for bit, field in _FIELDS}
        arms.append(ArmCommand(gravity_comp=bool(flags & grav), **fields))
    hand = None
    if flags & HAND_COMMAND:
        spread, grasp = r.floats(2, "hand command")
        hand = HandCommandData(header.stamp_ns * 1e-9, float(spread), float(grasp))
    r.done()
    return CommandMessage(header, CellCommand(arms[0], arms[1], hand))

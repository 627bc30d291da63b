"""The `udp` backend: the bridge's side of the datagram protocol to a libbarrett-side real-time server.

Non-blocking both ways. `read` drains the socket and keeps the newest valid STATE (higher sequence wins;
older, duplicated, corrupted or foreign datagrams are dropped and counted); when nothing new arrived the
previous state is returned with unchanged stamps, so the bridge's link monitors see the silence and hold.
`write` sends one COMMAND per cycle, acknowledging the newest state. Protocol: backends/udp_protocol.py and
docs/udp_protocol.md. A BarrettHand on the bridge PC's serial port can be attached as a HandDevice; its state
and commands then bypass the server.
"""

from __future__ import annotations

import logging
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

from tp_wam_bridge.backends import udp_protocol as proto
from tp_wam_bridge.backends.base import BackendError, HandDevice
from tp_wam_bridge.cell_io import CellCommand, CellState

log = logging.getLogger("tp_wam_bridge.udp")


@dataclass(frozen=True)
class UdpBackendConfig:
    server_host: str = "127.0.0.1"
    server_port: int = 15500
    local_host: str = "127.0.0.1"
    local_port: int = 0  # 0: any free port
    connect_timeout_s: float = 2.0  # open() waits this long for the first STATE
    n_follower: int = 7
    n_leader: int = 7
    n_hand: int = 4
    # True: a state's time is the server's stamp (a simulated cell on sim time stamps its simulated time, so the
    # bridge sees the states at the times they were simulated); False: this side's receive time (a real server's
    # clock is not the bridge's).
    stamp_from_server: bool = False


@dataclass
class UdpCounters:
    received: int = 0
    accepted: int = 0
    dropped_old: int = 0  # not newer than the newest accepted (reordered or duplicated)
    dropped_bad: int = 0  # CRC, magic, version, size or kind
    sent: int = 0
    server_holding: int = 0  # states that said the server had timed our commands out


class UdpBackend:
    name = "udp"

    def __init__(self, config: UdpBackendConfig | None = None, clock: Callable[[], float] = time.time,
                 hand: HandDevice | None = None):
        self.config = config or UdpBackendConfig()
        self.clock = clock
        self.hand = hand
        self.counters = UdpCounters()
        self.sock: socket.socket | None = None
        self.server = (self.config.server_host, self.config.server_port)
        self._seq = 0
        self._last_seq = -1
        self._read_seq = -1
        self._state: CellState | None = None
        self.last_flags = 0

    # ------------------------------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        cfg = self.config
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((cfg.local_host, cfg.local_port))
        sock.setblocking(False)
        self.sock = sock
        deadline = time.monotonic() + cfg.connect_timeout_s
        next_hello = 0.0
        while self._state is None:
            now = time.monotonic()
            if now > deadline:
                self.close()
                raise BackendError(f"no STATE from the real-time server at {self.server[0]}:{self.server[1]} "
                                   f"within {cfg.connect_timeout_s:.1f} s")
            if now >= next_hello:
                self._send(proto.encode_hello(self._next_seq(), time.time_ns()))
                next_hello = now + 0.1
            select.select([sock], [], [], 0.02)
            self._drain()
        log.info("udp backend: server %s:%d streaming (local %s:%d)", *self.server, *sock.getsockname())

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    # ------------------------------------------------------------------------------------------ cycle
    def wait_for_state(self, timeout_s: float) -> bool:
        """Block up to `timeout_s` (wall time) until a STATE newer than the last read one arrives (True), for a
        loop stepped by the server (lockstep on sim time); False on timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            self._drain()
            if self._last_seq > self._read_seq:
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            select.select([self.sock], [], [], remaining)

    def read(self) -> CellState:
        self._drain()
        if self._state is None:
            raise BackendError("udp backend read before the first state (open() first)")
        state = self._state
        self._read_seq = self._last_seq
        t = state.t_s if self.config.stamp_from_server else self.clock()
        hand = state.hand
        if self.hand is not None:
            hand = self.hand.state() or hand
        return CellState(t, state.follower, state.leader, hand)

    def write(self, command: CellCommand) -> None:
        if self.hand is not None and command.hand is not None:
            self.hand.command_velocity(command.hand)
        data = proto.encode_command(self._next_seq(), time.time_ns(), max(self._last_seq, 0), command,
                                    self.config.n_follower, self.config.n_leader)
        self._send(data)

    # ------------------------------------------------------------------------------------------ internals
    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.server)
            self.counters.sent += 1
        except (BlockingIOError, InterruptedError):
            pass  # the kernel buffer is full: this cycle's command is lost, the next one supersedes it
        except OSError as exc:  # e.g. ECONNREFUSED from an earlier datagram: the server is not there (yet)
            log.debug("udp send failed: %s", exc)

    def _drain(self) -> None:
        cnt = self.counters
        while True:
            try:
                data, _ = self.sock.recvfrom(proto.MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.debug("udp receive failed: %s", exc)
                return
            cnt.received += 1
            try:
                msg = proto.decode_state(data)
            except proto.ProtocolError as exc:
                cnt.dropped_bad += 1
                log.debug("udp: dropped a datagram: %s", exc)
                continue
            if msg.header.sequence <= self._last_seq:
                cnt.dropped_old += 1
                continue
            self._last_seq = msg.header.sequence
            cnt.accepted += 1
            self.last_flags = msg.flags
            if msg.flags & proto.COMMAND_TIMEOUT:
                cnt.server_holding += 1
            now = msg.header.stamp_ns * 1e-9 if self.config.stamp_from_server else self.clock()
            self._state = msg.to_cell_state(now, now, self._state)

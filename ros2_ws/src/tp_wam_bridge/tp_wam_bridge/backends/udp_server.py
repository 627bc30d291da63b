"""A Python reference implementation of the real-time server side of the UDP protocol, around the simulated cell.

It plays the part of the libbarrett program on the WAM PC: every control period it takes the newest valid
COMMAND (newest sequence wins), applies it to the simulated arms and hand (sim.cell.SimCell), steps them, and
sends a STATE datagram to the bridge. Without a fresh command for `command_timeout_s` it holds both arms where
they were (stock gains + gravity) and says so in the state's flags, as the real server must. It binds to
127.0.0.1 by default; tests run the whole UDP path over loopback with it.

    python -m tp_wam_bridge.backends.udp_server --port 15500          # real time, until Ctrl-C
"""

from __future__ import annotations

import argparse
import logging
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tp_wam_bridge.backends import udp_protocol as proto
from tp_wam_bridge.cell_io import ArmCommand, CellCommand

log = logging.getLogger("tp_wam_bridge.udp_server")


@dataclass
class ServerCounters:
    cycles: int = 0
    commands: int = 0
    applied: int = 0
    dropped_old: int = 0
    dropped_bad: int = 0
    hello: int = 0
    holding_cycles: int = 0
    lockstep_timeouts: int = 0  # cycles that stepped without the answer to the last state (lockstep)


class UdpReferenceServer:
    def __init__(self, cell, host: str = "127.0.0.1", port: int = 0, command_timeout_s: float = 0.05,
                 external_torque: Callable[[float], np.ndarray | None] | None = None,
                 clock: Callable[[], float] = time.monotonic, lockstep_timeout_s: float = 0.0,
                 stamp_clock: Callable[[], float] | None = None):
        """`clock` [s] measures command freshness: the wall clock on a real server; a simulated cell on sim time
        passes its simulated time, so a bridge that is slow in wall time but keeps up in sim time is not held.
        `lockstep_timeout_s` > 0: each cycle first waits (up to that long, wall time) for the client's command
        answering the last state, so the simulated arms never run ahead of their controller (sim time only).
        `stamp_clock` [s]: what STATE's stamp_ns carries (None: the wall clock, as a real server's; on sim time
        the simulated time of the state, which the bridge then stamps the state with)."""
        self.cell = cell
        self.clock = clock
        self.stamp_clock = stamp_clock
        self.lockstep_timeout_s = float(lockstep_timeout_s)
        self._last_ack = -1
        self.command_timeout_s = float(command_timeout_s)
        self.external_torque = external_torque
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.counters = ServerCounters()
        self.client: tuple[str, int] | None = None
        self._seq = 0
        self._last_cmd_seq = -1
        self._cmd: CellCommand | None = None
        self._cmd_t = -np.inf
        self._hold: CellCommand | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    # ------------------------------------------------------------------------------------------ one cycle
    def serve_cycle(self) -> None:
        if self.lockstep_timeout_s > 0 and self.client is not None and self._seq > 0:
            self._await_ack(self.lockstep_timeout_s)
        now = self.clock()
        self._drain(now)
        fresh = self._cmd is not None and now - self._cmd_t <= self.command_timeout_s
        if fresh:
            command = self._cmd
            self._hold = None
            self.counters.applied += 1
            flags = 0
        else:
            if self._hold is None:
                self._hold = self._hold_command()
            command = self._hold
            self.counters.holding_cycles += 1
            flags = proto.COMMAND_TIMEOUT
        push = None if self.external_torque is None else self.external_torque(self.cell.t_s)
        self.cell.step(command, push)
        self.counters.cycles += 1
        if self.client is not None:
            st = self.cell.state()
            self._seq += 1
            stamp_ns = time.time_ns() if self.stamp_clock is None else int(round(self.stamp_clock() * 1e9))
            data = proto.encode_state(self._seq, stamp_ns, max(self._last_cmd_seq, 0), st.follower, st.leader,
                                      st.hand, flags)
            try:
                self.sock.sendto(data, self.client)
            except OSError as exc:
                log.debug("state send failed: %s", exc)

    def _await_ack(self, timeout_s: float) -> None:
        """Block until a command acknowledging the last state sent has arrived, or `timeout_s` passed."""
        deadline = time.monotonic() + timeout_s
        while self._last_ack < self._seq:
            self._drain(self.clock())
            remaining = deadline - time.monotonic()
            if self._last_ack >= self._seq or remaining <= 0:
                if self._last_ack < self._seq:
                    self.counters.lockstep_timeouts += 1
                return
            select.select([self.sock], [], [], remaining)

    def _hold_command(self) -> CellCommand:
        # Hold where the arms are, with the arms' stock gains (kp/kd None) and gravity compensation.
        st = self.cell.state()
        return CellCommand(ArmCommand(q_ref_rad=st.follower.q_rad.copy(), dq_ref_rad_s=np.zeros(7)),
                           ArmCommand(q_ref_rad=st.leader.q_rad.copy(), dq_ref_rad_s=np.zeros(7)), None)

    def _drain(self, now: float) -> None:
        cnt = self.counters
        while True:
            try:
                data, addr = self.sock.recvfrom(proto.MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            try:
                header = proto.decode_header(data)
                if header.kind == proto.KIND_HELLO:
                    cnt.hello += 1
                    self.client = addr
                    continue
                msg = proto.decode_command(data)
            except proto.ProtocolError as exc:
                cnt.dropped_bad += 1
                log.debug("dropped a datagram from %s: %s", addr, exc)
                continue
            cnt.commands += 1
            if msg.header.sequence <= self._last_cmd_seq and addr == self.client:
                cnt.dropped_old += 1
                continue
            self.client = addr
            self._last_cmd_seq = msg.header.sequence
            self._last_ack = max(self._last_ack, msg.header.ack)
            self._cmd = msg.command
            self._cmd_t = now

    # ------------------------------------------------------------------------------------------ real time
    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, name="udp_reference_server", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    def close(self) -> None:
        self.stop()
        self.sock.close()

    def run(self) -> None:
        """Serve at the cell's control period against absolute deadlines until stop()."""
        period_ns = int(round(self.cell.dt_s * 1e9))
        deadline = time.monotonic_ns() + period_ns
        while not self._stop.is_set():
            while True:
                remaining = deadline - time.monotonic_ns()
                if remaining <= 0:
                    break
                if remaining > 300_000:
                    time.sleep((remaining - 300_000) * 1e-9)
            self.serve_cycle()
            deadline += period_ns
            now = time.monotonic_ns()
            if now > deadline:
                deadline += ((now - deadline) // period_ns + 1) * period_ns


def main() -> None:
    from tp_wam_bridge.cell_spec import load_cell_spec
    from tp_wam_bridge.sim.cell import SimCell
    from tp_wam_bridge.sim.config import SimCellConfig

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=15500)
    parser.add_argument("--spec", default="cell_sim")
    parser.add_argument("--command-timeout", type=float, default=0.05, help="hold after this long without commands")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO)
    server = UdpReferenceServer(SimCell(SimCellConfig(), load_cell_spec(args.spec)), args.host, args.port,
                                args.command_timeout)
    log.info("reference server on %s:%d", *server.address)
    try:
        server.run()
    except KeyboardInterrupt:
        pass
    finally:
        server.sock.close()


if __name__ == "__main__":
    main()

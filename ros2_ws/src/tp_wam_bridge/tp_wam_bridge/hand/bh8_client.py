"""A blocking BH8-262 serial client (pyserial): supervisory commands and RealTime velocity exchanges.

Every call blocks until the hand answers or the timeout passes, which is why the bridge never calls it from
its 500 Hz loop: `bh8_driver.BH8HandDriver` owns a client on a worker thread. Failures are typed: `BH8Error`
(the hand said ERR n), `BH8Timeout` (no complete answer in time), `BH8Disconnected` (the port is gone).

    client = BH8Client("/dev/ttyUSB0")          # or any pyserial URL
    client.open(); client.initialize()          # HI: the fingers open and calibrate (takes seconds)
    client.get_property("P")                    # encoder positions [F1, F2, F3, S]
    client.enter_realtime(); client.exchange(np.array([500., 500., 500., 0.]))  # counts/s -> positions
"""

from __future__ import annotations

import logging
import time

import numpy as np
import serial

from tp_wam_bridge.hand.bh8_protocol import (
    ALL_PREFIX,
    ESC,
    MOTORS,
    PROMPT,
    BH8Disconnected,
    BH8Timeout,
    RealTimeFormat,
    parse_ints,
    parse_reply,
)

log = logging.getLogger("tp_wam_bridge.bh8")

try:  # pyserial's POSIX backend lets termios.error (not an OSError) escape from ioctl calls on a dead line
    import termios

    _PORT_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError, termios.error)
except ImportError:  # Windows
    _PORT_ERRORS = (serial.SerialException, OSError)


class BH8Client:
    def __init__(self, port: str, baudrate: int = 9600, timeout_s: float = 1.0, init_timeout_s: float = 30.0,
                 realtime: RealTimeFormat | None = None):
        self.port = port
        self.baudrate = int(baudrate)
        self.timeout_s = float(timeout_s)
        self.init_timeout_s = float(init_timeout_s)
        self.realtime_format = realtime or RealTimeFormat()
        self.serial: serial.Serial | None = None
        self.in_realtime = False
        self.initialized = False

    # ------------------------------------------------------------------------------------------ port
    def open(self) -> None:
        try:
            self.serial = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=0.05,
                                                write_timeout=self.timeout_s)
        except _PORT_ERRORS as exc:
            raise BH8Disconnected(f"cannot open BarrettHand port {self.port}: {exc}") from None
        try:
            self.serial.reset_input_buffer()
        except _PORT_ERRORS as exc:
            raise BH8Disconnected(f"BarrettHand port {self.port}: {exc}") from None

    def close(self) -> None:
        if self.serial is not None:
            try:
                if self.in_realtime:
                    self.exit_realtime()
            except (BH8Timeout, BH8Disconnected, OSError):
                pass
            try:
                self.serial.close()
            except _PORT_ERRORS:
                pass
            self.serial = None
        self.in_realtime = False

    def __enter__(self) -> BH8Client:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------ supervisory
    def command(self, text: str, timeout_s: float | None = None) -> str:
        """Send one supervisory command line; return the answer (echo and prompt stripped)."""
        if self.in_realtime:
            raise RuntimeError(f"cannot send {text!r} in RealTime mode (exit_realtime() first)")
        data = text.encode("ascii") + b"\r"
        self._write(data)
        raw = self._read_until(PROMPT, self.timeout_s if timeout_s is None else timeout_s, text)
        return parse_reply(text, raw)

    def initialize(self) -> None:
        """HI: the hand must be initialized before any motion (the fingers open and find their stops)."""
        self.command("HI", timeout_s=self.init_timeout_s)
        self.initialized = True

    def close_grasp(self, prefix: str = "G", timeout_s: float = 10.0) -> None:
        self.command(f"{prefix}C", timeout_s)

    def open_grasp(self, prefix: str = "G", timeout_s: float = 10.0) -> None:
        self.command(f"{prefix}O", timeout_s)

    def move(self, prefix: str, counts: int, timeout_s: float = 10.0) -> None:
        self.command(f"{prefix}M {int(counts)}", timeout_s)

    def step_close(self, prefix: str, counts: int, timeout_s: float = 10.0) -> None:
        self.command(f"{prefix}IC {int(counts)}", timeout_s)

    def step_open(self, prefix: str, counts: int, timeout_s: float = 10.0) -> None:
        self.command(f"{prefix}IO {int(counts)}", timeout_s)

    def stop(self, prefix: str = "") -> None:
        self.command(f"{prefix}T")

    def torque_close(self, prefix: str = "G") -> None:
        self.command(f"{prefix}TC")

    def torque_open(self, prefix: str = "G") -> None:
        self.command(f"{prefix}TO")

    def get_property(self, name: str, prefix: str = ALL_PREFIX) -> list[int]:
        """FGET: one integer per motor of the prefix (in prefix order)."""
        text = f"{prefix}FGET {name}"
        return parse_ints(self.command(text), _motor_count(prefix), text)

    def set_property(self, name: str, value: int, prefix: str = ALL_PREFIX) -> None:
        self.command(f"{prefix}FSET {name} {int(value)}")

    def get_global(self, name: str) -> int:
        text = f"PGET {name}"
        return parse_ints(self.command(text), 1, text)[0]

    def set_global(self, name: str, value: int) -> None:
        self.command(f"PSET {name} {int(value)}")

    def reset(self) -> None:
        self.command("RESET", timeout_s=self.init_timeout_s)
        self.initialized = False

    def positions_counts(self) -> np.ndarray:
        """Encoder positions [F1, F2, F3, S] in supervisory mode."""
        return np.array(self.get_property("P"), dtype=np.float64)

    # ------------------------------------------------------------------------------------------ RealTime
    def enter_realtime(self) -> None:
        fmt = self.realtime_format
        for line in fmt.setup_commands():
            self.command(line.decode("ascii").rstrip("\r"))
        text = fmt.loop_command().decode("ascii").rstrip("\r")
        self._write(fmt.loop_command())
        self._read_until(b"*", self.timeout_s, text)
        self.in_realtime = True

    def exchange(self, velocity_counts_s: np.ndarray) -> np.ndarray:
        """One RealTime block: send velocities [counts/s] (F1, F2, F3, S), return positions [counts]."""
        if not self.in_realtime:
            raise RuntimeError("exchange() outside RealTime mode (enter_realtime() first)")
        fmt = self.realtime_format
        self._write(fmt.encode_control(velocity_counts_s))
        block = self._read_exact(fmt.feedback_size, self.timeout_s, "RealTime block")
        return fmt.decode_feedback(block)

    def exit_realtime(self) -> None:
        if not self.in_realtime:
            return
        self.in_realtime = False
        self._write(ESC)
        self._read_until(PROMPT, self.timeout_s, "exit RealTime")

    # ------------------------------------------------------------------------------------------ I/O
    def _port(self) -> serial.Serial:
        if self.serial is None:
            raise BH8Disconnected(f"BarrettHand port {self.port} is not open")
        return self.serial

    def _write(self, data: bytes) -> None:
        try:
            self._port().write(data)
            self._port().flush()
        except serial.SerialTimeoutException:
            raise BH8Timeout(f"writing to {self.port} timed out") from None
        except _PORT_ERRORS as exc:
            raise BH8Disconnected(f"BarrettHand port {self.port}: {exc}") from None

    def _read_until(self, terminator: bytes, timeout_s: float, what: str) -> bytes:
        port = self._port()
        deadline = time.monotonic() + timeout_s
        buf = bytearray()
        while True:
            try:
                chunk = port.read(max(1, port.in_waiting))
            except _PORT_ERRORS as exc:
                raise BH8Disconnected(f"BarrettHand port {self.port}: {exc}") from None
            if chunk:
                buf += chunk
                if buf.endswith(terminator):
                    return bytes(buf)
            elif time.monotonic() > deadline:
                raise BH8Timeout(f"no complete answer to {what!r} from {self.port} within {timeout_s:.2f} s "
                                 f"(got {bytes(buf)!r})")

    def _read_exact(self, size: int, timeout_s: float, what: str) -> bytes:
        port = self._port()
        deadline = time.monotonic() + timeout_s
        buf = bytearray()
        while len(buf) < size:
            try:
                chunk = port.read(size - len(buf))
            except _PORT_ERRORS as exc:
                raise BH8Disconnected(f"BarrettHand port {self.port}: {exc}") from None
            buf += chunk
            if not chunk and time.monotonic() > deadline:
                raise BH8Timeout(f"no complete {what} from {self.port} within {timeout_s:.2f} s "
                                 f"({len(buf)} of {size} bytes)")
        return bytes(buf)


def _motor_count(prefix: str) -> int:
    if not prefix:
        return len(MOTORS)
    count = 0
    for ch in prefix.upper():
        count += 3 if ch == "G" else 1
    return count


"""A simulated BH8-262 on a pseudo-terminal: the serial client talks to it exactly as to the real hand.

`SimulatedBH8` opens a pty pair (os.openpty), serves the hand's side on a thread and gives the client the
slave's path (`port`). It speaks the protocol of bh8_protocol.py: echo, answers, the "=> " prompt, ERR codes,
HI before anything else, supervisory moves that answer only once the motion is done (as the hand does), and
RealTime velocity blocks integrated in real time. Faults for tests: `silent` (stop answering), `fail_next`
(answer the next command with ERR n), `disconnect()` (hang up the line), `emulate_baud` (bytes at 9600 baud).

Error codes of the simulator (the real hand's numbering may differ): 1 unknown command, 2 bad argument,
3 not initialized (HI first), 4 bad motor prefix, 5 unknown property.
"""

from __future__ import annotations

import os
import re
import select
import threading
import time
import tty

import numpy as np

from tp_wam_bridge.hand.bh8_protocol import ESC, MOTORS, PROMPT, HandCalibration, RealTimeFormat

ERR_UNKNOWN, ERR_ARGUMENT, ERR_NOT_INITIALIZED, ERR_PREFIX, ERR_PROPERTY = 1, 2, 3, 4, 5
_LINE = re.compile(r"^([123SG]*)([A-Z]+)(.*)$")
_VERBS = ("HI", "C", "O", "M", "IC", "IO", "T", "TC", "TO", "FGET", "FSET", "PGET", "PSET", "RESET", "LOOP")


class SimulatedBH8:
    def __init__(self, calibration: HandCalibration | None = None, speed_counts_s: float = 20000.0,
                 emulate_baud: bool = False, baudrate: int = 9600, realtime: RealTimeFormat | None = None):
        self.calibration = calibration or HandCalibration()
        self.speed_counts_s = float(speed_counts_s)
        self.emulate_baud = emulate_baud
        self.byte_s = 10.0 / baudrate
        self.realtime_format = realtime or RealTimeFormat()
        self.max_counts = self.calibration.max_counts().astype(np.float64)
        self.positions = np.zeros(4)
        self.velocity = np.zeros(4)  # RealTime velocity [counts/s]
        self.properties = {m: {"P": 0, "MV": 100, "LCV": 0, "LCVC": 1, "LFAP": 0} for m in MOTORS}
        self.globals = {"BAUD": 96, "TEMP": 30}
        self.initialized = False
        self.realtime = False
        self.silent = False
        self.fail_next: int | None = None
        self.commands: list[str] = []
        self.blocks = 0
        self._last_rt_t: float | None = None
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.port = os.ttyname(self.slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="sim_bh8", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------------------------------ lifecycle
    def disconnect(self) -> None:
        """Hang up: close the hand's side of the line (the client sees a disconnected port)."""
        self._stop.set()
        self._thread.join(1.0)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self.master = self.slave = -1

    close = disconnect

    def joint_angles_rad(self) -> np.ndarray:
        return self.positions / self.calibration.counts_per_rad()

    # ------------------------------------------------------------------------------------------ serving
    def _serve(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.master], [], [], 0.01)
            except (OSError, ValueError):
                return
            if not ready:
                continue
            try:
                data = os.read(self.master, 256)
            except OSError:
                return
            if not data:
                return
            buf += data
            buf = self._consume(buf)

    def _consume(self, buf: bytearray) -> bytearray:
        while buf:
            if self.realtime:
                if buf[:1] == ESC:
                    del buf[:1]
                    self.realtime = False
                    self.velocity[:] = 0.0
                    self._send(b"\r\n" + PROMPT)
                    continue
                n = 1 + len(self.realtime_format.motors)
                if len(buf) < n:
                    return buf
                block = bytes(buf[:n])
                del buf[:n]
                self._realtime_block(block)
                continue
            end = buf.find(b"\r")
            if end < 0:
                return buf
            line = buf[:end].decode("ascii", errors="replace").strip()
            del buf[: end + 1]
            self._supervisory(line)
        return buf

    def _send(self, data: bytes) -> None:
        if self.silent:
            return
        try:
            if self.emulate_baud:
                for i in range(len(data)):
                    time.sleep(self.byte_s)
                    os.write(self.master, data[i : i + 1])
            else:
                os.write(self.master, data)
        except OSError:
            pass

    # ------------------------------------------------------------------------------------------ supervisory
    def _supervisory(self, line: str) -> None:
        self.commands.append(line)
        echo = line.encode("ascii", errors="replace") + b"\r\n"
        try:
            answer = self._execute(line)
        except _Err as err:
            answer = f"ERR {err.code}"
        if self.realtime:  # LOOP: echo, then the RealTime acknowledgement instead of a prompt
            self._send(echo + b"*")
            return
        self._send(echo + (answer.encode("ascii") + b"\r\n" if answer else b"") + PROMPT)

    def _execute(self, line: str) -> str:
        if self.fail_next is not None:
            code, self.fail_next = self.fail_next, None
            raise _Err(code)
        m = _LINE.match(line.upper())
        if not m:
            raise _Err(ERR_UNKNOWN)
        prefix, verb, rest = m.group(1), m.group(2), m.group(3).split()
        if verb not in _VERBS:
            raise _Err(ERR_UNKNOWN)
        motors = _motors(prefix)
        if verb == "HI":
            self.positions[:] = 0.0
            self.initialized = True
            return ""
        if verb == "RESET":
            self.initialized = False
            return ""
        if verb in ("PGET", "PSET"):
            return self._global(verb, rest)
        if verb in ("FGET", "FSET"):
            return self._property(verb, motors, rest)
        if not self.initialized:
            raise _Err(ERR_NOT_INITIALIZED)
        idx = [MOTORS.index(mm) for mm in motors]
        target = self.positions.copy()
        if verb in ("C", "TC"):
            target[idx] = self.max_counts[idx]
        elif verb in ("O", "TO"):
            target[idx] = 0.0
        elif verb in ("M", "IC", "IO"):
            if len(rest) != 1 or not _is_int(rest[0]):
                raise _Err(ERR_ARGUMENT)
            value = float(int(rest[0]))
            target[idx] = value if verb == "M" else self.positions[idx] + (value if verb == "IC" else -value)
        elif verb == "T":
            return ""
        elif verb == "LOOP":
            self.realtime = True
            self._last_rt_t = None
            return ""
        self._move(np.clip(target, 0.0, self.max_counts))
        return ""

    def _move(self, target: np.ndarray) -> None:
        # Supervisory moves answer once the motion is done, as the hand does.
        duration = float(np.max(np.abs(target - self.positions))) / self.speed_counts_s
        time.sleep(min(duration, 2.0))
        self.positions = target

    def _property(self, verb: str, motors: list[str], rest: list[str]) -> str:
        if verb == "FGET":
            if len(rest) != 1:
                raise _Err(ERR_ARGUMENT)
            name = rest[0]
            if name == "P":
                return " ".join(str(int(round(self.positions[MOTORS.index(mm)]))) for mm in motors)
            if name not in self.properties["1"]:
                raise _Err(ERR_PROPERTY)
            return " ".join(str(self.properties[mm][name]) for mm in motors)
        if len(rest) < 2 or len(rest) % 2:
            raise _Err(ERR_ARGUMENT)
        pairs = list(zip(rest[::2], rest[1::2]))
        for name, value in pairs:
            if name not in self.properties["1"] and name not in ("LCPG", "LFV", "LFS", "LFT"):
                raise _Err(ERR_PROPERTY)
            if not _is_int(value):
                raise _Err(ERR_ARGUMENT)
        for name, value in pairs:
            for mm in motors:
                self.properties[mm][name] = int(value)
                if name == "P":
                    self.positions[MOTORS.index(mm)] = float(value)
        return ""

    def _global(self, verb: str, rest: list[str]) -> str:
        if verb == "PGET":
            if len(rest) != 1 or rest[0] not in self.globals:
                raise _Err(ERR_PROPERTY)
            return str(self.globals[rest[0]])
        if len(rest) != 2 or rest[0] not in self.globals or not _is_int(rest[1]):
            raise _Err(ERR_ARGUMENT)
        self.globals[rest[0]] = int(rest[1])
        return ""

    # ------------------------------------------------------------------------------------------ RealTime
    def _realtime_block(self, block: bytes) -> None:
        now = time.monotonic()
        if self._last_rt_t is not None:
            dt = min(now - self._last_rt_t, 0.1)
            self.positions = np.clip(self.positions + self.velocity * dt, 0.0, self.max_counts)
        self._last_rt_t = now
        try:
            self.velocity = self.realtime_format.decode_control(block)
        except ValueError:
            self.velocity[:] = 0.0
            return
        self.blocks += 1
        self._send(self.realtime_format.encode_feedback(self.positions))


class _Err(Exception):
    def __init__(self, code: int):
        self.code = code


def _motors(prefix: str) -> list[str]:
    if not prefix:
        return list(MOTORS)
    out: list[str] = []
    for ch in prefix:
        for m in ("1", "2", "3") if ch == "G" else (ch,):
            if m not in out:
                out.append(m)
    return out


def _is_int(text: str) -> bool:
    return bool(re.fullmatch(r"-?\d+", text))

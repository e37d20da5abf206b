"""Line-protocol serial devices (pyserial): the external heartbeat relay (hardware watchdog) and a light
or trigger controller.

The protocol is ASCII lines ending in "\\n". The host sends one command per line and the device answers
each with one line, "OK <command>" or "ERR <text>"; a device may also send "FAULT <text>" at any time
(e.g. the relay tripped). Commands:

| host sends | device answers | meaning |
|---|---|---|
| `HB <n>` | `OK HB <n>` | heartbeat n; with none inside its window the relay opens (safeguard stop) |
| `LIGHT <0-255>` | `OK LIGHT <level>` | ring-light level |
| `TRIG` | `OK TRIG` | one camera/strobe trigger pulse |
| `ID` | `OK ID <text>` | device identification |

A read or write error, a hang-up, a missing answer and a "FAULT" line are all faults: HardwareError with
reason "serial-disconnected", "serial-timeout" or "serial-fault". Nothing here blocks longer than the
timeouts given.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable

import serial

from vservo.servo.errors import HardwareError

try:  # POSIX: pyserial's flush() calls tcdrain, whose error on a hung-up tty is neither OSError nor
    import termios  # SerialException (seen on a cable pull in CI)

    _TERMIOS_ERRORS: tuple[type[BaseException], ...] = (termios.error,)
except ImportError:  # pragma: no cover - Windows
    _TERMIOS_ERRORS = ()

log = logging.getLogger(__name__)
# what a port that went away raises from read, write or flush
LINK_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError, TypeError, *_TERMIOS_ERRORS)


class SerialLineDevice:
    """One serial port speaking the line protocol above; `request` is thread-safe."""

    def __init__(self, port: str, baudrate: int = 115200, timeout_s: float = 0.2,
                 name: str = "serial") -> None:
        self.port = port
        self.name = name
        self.timeout_s = timeout_s
        self._lock = threading.Lock()
        self._buf = b""
        try:
            self._serial = serial.Serial(port, baudrate, timeout=min(timeout_s, 0.05),
                                         write_timeout=timeout_s)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HardwareError(f"{name} {port}: cannot open: {_first_line(exc)}",
                                reason="serial-unavailable") from exc
        self._open = True

    def _fail(self, what: str, reason: str) -> HardwareError:
        err = HardwareError(f"{self.name} {self.port}: {what}", reason=reason)
        if reason == "serial-disconnected":
            self._close_quietly()
        return err

    def _readline(self, deadline: float) -> str | None:
        """One line, or None at the deadline. A hang-up or read error raises."""
        while b"\n" not in self._buf:
            if time.monotonic() >= deadline:
                return None
            try:
                chunk = self._serial.read(self._serial.in_waiting or 1)
            except LINK_ERRORS as exc:
                raise self._fail(f"disconnected ({_first_line(exc)})", "serial-disconnected") from exc
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return line.decode("ascii", errors="replace").strip()

    def request(self, command: str, timeout_s: float | None = None) -> str:
        """Sends one command line and returns the text after "OK " of its answer."""
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        with self._lock:
            if not self._open:
                raise self._fail("not open (disconnected earlier)", "serial-disconnected")
            try:
                self._serial.write(command.encode("ascii") + b"\n")
                self._serial.flush()
            except LINK_ERRORS as exc:
                raise self._fail(f"disconnected ({_first_line(exc)})", "serial-disconnected") from exc
            deadline = time.monotonic() + timeout_s
            while True:
                line = self._readline(deadline)
                if line is None:
                    raise self._fail(f"no answer to {command!r} within {timeout_s:.3g} s", "serial-timeout")
                if line.startswith("FAULT"):
                    raise self._fail(f"device fault: {line[5:].strip() or 'unspecified'}", "serial-fault")
                if line.startswith("ERR"):
                    raise self._fail(f"{command!r} refused: {line[3:].strip()}", "serial-refused")
                if _answers(line, command):
                    return line[3:]
                log.debug("%s: ignored line %r while waiting for %r", self.name, line, command)

    def _close_quietly(self) -> None:
        self._open = False
        with contextlib.suppress(serial.SerialException, OSError):
            self._serial.close()

    def close(self) -> None:
        with self._lock:
            self._close_quietly()


def _answers(line: str, command: str) -> bool:
    """Is `line` the answer to `command`? Heartbeats must echo their number (a late answer to an
    earlier one does not count); other commands may answer with the value the device applied."""
    word = command.split()[0]
    return line == f"OK {command}" or (word != "HB" and line.split()[:2] == ["OK", word])


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


class HeartbeatRelay:
    """Sends `HB n` every `period_s` from a thread. The first failure is kept in `fault` (and passed to
    `on_fault`), heartbeats stop, and `check()` raises it: the relay then opens by itself."""

    def __init__(self, device: SerialLineDevice, period_s: float = 0.05,
                 on_fault: Callable[[HardwareError], None] | None = None) -> None:
        self.device = device
        self.period_s = period_s
        self.on_fault = on_fault
        self.fault: HardwareError | None = None
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="heartbeat-relay", daemon=True)

    def start(self) -> HeartbeatRelay:
        self._thread.start()
        return self

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                self.device.request(f"HB {self.sent}")
            except Exception as exc:  # any failure ends the heartbeats as a fault, never a dead thread
                fault = exc if isinstance(exc, HardwareError) else HardwareError(
                    f"{self.device.name} {self.device.port}: heartbeat failed: {_first_line(exc)}",
                    reason="serial-disconnected")
                self.fault = fault
                log.error("%s", fault.message)
                if self.on_fault is not None:
                    self.on_fault(fault)
                return
            self.sent += 1
            next_t += self.period_s
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def check(self) -> None:
        if self.fault is not None:
            raise self.fault

    def stop(self, timeout_s: float = 1.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)


class LightController:
    """Ring light and trigger on the same line protocol."""

    def __init__(self, device: SerialLineDevice) -> None:
        self.device = device

    def set_level(self, level: int) -> int:
        if not 0 <= int(level) <= 255:
            raise HardwareError(f"{self.device.name}: light level {level} is outside 0..255",
                                reason="serial-refused")
        return int(self.device.request(f"LIGHT {int(level)}").split()[-1])

    def trigger(self) -> None:
        self.device.request("TRIG")

    def identify(self) -> str:
        return self.device.request("ID").removeprefix("ID").strip()

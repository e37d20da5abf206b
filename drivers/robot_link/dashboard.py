"""A minimal client of the UR dashboard server (port 29999, one command per line, one reply line):
the independent stop path (`stop` ends the control program, so the arm halts whatever the RTDE link
does) and the operator's protective-stop recovery (`unlock protective stop`, refused within 5 s of the
stop: docs/facts/ur-rtde-facts.md)."""

from __future__ import annotations

import socket

from vservo.servo.errors import HardwareError

DASHBOARD_PORT = 29999


class Dashboard:
    """One short-lived connection per command: nothing to keep alive, nothing to go stale."""

    def __init__(self, host: str, port: int = DASHBOARD_PORT, timeout: float = 1.0) -> None:
        self.host, self.port, self.timeout = host, port, timeout

    def command(self, line: str) -> str:
        """Sends `line`, returns the reply line; HardwareError when the controller does not answer."""
        try:
            with socket.create_connection((self.host, self.port), timeout=self.timeout) as s:
                reader = s.makefile("r", encoding="utf-8", newline="\n")
                reader.readline()  # greeting
                s.sendall((line + "\n").encode())
                reply = reader.readline().strip()
        except OSError as exc:
            raise HardwareError(f"robot dashboard {self.host}:{self.port}: {exc.strerror or exc}",
                                reason="dashboard-unreachable") from None
        if not reply:
            raise HardwareError(f"robot dashboard {self.host}:{self.port}: no reply to '{line}'",
                                reason="dashboard-unreachable")
        return reply

    def stop(self) -> str:
        return self.command("stop")

    def unlock_protective_stop(self) -> str:
        """The controller's reply; HardwareError with its refusal (e.g. within 5 s of the stop)."""
        reply = self.command("unlock protective stop")
        if not reply.lower().startswith("protective stop releasing"):
            raise HardwareError(f"robot refused to unlock the protective stop: {reply}",
                                reason="unlock-refused")
        self.command("close safety popup")
        return reply

    def safety_status(self) -> str:
        return self.command("safetystatus")

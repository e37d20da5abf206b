"""sd_notify without libsystemd: one datagram per message to $NOTIFY_SOCKET (see sd_notify(3)).

Type=notify units wait for READY=1; WatchdogSec= expects WATCHDOG=1 at least every WATCHDOG_USEC µs;
STOPPING=1 tells systemd the stop is ours. Outside systemd (no NOTIFY_SOCKET) every call is a no-op.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping, MutableMapping

log = logging.getLogger(__name__)

_ENV_KEYS = ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")


def _socket_address(raw: str | None) -> str | bytes | None:
    if not raw:
        return None
    if raw.startswith("@"):  # abstract namespace
        return b"\0" + raw[1:].encode()
    if raw.startswith("/"):
        return raw
    log.warning("ignoring NOTIFY_SOCKET=%r: not an absolute path or abstract socket", raw)
    return None


def watchdog_interval_s(env: Mapping[str, str], pid: int | None = None) -> float | None:
    """WatchdogSec as systemd passes it (WATCHDOG_USEC), when it is meant for this process."""
    usec = env.get("WATCHDOG_USEC")
    target_pid = env.get("WATCHDOG_PID")
    if not usec:
        return None
    if target_pid and target_pid.strip() != str(pid if pid is not None else os.getpid()):
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    return value / 1e6 if value > 0 else None


class Notifier:
    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        env = os.environ if env is None else env
        self.address = _socket_address(env.get("NOTIFY_SOCKET"))
        self.watchdog_s = watchdog_interval_s(env) if self.address else None
        self._sock: socket.socket | None = None

    @classmethod
    def from_environ(cls, environ: MutableMapping[str, str] | None = None) -> Notifier:
        """Reads the systemd variables and removes them, so child processes (the supervised robot
        link) neither inherit the watchdog nor can notify in our name."""
        environ = os.environ if environ is None else environ
        notifier = cls(dict(environ))
        for key in _ENV_KEYS:
            environ.pop(key, None)
        return notifier

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, *assignments: str) -> bool:
        """Sends "KEY=value" lines in one datagram; False when not under systemd or the send failed
        (logged: a missing journal socket must never take the arm down with it)."""
        if self.address is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto("\n".join(assignments).encode(), self.address)
            return True
        except OSError as exc:
            log.warning("sd_notify %s failed: %s", assignments[0] if assignments else "", exc)
            return False

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1", *([f"STATUS={status}"] if status else []))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str = "") -> bool:
        return self.notify("STOPPING=1", *([f"STATUS={status}"] if status else []))

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

"""Which arm a UR controller is: the dashboard's `get robot model` answers the size ("UR5"), the RTDE
controller version the generation (major 3: CB3, 5: e-Series). `require_model` refuses, before anything
is uploaded or moved, a controller whose arm is not the configured one (docs/facts/ur-rtde-facts.md:
RTDE 'V' then 'v' replies >IIII major, minor, bugfix, build)."""

from __future__ import annotations

import socket
import struct
import time
from dataclasses import dataclass

from vservo.drivers.robot_link.dashboard import Dashboard
from vservo.servo.errors import HardwareError
from vservo.servo.kinematics import model_from_controller

RTDE_PORT = 30004
_V_PROTOCOL, _V_CONTROLLER = ord("V"), ord("v")


@dataclass(frozen=True)
class ControllerIdentity:
    version: tuple[int, int, int, int]  # RTDE controller version
    dashboard_model: str | None  # the dashboard's `get robot model` reply (None: no dashboard)
    model: str | None  # the ur_type these give, None when the controller cannot tell

    @property
    def generation(self) -> str:
        return "cb3" if self.version[0] <= 3 else "e-series"

    def describe(self) -> str:
        v = ".".join(str(x) for x in self.version)
        said = f"dashboard says {self.dashboard_model!r}" if self.dashboard_model else "no dashboard model"
        return f"{self.model or 'an unknown arm'} ({said}, controller {v})"


def _recv_exact(s: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = s.recv(n - len(data))
        if not chunk:
            raise OSError("connection closed during the RTDE handshake")
        data += chunk
    return data


def _rtde_request(s: socket.socket, kind: int, payload: bytes = b"") -> bytes:
    s.sendall(struct.pack(">HB", 3 + len(payload), kind) + payload)
    size, got = struct.unpack(">HB", _recv_exact(s, 3))
    body = _recv_exact(s, size - 3)
    if got != kind:
        raise OSError(f"RTDE reply {chr(got)!r} to request {chr(kind)!r}")
    return body


def controller_version(host: str, timeout: float) -> tuple[int, int, int, int]:
    """The RTDE 'v' reply (major, minor, bugfix, build); HardwareError within `timeout` if none."""
    try:
        with socket.create_connection((host, RTDE_PORT), timeout=timeout) as s:
            s.settimeout(timeout)
            if _rtde_request(s, _V_PROTOCOL, struct.pack(">H", 2))[:1] != b"\x01":
                raise OSError("RTDE protocol version 2 not accepted")
            return struct.unpack(">IIII", _rtde_request(s, _V_CONTROLLER)[:16])  # type: ignore[return-value]
    except (OSError, struct.error) as exc:
        why = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
        raise HardwareError(f"robot at {host}: controller version: {why}",
                            reason="robot-unreachable") from None


def identify(host: str, timeout: float = 2.0) -> ControllerIdentity:
    """Asks the controller which arm it is. Controllers without a dashboard (major 10 and up) or with a
    reply that names no arm give model None (the controller cannot tell)."""
    deadline = time.monotonic() + timeout
    version = controller_version(host, timeout)
    reply: str | None = None
    if version[0] < 10:
        reply = Dashboard(host, timeout=max(0.1, deadline - time.monotonic())).command("get robot model")
    model = model_from_controller(reply, version[0]) if reply else None
    return ControllerIdentity(tuple(version), reply, model)  # type: ignore[arg-type]


def require_model(host: str, expected: str, timeout: float = 2.0) -> ControllerIdentity:
    """The identity, or HardwareError (exit 3) when the controller is another arm than `expected`."""
    ident = identify(host, timeout)
    if ident.model is not None and ident.model != expected:
        raise HardwareError(
            f"robot at {host} is {ident.describe()}, but robot.model is {expected}: refusing to move it "
            "(set robot.model to the arm that is there)", reason="robot-model-mismatch")
    return ident

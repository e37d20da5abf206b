"""The control API's client for the command line (`vservo status`, `start`, `stop`, `reset`): one request
to a running `vservo serve`, over TCP or its unix socket, with the bearer token; the reply's HTTP status
and JSON body. Failing to reach the service is a HardwareError (exit 3)."""

from __future__ import annotations

import http.client
import json
from dataclasses import dataclass
from typing import Any

from vservo.servo.errors import HardwareError, InputError

DEFAULT_PORT = 8642  # `vservo serve --api-port`'s default


class _UnixConnection(http.client.HTTPConnection):
    def __init__(self, path: str, timeout: float) -> None:
        super().__init__("localhost", timeout=timeout)
        self._path = path

    def connect(self) -> None:
        from vservo.daemon.api.server import unix_connection_socket

        self.sock = unix_connection_socket(self._path, self.timeout)


@dataclass(frozen=True)
class ApiClient:
    """Where the service listens (`unix_socket` instead of host and port) and the token it wants."""

    token: str
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    unix_socket: str | None = None

    @property
    def where(self) -> str:
        return self.unix_socket or f"{self.host}:{self.port}"

    def request(self, method: str, path: str, body: dict[str, Any] | None = None,
                timeout_s: float = 10.0) -> tuple[int, dict[str, Any]]:
        """(HTTP status, JSON body); a body that is not JSON comes back as {"error": its text}."""
        if not self.unix_socket and not 0 < self.port <= 65535:
            raise InputError(f"--api-port {self.port}: not a port number")
        try:
            conn = (_UnixConnection(self.unix_socket, timeout_s) if self.unix_socket
                    else http.client.HTTPConnection(self.host, self.port, timeout=timeout_s))
        except http.client.InvalidURL:  # a space or a control character
            raise InputError(f"--api-host {self.host!r}: not a host name or address") from None
        data = b"" if body is None else json.dumps(body).encode()
        headers = {"Authorization": f"Bearer {self.token}"}
        if data:
            headers["Content-Type"] = "application/json"
        try:
            conn.request(method, path, body=data if method != "GET" else None, headers=headers)
            resp = conn.getresponse()
            status, raw = resp.status, resp.read()
        except OSError as exc:
            raise HardwareError(f"vservo serve not reachable at {self.where}: {exc.strerror or exc}",
                                reason="service-unreachable") from None
        finally:
            conn.close()
        try:
            reply = json.loads(raw)
        except ValueError:
            reply = None
        if not isinstance(reply, dict):
            reply = {"error": raw.decode(errors="replace").strip()}
        return status, reply

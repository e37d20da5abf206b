"""The control API server: stdlib ThreadingHTTPServer on 127.0.0.1 (or a unix socket), JSON in and
out, a bearer token on every endpoint but /health (a liveness probe: the state, nothing more).

GET  /status  /health (503 in FAULT)  /metrics (Prometheus text)
POST /start {"target_id", "goal"?, "law"?}   /stop {"reason"?}   /reset
Another method on one of these paths is a 405 with `Allow`.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import os
import re
import socket
import socketserver
import stat
import sys
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

from vservo.daemon.api import metrics as metrics_text
from vservo.daemon.api.auth import authorized
from vservo.daemon.api.requests import (
    MAX_BODY_BYTES,
    RequestError,
    parse_json,
    parse_start,
    parse_stop_reason,
)
from vservo.daemon.api.target import ControlTarget
from vservo.daemon.goal_bounds import GoalBounds
from vservo.daemon.state_machine import State, TransitionError
from vservo.servo.errors import ConfigError, HardwareError, InputError, VservoError

log = logging.getLogger(__name__)
_DECIMAL = re.compile(r"[0-9]+")


class _App:
    def __init__(self, target: ControlTarget, token: str, bounds: GoalBounds) -> None:
        self.target, self.token, self.bounds = target, token, bounds

    def health(self) -> tuple[int, Any]:
        """Liveness without a token: whether the daemon is out of FAULT, and its state; no reasons."""
        state = self.target.status().get("state")
        healthy = state != State.FAULT.value
        return (200 if healthy else 503), {"healthy": healthy, "state": state}

    def get(self, path: str) -> tuple[int, Any]:
        if path == "/status":
            return 200, self.target.status()
        if path == "/health":
            return self.health()
        if path == "/metrics":
            return 200, self.target.metrics()
        raise RequestError(404, f"no such endpoint: GET {path}")

    def post(self, path: str, data: dict[str, Any]) -> tuple[int, Any]:
        if path == "/start":
            req = parse_start(data, self.bounds)
            extra = self.target.start(req.target_id, req.goal, req.law) or {}
            return 200, {"ok": True, "target_id": req.target_id, **extra}
        if path == "/stop":
            self.target.stop(f"api: {parse_stop_reason(data)}")
            return 200, {"ok": True, "state": self.target.status().get("state")}
        if path == "/reset":
            if data:
                raise RequestError(400, "reset takes no fields")
            return 200, {"ok": True, **(self.target.reset() or {})}
        raise RequestError(404, f"no such endpoint: POST {path}")


def _error_status(exc: Exception) -> int:
    if isinstance(exc, RequestError):
        return exc.status
    if isinstance(exc, TransitionError):
        return 409
    if isinstance(exc, InputError):
        return 422
    if isinstance(exc, HardwareError):
        return 503
    return 500


METHODS = {"/status": "GET", "/health": "GET", "/metrics": "GET", "/start": "POST", "/stop": "POST",
           "/reset": "POST"}  # each endpoint's one method


class _Handler(BaseHTTPRequestHandler):
    server_version = "vservo"
    sys_version = ""
    timeout = 10.0  # seconds a client may take to send its request (slow clients hold a thread)

    @property
    def app(self) -> _App:
        return self.server.app  # type: ignore[attr-defined]

    def address_string(self) -> str:
        return self.client_address[0] if isinstance(self.client_address, tuple) else "unix-socket"

    def log_message(self, format: str, *args: object) -> None:
        log.debug("%s %s", self.address_string(), format % args)

    def do_GET(self) -> None:
        if self._path() == "/health":  # no token: a probe (systemd, a load balancer) has none
            self._send(*self.app.health())
            return
        self._serve(lambda: self.app.get(self._path()))

    def do_POST(self) -> None:
        self._serve(lambda: self.app.post(self._path(), parse_json(self._body())))

    def _refuse_method(self) -> None:
        def refuse() -> tuple[int, Any]:  # an endpoint's own path with another method is a 405 (_serve)
            raise RequestError(404, f"no such endpoint: {self.command} {self._path()}")

        self._serve(refuse)

    do_PUT = do_DELETE = do_PATCH = _refuse_method

    def _path(self) -> str:
        return self.path.split("?", 1)[0].rstrip("/") or "/"

    def _body(self) -> bytes:
        length = self.headers.get("Content-Length")
        if length is None:
            if self.headers.get("Transfer-Encoding"):
                raise RequestError(411, "send the body with a Content-Length")
            return b""
        if not _DECIMAL.fullmatch(length):  # ASCII digits only: str.isdigit() accepts "²", int() not
            raise RequestError(400, "Content-Length is not a number")
        if len(length) > 12 or int(length) > MAX_BODY_BYTES:  # int() refuses over 4300 digits
            raise RequestError(413, f"body over {MAX_BODY_BYTES} bytes")
        size = int(length)
        kind = self.headers.get("Content-Type", "application/json").split(";")[0].strip().lower()
        if size and kind != "application/json":
            raise RequestError(415, f"Content-Type must be application/json, not {kind}")
        try:
            body = self.rfile.read(size)
        except OSError:  # the client sent less than it announced and went quiet (self.timeout)
            body = b""
        if len(body) != size:  # a cut body is never read as an empty one (POST /stop {} is a stop)
            self.close_connection = True
            raise RequestError(400, f"body is {len(body)} bytes, Content-Length said {size}")
        return body

    def _serve(self, action: Callable[[], tuple[int, Any]]) -> None:
        if not authorized(self.headers.get("Authorization"), self.app.token):
            self._send(401, {"error": "missing or wrong token: send 'Authorization: Bearer <token>'"},
                       {"WWW-Authenticate": 'Bearer realm="vservo"'})
            return
        allowed = METHODS.get(self._path())
        if allowed is not None and self.command != allowed:
            self.close_connection = True  # a body it may have sent is never read
            self._send(405, {"error": f"{self._path()} takes {allowed}, not {self.command}"},
                       {"Allow": allowed})
            return
        try:
            status, payload = action()
        except Exception as exc:
            status = _error_status(exc)
            if isinstance(exc, VservoError):
                message = exc.message
            else:
                message = f"internal error: {type(exc).__name__}: {exc}"
                log.exception("control API %s %s failed", self.command, self.path)
            payload = {"error": message}
        self._send(status, payload)

    def _send(self, status: int, payload: Any, headers: dict[str, str] | None = None) -> None:
        if isinstance(payload, str):
            body, kind = payload.encode(), metrics_text.CONTENT_TYPE
        else:
            body, kind = (json.dumps(payload, default=str) + "\n").encode(), "application/json"
        self.send_response(status, HTTPStatus(status).phrase)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.end_headers()
        self.wfile.write(body)


# connections the kernel queues before accept(): socketserver's default of 5 makes every 6th client
# of a burst wait for a SYN retransmit (1 s)
LISTEN_BACKLOG = 128


class _QuietErrors:
    """A client that hangs up mid-request is one debug line, not a traceback on stderr."""

    def handle_error(self, request: object, client_address: object) -> None:
        log.debug("control API: connection %s failed: %s", client_address, sys.exc_info()[1])


class _TcpServer(_QuietErrors, ThreadingHTTPServer):
    daemon_threads = True
    request_queue_size = LISTEN_BACKLOG


class _UnixServer(_QuietErrors, socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
    daemon_threads = True
    request_queue_size = LISTEN_BACKLOG


def _check_host(host: str, allow_remote: bool) -> None:
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = host == "localhost"
    if not loopback and not allow_remote:
        raise ConfigError(f"control API host {host}: not a loopback address; anyone on that network could "
                          "move the arm (set allow_remote to mean it)")


class ControlServer:
    """`ControlServer(target, token).start()`; `url` (TCP) or `unix_socket` tell where it listens."""

    def __init__(self, target: ControlTarget, token: str, host: str = "127.0.0.1", port: int = 0,
                 unix_socket: str | Path | None = None, bounds: GoalBounds | None = None,
                 allow_remote: bool = False) -> None:
        self.unix_socket = Path(unix_socket) if unix_socket else None
        if self.unix_socket is not None:
            self._server = self._bind_unix(self.unix_socket)
        else:
            _check_host(host, allow_remote)
            try:
                self._server = _TcpServer((host, port), _Handler)
            except OSError as exc:
                raise ConfigError(f"control API cannot listen on {host}:{port}: {exc.strerror}") from None
        self._server.app = _App(target, token, bounds or GoalBounds())  # type: ignore[attr-defined]
        # a short poll so that close() returns promptly (shutdown waits for the next poll)
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05},
                                        name="vservo-api", daemon=True)

    @staticmethod
    def _bind_unix(path: Path) -> _UnixServer:
        if path.exists() and stat.S_ISSOCK(path.stat().st_mode):
            path.unlink()  # stale socket from a previous run
        try:
            server = _UnixServer(str(path), _Handler)
        except OSError as exc:
            raise ConfigError(f"control API cannot listen on {path}: {exc.strerror}") from None
        os.chmod(path, 0o660)
        return server

    @property
    def address(self) -> tuple[str, int]:
        host, port = self._server.server_address[:2]  # type: ignore[misc]
        return str(host), int(port)

    @property
    def url(self) -> str:
        host, port = self.address
        return f"http://{host}:{port}"

    def start(self) -> ControlServer:
        self._thread.start()
        return self

    def close(self) -> None:
        if self._thread.is_alive():
            self._server.shutdown()
            self._thread.join(timeout=5.0)
        self._server.server_close()
        if self.unix_socket is not None:
            self.unix_socket.unlink(missing_ok=True)

    def __enter__(self) -> ControlServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def unix_connection_socket(path: str | Path, timeout: float = 10.0) -> socket.socket:
    """A connected client socket for the unix-socket API (for tools and tests)."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    s.connect(str(path))
    return s

"""Control API request parsing over real sockets, for what an HTTP client library would never send:
non-ASCII Content-Length digits, integers too long for a float, bodies shorter than announced, bursts of
idle connections. Every one is a 4xx (never a 500, never an operator stop) or is queued by the kernel."""

from __future__ import annotations

import json
import socket
from typing import Any

import pytest

from vservo.daemon.api.server import ControlServer

TOKEN = "s3cret-token-0123456789"


class Target:
    """A control target that only records what reaches it."""

    def __init__(self) -> None:
        self.calls: list[tuple[Any, ...]] = []

    def status(self) -> dict[str, Any]:
        return {"state": "ready", "fault_reason": None}

    def start(self, target_id: int, goal: object, law: str | None) -> dict[str, Any]:
        self.calls.append(("start", target_id, goal, law))
        return {}

    def stop(self, reason: str) -> None:
        self.calls.append(("stop", reason))

    def reset(self) -> None:
        self.calls.append(("reset",))

    def metrics(self) -> str:
        return ""


@pytest.fixture
def api():
    target = Target()
    with ControlServer(target, TOKEN) as server:
        yield server, target


def raw_request(server: ControlServer, head: bytes, body: bytes = b"",
                half_close: bool = True) -> tuple[int, dict]:
    """Sends `head` (request line and headers, without the blank line) and `body` as they are, then
    closes the sending side; returns (status, JSON body)."""
    with socket.create_connection(server.address, timeout=30) as s:
        s.sendall(head + f"\r\nAuthorization: Bearer {TOKEN}\r\n\r\n".encode() + body)
        if half_close:
            s.shutdown(socket.SHUT_WR)
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    status_line, _, rest = data.partition(b"\r\n")
    return int(status_line.split()[1]), json.loads(rest.partition(b"\r\n\r\n")[2])


@pytest.mark.parametrize("length", ["²", "١٢", "1e3", "-1", "0x10", "9" * 5000])
def test_content_length_must_be_ascii_digits(api, length):
    server, target = api
    head = f"POST /stop HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: {length}"
    # http.server decodes headers as Latin-1: "²" arrives as the one byte 0xb2, which str.isdigit() accepts
    encoded = head.encode("latin-1") if length == "²" else head.encode()
    status, body = raw_request(server, encoded)
    assert status in (400, 413) and "internal error" not in body["error"], body
    assert target.calls == []


BIG = "9" * 400


@pytest.mark.parametrize("payload", [
    f'{{"target_id": 1, "goal": {{"translation_m": [{BIG}, 0, 0.3], "rotation_uthetadeg": [180, 0, 0]}}}}',
    f'{{"target_id": {BIG}}}',
    f'{{"target_id": 1, "goal": {{"translation_m": [0, 0, 0.3], "rotation_uthetadeg": [-{BIG}, 0, 0]}}}}',
])
def test_integers_too_long_for_a_float_are_400(api, payload):
    server, target = api
    data = payload.encode()
    head = f"POST /start HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: {len(data)}"
    status, body = raw_request(server, head.encode(), data)
    assert status == 400 and "digits" in body["error"], body
    assert target.calls == []


@pytest.mark.parametrize("sent", [b"", b"{", b'{"reason": "shift'])
def test_a_truncated_body_is_400_not_an_operator_stop(api, sent):
    server, target = api
    head = b"POST /stop HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 40"
    status, body = raw_request(server, head, sent)
    assert status == 400 and f"body is {len(sent)} bytes, Content-Length said 40" in body["error"]
    assert target.calls == []
    # the same request complete is a stop
    whole = b'{"reason": "shift end"}'
    head = f"POST /stop HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: {len(whole)}"
    assert raw_request(server, head.encode(), whole)[0] == 200
    assert target.calls == [("stop", "api: shift end")]


def test_a_burst_of_idle_connections_is_queued_not_dropped():
    """With the server not accepting at all, the kernel completes as many handshakes as the listen
    backlog allows; beyond it, SYNs are dropped and connect() hangs (socketserver's default backlog is 5)."""
    server = ControlServer(Target(), TOKEN)  # bound and listening, never started: nothing accepts
    try:
        idle = [socket.create_connection(server.address, timeout=5.0) for _ in range(64)]
        for s in idle:
            s.close()
    finally:
        server.close()

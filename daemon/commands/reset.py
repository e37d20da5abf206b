"""`vservo reset`: the operator's recovery command for a running `vservo serve` (POST /reset): clears a
latched fault after the cause was inspected; the daemon then unlocks a protective stop, re-uploads the
control script and re-arms the RTDE watchdog, or reconnects."""

from __future__ import annotations

import argparse
import http.client
import json
import socket

from vservo.daemon.commands.serve import DEFAULT_PORT
from vservo.servo.errors import HardwareError, InputError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reset", help="clear a latched fault of the running service (after inspection)",
                       description="Ask the running `vservo serve` to leave FAULT: it unlocks a protective "
                                   "stop, re-uploads the control script and re-arms the RTDE watchdog. "
                                   "Exit code 0 when the reset was accepted.")
    p.add_argument("--api-token-file", required=True, help="the service's API token file")
    p.add_argument("--api-host", default="127.0.0.1")
    p.add_argument("--api-port", type=int, default=DEFAULT_PORT)
    p.add_argument("--api-socket", metavar="PATH", help="the service's unix socket instead of TCP")
    p.add_argument("--json", action="store_true", help="print the service's reply as JSON")
    p.set_defaults(func=reset)


class _UnixConnection(http.client.HTTPConnection):
    def __init__(self, path: str, timeout: float) -> None:
        super().__init__("localhost", timeout=timeout)
        self._path = path

    def connect(self) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(self.timeout)
        self.sock.connect(self._path)


def post(args: argparse.Namespace, path: str, token: str, timeout_s: float = 10.0) -> tuple[int, dict]:
    if not args.api_socket and not 0 < args.api_port <= 65535:
        raise InputError(f"--api-port {args.api_port}: not a port number")
    try:
        conn = (_UnixConnection(args.api_socket, timeout_s) if args.api_socket
                else http.client.HTTPConnection(args.api_host, args.api_port, timeout=timeout_s))
    except http.client.InvalidURL:  # a space or a control character
        raise InputError(f"--api-host {args.api_host!r}: not a host name or address") from None
    try:
        conn.request("POST", path, body=b"", headers={"Authorization": f"Bearer {token}"})
        resp = conn.getresponse()
        status, raw = resp.status, resp.read()
    except OSError as exc:
        where = args.api_socket or f"{args.api_host}:{args.api_port}"
        raise HardwareError(f"vservo serve not reachable at {where}: {exc.strerror or exc}") from None
    finally:
        conn.close()
    try:
        return status, json.loads(raw)
    except ValueError:
        return status, {"error": raw.decode(errors="replace").strip()}


def reset(args: argparse.Namespace) -> int:
    from vservo.daemon.api.auth import read_token
    from vservo.daemon.api.control import RESET_WAIT_S

    # the service answers once its recovery ended (daemon/api/control.py DaemonControl.reset)
    status, body = post(args, "/reset", read_token(args.api_token_file), timeout_s=RESET_WAIT_S + 10.0)
    if args.json:
        print(json.dumps({"status": status, **body}), flush=True)
    elif status == 200:
        print(f"vservo reset: fault cleared; the service is {body.get('state', 'ready')}", flush=True)
    if status == 200:
        return 0
    if status == 503:  # the recovery was tried and failed: the robot, not the request
        raise HardwareError(f"reset failed ({status}): {body.get('error', body)}")
    raise InputError(f"reset refused ({status}): {body.get('error', body)}")

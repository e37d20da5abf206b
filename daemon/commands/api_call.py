"""What `vservo status`, `start`, `stop` and `reset` share: where the running `vservo serve` listens, its
token file, --json, and one request whose refusal is one line and an exit code (2: the service refused
the request, 4xx; 3: it cannot be reached, or the cell failed, 503)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from vservo.daemon.api.client import DEFAULT_PORT
from vservo.servo.errors import HardwareError, InputError


def add_api_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--api-token-file", required=True, help="the service's API token file (mode 0600)")
    p.add_argument("--api-host", default="127.0.0.1", help="the service's --api-host (default 127.0.0.1)")
    p.add_argument("--api-port", type=int, default=DEFAULT_PORT,
                   help=f"the service's --api-port (default {DEFAULT_PORT})")
    p.add_argument("--api-socket", metavar="PATH", help="the service's unix socket instead of TCP")
    p.add_argument("--json", action="store_true", help="print the service's reply as JSON")


def call(args: argparse.Namespace, command: str, method: str, path: str, body: dict[str, Any] | None = None,
         timeout_s: float = 10.0) -> dict[str, Any]:
    """The reply of a 200; with --json it is printed, {"status": HTTP status, ...reply}, whatever the
    status. Any other status raises: 503 HardwareError, else InputError, "<command> refused (409): …"."""
    from vservo.daemon.api.auth import read_token
    from vservo.daemon.api.client import ApiClient

    client = ApiClient(read_token(args.api_token_file), args.api_host, args.api_port, args.api_socket)
    status, reply = client.request(method, path, body, timeout_s=timeout_s)
    if args.json:
        print(json.dumps({"status": status, **reply}), flush=True)
    if status == 200:
        return reply
    error = reply.get("error", reply)
    if status == 503:  # the service tried and the cell failed, or it is not connected
        raise HardwareError(f"{command} failed ({status}): {error}", reason="service-failed")
    raise InputError(f"{command} refused ({status}): {error}", reason=f"http-{status}")

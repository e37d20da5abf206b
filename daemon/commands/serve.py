"""`vservo serve`: the systemd service (config/vservo.service): connect the cell, serve the control API,
servo on request, notify systemd (READY, WATCHDOG, STOPPING) and, on SIGTERM or SIGINT, stop the arm and
exit 0."""

from __future__ import annotations

import argparse

from vservo.daemon.api.client import DEFAULT_PORT
from vservo.daemon.overrides import add_set_argument


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run as the cell's service with the control API",
                       description="Keep the cell connected and servo on request from the control API "
                                   "(HTTP+JSON with a bearer token: GET /status /metrics, POST "
                                   "/start /stop /reset; GET /health without one). Under systemd "
                                   "(Type=notify) it reports READY, WATCHDOG and STOPPING. SIGTERM/SIGINT "
                                   "stop the arm, then exit 0.")
    p.add_argument("--config", required=True, help="cell config YAML")
    add_set_argument(p)
    p.add_argument("--api-token-file", help="file holding the API token (mode 0600); default: the "
                   "systemd credential $CREDENTIALS_DIRECTORY/api-token (LoadCredential=api-token:FILE)")
    p.add_argument("--api-host", default="127.0.0.1", help="API address (default 127.0.0.1)")
    p.add_argument("--api-port", type=int, default=DEFAULT_PORT, help=f"API port (default {DEFAULT_PORT})")
    p.add_argument("--api-socket", metavar="PATH", help="serve the API on this unix socket instead of TCP")
    p.add_argument("--live-view", action="store_true",
                   help="serve each run's channels to the Foxglove app on ws://127.0.0.1:8765 "
                        "(record.live_view_port)")
    p.set_defaults(func=serve, drives_arm=True)


def token_file(given: str | None) -> str:
    """--api-token-file, else the credential systemd passed (LoadCredential=api-token:/etc/vservo/...)."""
    import os

    from vservo.servo.errors import InputError

    if given:
        return given
    creds = os.environ.get("CREDENTIALS_DIRECTORY")
    if creds:
        return os.path.join(creds, "api-token")
    raise InputError("serve: no API token: give --api-token-file FILE, or run under systemd with "
                     "LoadCredential=api-token:FILE")


def serve(args: argparse.Namespace) -> int:
    from vservo.daemon.api.auth import read_token
    from vservo.daemon.api.server import ControlServer
    from vservo.daemon.config import load_config
    from vservo.daemon.serve import ServoDaemon
    from vservo.daemon.service.lifecycle import ServiceLifecycle, run_service
    from vservo.servo.errors import InputError

    config = load_config(args.config, args.overrides)
    token = read_token(token_file(args.api_token_file))
    if not 0 <= args.api_port <= 65535:
        raise InputError(f"--api-port {args.api_port}: not a port number")
    lifecycle = ServiceLifecycle()  # takes NOTIFY_SOCKET out of the environment before children start
    daemon = ServoDaemon(config)
    daemon.live_view = args.live_view
    from vservo.daemon.goal_bounds import GoalBounds
    from vservo.drivers.tag_conventions import dictionary_size

    bounds = GoalBounds(max_tag_id=dictionary_size(config.target.marker_family) - 1)  # the family's ids
    server = ControlServer(daemon.control, token, host=args.api_host, port=args.api_port,
                           unix_socket=args.api_socket, bounds=bounds)
    with server:
        where = args.api_socket or server.url
        print(f"vservo serve: control API on {where}", flush=True)
        return run_service(daemon.main, daemon.safe_stop, lifecycle)

"""`vservo status`: the running service's state and loop figures (GET /status) in one line."""

from __future__ import annotations

import argparse
from typing import Any

from vservo.daemon.commands.api_call import add_api_arguments, call


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("status", help="the running service's state and loop figures",
                       description="Ask the running `vservo serve` for its state, its latched fault, the "
                                   "loop rate, the current run's iterations, overruns and dropped frames, "
                                   "and the last fault (GET /status). Exit code 0 when it answered.")
    add_api_arguments(p)
    p.set_defaults(func=status)


def status_line(reply: dict[str, Any]) -> str:
    """`vservo status: ready; loop 29.9 Hz; run: 152 iterations, 0 overruns, 3 frames dropped; last
    error: none` (a latched fault's reason in brackets after the state)."""
    loop = reply.get("loop") or {}
    state = str(reply.get("state"))
    if reply.get("fault_reason"):
        state += f" ({reply['fault_reason']})"
    last = loop.get("last_error")
    last_error = f"{last.get('reason')} at {last.get('at_utc')}" if isinstance(last, dict) else "none"
    return (f"vservo status: {state}; loop {float(loop.get('rate_hz', 0.0)):.1f} Hz; run: "
            f"{loop.get('iterations', 0)} iterations, {loop.get('overruns', 0)} overruns, "
            f"{loop.get('frames_dropped', 0)} frames dropped; last error: {last_error}")


def status(args: argparse.Namespace) -> int:
    reply = call(args, "status", "GET", "/status")
    if not args.json:
        print(status_line(reply), flush=True)
    return 0

"""`vservo stop`: stop the running service's arm and run (POST /stop); always allowed."""

from __future__ import annotations

import argparse

from vservo.daemon.commands.api_call import add_api_arguments, call


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("stop", help="stop the running service's arm and run",
                       description="Ask the running `vservo serve` to stop the arm (speedStop) and end the "
                                   "run (POST /stop), whatever its state. Exit code 0 when it stopped.")
    p.add_argument("--reason", default="operator stop", help="recorded with the stop (default: operator "
                   "stop)")
    add_api_arguments(p)
    p.set_defaults(func=stop)


def stop(args: argparse.Namespace) -> int:
    reply = call(args, "stop", "POST", "/stop", {"reason": args.reason})
    if not args.json:
        print(f"vservo stop: arm stopped ({args.reason}); the service is {reply.get('state')}", flush=True)
    return 0

"""`vservo reset`: the operator's recovery command for a running `vservo serve` (POST /reset): clears a
latched fault after the cause was inspected; the daemon then unlocks a protective stop, re-uploads the
control script and re-arms the RTDE watchdog, or reconnects."""

from __future__ import annotations

import argparse

from vservo.daemon.commands.api_call import add_api_arguments, call


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reset", help="clear a latched fault of the running service (after inspection)",
                       description="Ask the running `vservo serve` to leave FAULT: it unlocks a protective "
                                   "stop, re-uploads the control script and re-arms the RTDE watchdog. "
                                   "Exit code 0 when the reset was accepted.")
    add_api_arguments(p)
    p.set_defaults(func=reset)


def reset(args: argparse.Namespace) -> int:
    from vservo.daemon.api.control import RESET_WAIT_S

    # the service answers once its recovery ended (daemon/api/control.py DaemonControl.reset)
    reply = call(args, "reset", "POST", "/reset", timeout_s=RESET_WAIT_S + 10.0)
    if not args.json:
        print(f"vservo reset: fault cleared; the service is {reply.get('state', 'ready')}", flush=True)
    return 0

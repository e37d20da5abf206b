"""`vservo check`: the preflight (daemon/check.py): one line per check, exit 0 only when none fails."""

from __future__ import annotations

import argparse
import json

from vservo.daemon.overrides import add_set_argument


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="preflight a cell: config, robot, camera, tag, calibration, token",
                       description="Check a cell before servoing: the config is valid; the robot is "
                                   "reachable, in remote control, the configured model, and its TCP offset; "
                                   "the camera delivers at the configured rate (intrinsics shown); the tag "
                                   "is visible; EGL for the simulator; the calibration file; the API token "
                                   "file's mode. Prints ok / warn / fail per check with a fix. Exit 0 only "
                                   "when nothing fails. Nothing moves.")
    p.add_argument("--config", required=True, help="cell config YAML")
    add_set_argument(p)
    p.add_argument("--api-token-file", metavar="FILE", help="also check the service's API token file (0600)")
    p.add_argument("--json", action="store_true", help="print {ok, checks: [{name, status, detail, fix}]}")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from vservo.daemon.check import EXTRAS_CHECK, run_checks

    checks = run_checks(args.config, args.overrides, args.api_token_file)
    ok = not any(c.status == "fail" for c in checks)
    if args.json:
        print(json.dumps({"ok": ok, "checks": [c.to_json() for c in checks]}), flush=True)
    else:
        for c in checks:
            print(c.line(), flush=True)
    hardware = any(c.status == "fail" and c.name not in ("config", EXTRAS_CHECK) for c in checks)
    return 0 if ok else 3 if hardware else 2

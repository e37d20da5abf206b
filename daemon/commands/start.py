"""`vservo start`: start a run on the running service (POST /start): onto a tag, with the configured
goal and law unless given."""

from __future__ import annotations

import argparse
from typing import Any

from vservo.daemon.commands.api_call import add_api_arguments, call
from vservo.servo.errors import InputError

GOAL_FORM = ("{translation_m: [x, y, z], rotation_uthetadeg: [rx, ry, rz]} (the camera pose in the target "
             "frame, m and degrees, as goal.camera_in_target in the config)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("start", help="start servoing on the running service",
                       description="Ask the running `vservo serve` to servo onto tag TARGET_ID (POST "
                                   "/start), to the configured goal and law unless --goal or --law says "
                                   "otherwise. It answers once the run is started; `vservo status` follows "
                                   "it. Exit code 2 when the service refuses (a bad goal, a run already in "
                                   "progress, a latched fault), 3 when it cannot be reached or the cell "
                                   "failed.")
    p.add_argument("--target-id", type=int, required=True, help="the tag id to servo onto")
    p.add_argument("--goal", metavar="YAML", help=f"the goal as a YAML mapping: {GOAL_FORM}")
    p.add_argument("--law", help="a control law name (default: the configured law.name)")
    add_api_arguments(p)
    p.set_defaults(func=start)


def start_request(args: argparse.Namespace) -> dict[str, Any]:
    """The POST /start body; the service validates the values (daemon/api/requests.py)."""
    from vservo.drivers.yaml_file import parse_yaml

    body: dict[str, Any] = {"target_id": args.target_id}
    if args.goal is not None:
        goal = parse_yaml(args.goal, "--goal", error=InputError)
        if not isinstance(goal, dict):
            raise InputError(f"--goal: expected a mapping {GOAL_FORM}")
        body["goal"] = goal
    if args.law is not None:
        body["law"] = args.law
    return body


def start(args: argparse.Namespace) -> int:
    body = start_request(args)
    reply = call(args, "start", "POST", "/start", body)
    if not args.json:
        goal = body.get("goal")
        goal_text = (f"goal {goal.get('translation_m')} m, {goal.get('rotation_uthetadeg')} deg" if goal
                     else "the configured goal")
        law_text = f"law {body['law']}" if "law" in body else "the configured law"
        print(f"vservo start: {reply.get('state', 'servoing')} onto tag {reply.get('target_id')} with "
              f"{law_text}, {goal_text}", flush=True)
    return 0

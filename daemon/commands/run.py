"""`vservo run`: servo the arm onto the target once, then stop and print a summary."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

from vservo.daemon.config import load_config
from vservo.daemon.overrides import add_set_argument

if TYPE_CHECKING:
    from vservo.daemon.loop import RunSummary


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="servo onto the target once and print a summary",
                       description="Servo the camera onto the configured AprilTag goal, stop the arm, "
                                   "print a one-run summary. Exit code 0 when it converged.")
    p.add_argument("--config", required=True, help="cell config YAML (e.g. config/sim.yaml)")
    add_set_argument(p)
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--record", metavar="PATH",
                   help="write the run's MCAP recording to PATH (default: a new file in record.folder)")
    p.add_argument("--live-view", action="store_true",
                   help="serve the recording's channels to the Foxglove app on ws://127.0.0.1:8765 "
                        "(record.live_view_port), printed at start")
    p.set_defaults(func=run, drives_arm=True)


def format_summary(s: RunSummary) -> str:
    verdict = "converged" if s.converged else f"did not converge ({s.stop_reason})"
    line = (f"vservo run: {verdict} after {s.iterations} iterations in {s.duration_s:.1f} s; "
            f"error {s.initial_error_px:.1f} px -> {s.final_error_px:.2f} px RMS; law {s.law}")
    return line + (f"; recorded to {s.recording}" if s.recording else "")


def run(args: argparse.Namespace) -> int:
    # imported here so that `vservo --help` does not load OpenCV, MuJoCo and ur-rtde
    from vservo.daemon.app.run import run_once
    from vservo.daemon.service.signals import StopSignals

    config = load_config(args.config, args.overrides)
    # the robot is behind the supervised link (the cell's default), as in `vservo serve`: its child
    # process feeds the RTDE watchdog, so no pause of this process can stop the program
    with StopSignals() as signals:  # SIGTERM and SIGINT end the loop, which stops the arm first
        summary = run_once(config, signals.event, record=args.record, live_view=args.live_view)
    print(json.dumps(summary.to_json()) if args.json else format_summary(summary), flush=True)
    if summary.converged or summary.stop_reason == "stop-requested":
        return 0
    return 1

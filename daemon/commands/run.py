"""`vservo run`: servo the arm onto the target once, then stop and print a summary."""

from __future__ import annotations

import argparse
import json
import signal
import threading
from typing import TYPE_CHECKING

from daemon.config import Config, load_config

if TYPE_CHECKING:
    from daemon.loop import RunSummary


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="servo onto the target once and print a summary",
                       description="Servo the camera onto the configured AprilTag goal, stop the arm, "
                                   "print a one-run summary. Exit code 0 when it converged.")
    p.add_argument("--config", required=True, help="cell config YAML (e.g. config/sim.yaml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set law.gain=0.8 (repeatable)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--record", metavar="PATH",
                   help="write the run's MCAP recording to PATH (default: a new file in record.folder)")
    p.add_argument("--live-view", action="store_true",
                   help="serve the recording's channels to the Foxglove app on ws://127.0.0.1")
    p.set_defaults(func=run)


def install_stop_signals(stop: threading.Event) -> None:
    """SIGTERM and SIGINT end the loop, which stops the arm before exiting."""
    def handler(signum, frame):
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def run_once(config: Config, stop: threading.Event | None = None, record: str | None = None,
             live_view: bool = False) -> RunSummary:
    """One servo run on the configured cell, recorded to `record` (or into `record.folder`)."""
    # imported here so that `vservo --help` does not load OpenCV, MuJoCo and ur-rtde
    from daemon.cell import Cell
    from daemon.loop import ServoLoop
    from daemon.recording.session import open_run_recorder

    recorder = open_run_recorder(config, record, live_view=live_view)
    try:
        with Cell(config) as cell:
            parts = cell.parts
            loop = ServoLoop(parts.camera, parts.robot, parts.pipeline, parts.channel,
                             accel=config.robot.accel_m_s2, max_duration_s=config.loop.max_duration_s,
                             frame_timeout_s=config.camera.frame_timeout_s, stop_event=stop,
                             law_name=config.law.name, tap=recorder.write if recorder else None)
            summary = loop.run()
    finally:
        if recorder is not None:
            recorder.close()
    summary.recording = str(recorder.path) if recorder else None
    return summary


def format_summary(s: RunSummary) -> str:
    verdict = "converged" if s.converged else f"did not converge ({s.stop_reason})"
    line = (f"vservo run: {verdict} after {s.iterations} iterations in {s.duration_s:.1f} s; "
            f"error {s.initial_error_px:.1f} px -> {s.final_error_px:.2f} px RMS; law {s.law}")
    return line + (f"; recorded to {s.recording}" if s.recording else "")


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config, args.overrides)
    stop = threading.Event()
    install_stop_signals(stop)
    summary = run_once(config, stop, record=args.record, live_view=args.live_view)
    print(json.dumps(summary.to_json()) if args.json else format_summary(summary), flush=True)
    if summary.converged or summary.stop_reason == "stop-requested":
        return 0
    return 1

"""`vservo run`: servo the arm onto the target once, then stop and print a summary."""

from __future__ import annotations

import argparse
import json
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

from vservo.daemon.config import Config, load_config
from vservo.daemon.overrides import add_set_argument

if TYPE_CHECKING:
    from vservo.daemon.cell import CellParts, Wrappers
    from vservo.daemon.loop import RunSummary, ServoLoop, Tap, TickInfo
    from vservo.daemon.state_machine import StateMachine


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
                   help="serve the recording's channels to the Foxglove app on ws://127.0.0.1")
    p.set_defaults(func=run)


def make_loop(parts: CellParts, config: Config, sm: StateMachine, stop: threading.Event | None,
              tap: Tap | None = None, on_tick: Callable[[TickInfo], object] | None = None) -> ServoLoop:
    """The servo loop over an open cell, with the watchdogs for the camera's rate."""
    from vservo.daemon.loop import LoopGuards, ServoLoop

    return ServoLoop(parts.camera, parts.robot, parts.pipeline, parts.channel,
                     accel=config.robot.accel_m_s2, max_duration_s=config.loop.max_duration_s,
                     frame_timeout_s=config.camera.frame_timeout_s, stop_event=stop,
                     law_name=config.law.name, tap=tap, sm=sm, on_tick=on_tick,
                     guards=LoopGuards.for_rate(config.camera.rate_hz))


def run_once(config: Config, stop: threading.Event | None = None, record: str | None = None,
             live_view: bool = False, sm: StateMachine | None = None,
             wrappers: Wrappers | None = None) -> RunSummary:
    """One servo run on the configured cell, recorded to `record` (or into `record.folder`). The state
    machine goes IDLE → CONNECTING → READY → SERVOING → its end state; a failed connect latches FAULT."""
    # imported here so that `vservo --help` does not load OpenCV, MuJoCo and ur-rtde
    from vservo.daemon.cell import Cell
    from vservo.daemon.recording.session import open_run_recorder
    from vservo.daemon.state_machine import State, StateMachine
    from vservo.servo.errors import VservoError

    sm = sm or StateMachine()
    recorder = open_run_recorder(config, record, live_view=live_view)
    try:
        sm.transition(State.CONNECTING, f"opening the cell of {config.source}")
        try:
            with Cell(config, wrappers) as cell:
                sm.transition(State.READY, "robot connected, camera delivering")
                loop = make_loop(cell.parts, config, sm, stop, tap=recorder.write if recorder else None)
                summary = loop.run()
        except VservoError as exc:
            if sm.state is State.CONNECTING:
                sm.fault(f"connect: {exc.reason}")
            raise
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
    from vservo.daemon.service.signals import StopSignals

    config = load_config(args.config, args.overrides)
    with StopSignals() as signals:  # SIGTERM and SIGINT end the loop, which stops the arm first
        summary = run_once(config, signals.event, record=args.record, live_view=args.live_view)
    print(json.dumps(summary.to_json()) if args.json else format_summary(summary), flush=True)
    if summary.converged or summary.stop_reason == "stop-requested":
        return 0
    return 1

"""Running the servo loop on a cell: the one place that the CLI (`vservo run`), the service (`vservo
serve`), the soak and the fault suite build a loop and run it."""

from __future__ import annotations

import threading
from collections.abc import Callable

from vservo.daemon.app.cell import Cell, CellParts, Wrappers
from vservo.daemon.app.gc_policy import no_full_collections
from vservo.daemon.app.recording import calibration_message, open_run_recorder, write_scene
from vservo.daemon.config import Config
from vservo.daemon.loop import LoopGuards, RunSummary, ServoLoop, Tap, TickInfo
from vservo.daemon.state_machine import State, StateMachine
from vservo.drivers.recording import channels as ch
from vservo.servo.errors import VservoError


def make_loop(parts: CellParts, config: Config, sm: StateMachine, stop: threading.Event | None,
              tap: Tap | None = None, on_tick: Callable[[TickInfo], object] | None = None) -> ServoLoop:
    """The servo loop over an open cell, with the watchdogs for the camera's rate."""
    return ServoLoop(parts.camera, parts.robot, parts.pipeline, parts.channel,
                     accel=config.robot.accel_m_s2, max_duration_s=config.loop.max_duration_s,
                     frame_timeout_s=config.camera.frame_timeout_s, stop_event=stop,
                     law_name=config.law.name, tap=tap, sm=sm, on_tick=on_tick,
                     guards=LoopGuards.for_rate(config.camera.rate_hz, config.loop.command_timeout_s))


def run_once(config: Config, stop: threading.Event | None = None, record: str | None = None,
             live_view: bool = False, sm: StateMachine | None = None,
             wrappers: Wrappers | None = None) -> RunSummary:
    """One servo run on the configured cell, recorded to `record` (or into `record.folder`). The state
    machine goes IDLE → CONNECTING → READY → SERVOING → its end state; a failed connect latches FAULT."""
    sm = sm or StateMachine()
    recorder = open_run_recorder(config, record, live_view=live_view)
    try:
        sm.transition(State.CONNECTING, f"opening the cell of {config.source}")
        try:
            with Cell(config, wrappers) as cell:
                sm.transition(State.READY, "robot connected, camera delivering")
                if recorder is not None:
                    recorder.write(ch.CALIBRATION, 0.0, calibration_message(config, cell.parts.arm.X_EP))
                    write_scene(recorder, config, cell.parts.arm)
                loop = make_loop(cell.parts, config, sm, stop, tap=recorder.write if recorder else None)
                with no_full_collections():
                    summary = loop.run()
        except VservoError as exc:
            if sm.state is State.CONNECTING:
                sm.fault(f"connect: {exc.stop_reason}", code=exc.stop_reason.code)
            raise
    finally:
        if recorder is not None:
            recorder.close()
    summary.recording = str(recorder.path) if recorder else None
    return summary

"""The servo loop, paced by camera frames: read a frame and the robot state, tick the pipeline, send the
twist or stop. Every way out of the loop (convergence, tag loss, timeout, fault, exception, signal)
stops the arm through the command channel and records one reason."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from daemon.command_channel import CommandChannel
from daemon.pipeline import Pipeline, TickResult
from daemon.recording import channels as ch
from drivers.interfaces import Camera, Frame, Robot, RobotState
from servo.errors import VservoError

log = logging.getLogger(__name__)


@dataclass
class RunSummary:
    converged: bool
    iterations: int
    final_error_px: float
    duration_s: float
    stop_reason: str
    initial_error_px: float = float("nan")
    law: str = ""
    final_q: list[float] | None = None  # joint angles after the final stop (rad)
    recording: str | None = None
    extra: dict[str, object] = field(default_factory=dict)

    def to_json(self) -> dict:
        d = asdict(self)
        for k in ("final_error_px", "initial_error_px"):
            if not np.isfinite(d[k]):
                d[k] = None
        return d


Tap = Callable[[str, float, object], None]


def _safety_refusal(state: RobotState) -> str | None:
    if state.emergency_stopped:
        return "emergency-stop"
    if state.protective_stopped:
        return "protective-stop"
    if not state.program_running:
        return "control-script-not-running"
    return None


class ServoLoop:
    def __init__(self, camera: Camera, robot: Robot, pipeline: Pipeline, channel: CommandChannel, *,
                 accel: float, max_duration_s: float, frame_timeout_s: float,
                 tap: Tap | None = None, stop_event: threading.Event | None = None,
                 law_name: str = "") -> None:
        self.camera = camera
        self.robot = robot
        self.pipeline = pipeline
        self.channel = channel
        self.accel = accel
        self.max_duration_s = max_duration_s
        self.frame_timeout_s = frame_timeout_s
        self.tap = tap or (lambda channel, t, message: None)
        self.stop_event = stop_event or threading.Event()
        self.law_name = law_name
        self._async_reason: str | None = None
        self._recorded_goal: object | None = None
        channel.on_timeout = self._on_channel_timeout

    def _on_channel_timeout(self, reason: str) -> None:
        self._async_reason = reason

    def run(self) -> RunSummary:
        t0 = time.monotonic()
        iterations = 0
        first_error = float("nan")
        last_error = float("nan")
        reason = "unknown"
        converged = False
        try:
            while True:
                if self.stop_event.is_set():
                    reason = "stop-requested"
                    break
                if self._async_reason:
                    reason = self._async_reason
                    break
                if time.monotonic() - t0 > self.max_duration_s:
                    reason = "max-duration"
                    break
                frame = self.camera.read(self.frame_timeout_s)
                state = self.robot.state()
                refusal = _safety_refusal(state)
                if refusal:
                    reason = refusal
                    break
                now = time.monotonic()
                result = self.pipeline.tick(frame, state, now)
                iterations += 1
                self._record(frame, state, now, result)
                if np.isfinite(result.error_px):
                    last_error = result.error_px
                    if not np.isfinite(first_error):
                        first_error = result.error_px
                if result.converged:
                    converged, reason = True, "converged"
                    break
                if result.stop_reason:
                    reason = result.stop_reason
                    break
                if not self.channel.send(result.V_B_cmd, self.accel):
                    reason = "robot-refused-command"
                    break
        except VservoError as exc:
            reason = exc.reason
            log.error("%s", exc.message)
            self._stop(reason)
            raise
        except BaseException as exc:
            reason = f"exception:{type(exc).__name__}"
            self._stop(reason)
            raise
        self._stop(reason)
        summary = RunSummary(converged=converged, iterations=iterations, final_error_px=last_error,
                             duration_s=time.monotonic() - t0, stop_reason=reason,
                             initial_error_px=first_error, law=self.law_name, final_q=self._final_q())
        self.tap(ch.SUMMARY, time.monotonic(), summary.to_json())
        return summary

    def _final_q(self) -> list[float] | None:
        try:
            return [float(v) for v in self.robot.state().q]
        except Exception as exc:
            log.warning("could not read the final joint state: %s", exc)
            return None

    def _stop(self, reason: str) -> None:
        try:
            self.channel.stop(reason)
        except Exception as exc:
            log.error("speedStop after '%s' failed: %s", reason, exc)
        self.tap(ch.STOP, time.monotonic(), {"reason": reason})

    def _record(self, frame: Frame, state: RobotState, now: float, result: TickResult) -> None:
        """One tick on the recorder's channels, the frame first (daemon/recording/channels.py)."""
        t = frame.t_capture
        self.tap(ch.FRAME, t, frame)
        self.tap(ch.TICK, t, {"now": now, "frame_seq": frame.seq})
        self.tap(ch.DETECTIONS, t, result.detections)
        self.tap(ch.ROBOT_STATE, state.t_received, state)
        goal = self.pipeline.goal(frame.camera)
        if goal is not self._recorded_goal:
            self.tap(ch.GOAL, t, goal)
            self._recorded_goal = goal
        if result.law_output is not None:
            self.tap(ch.LAW, t, result.law_output)
        self.tap(ch.TWIST_RAW, t, result.V_B_raw)
        self.tap(ch.TWIST_CMD, t, result.V_B_cmd)

"""The servo loop, paced by camera frames: read a frame and the robot state, check the watchdogs, tick the
pipeline, send the twist or stop. Every way out of the loop (convergence, tag loss, timeout, watchdog,
fault, exception, signal) stops the arm through the command channel, records one reason and moves the
state machine (daemon/state_machine.py) to CONVERGED, HOLDING, READY or FAULT (end_state)."""

from __future__ import annotations

import logging
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from vservo.daemon.command_channel import CommandChannel
from vservo.daemon.pipeline import Pipeline, TickResult
from vservo.daemon.state_machine import State, StateMachine, Transition, TransitionError
from vservo.drivers.interfaces import Camera, Frame, Robot, RobotState
from vservo.drivers.recording import channels as ch
from vservo.drivers.recording import codec
from vservo.drivers.recording.recorder import RecordingError
from vservo.servo.errors import VservoError
from vservo.servo.planning.planner import PlanningError
from vservo.servo.safety.blockage import Blockage
from vservo.servo.safety.status import SafetyStatus
from vservo.servo.safety.watchdogs import LoopOverrun, RobotStateFreshness, robot_state_max_stale_s
from vservo.servo.stop_reason import Outcome, StopCode, StopReason, first_reason

log = logging.getLogger(__name__)


@dataclass
class RunSummary:
    converged: bool
    iterations: int
    final_error_px: float
    duration_s: float
    stop_reason: str  # the StopReason's label (servo/stop_reason.py)
    stop_message: str = ""  # its one line for the operator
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

_END_STATE = {Outcome.CONVERGED: State.CONVERGED, Outcome.ENDED: State.READY, Outcome.FAULT: State.FAULT,
              Outcome.HOLD: State.HOLDING}


def end_state(reason: StopReason) -> State:
    """The state a run ends in for its (first) stop reason."""
    return _END_STATE[reason.outcome]


def controller_refusal(state: RobotState) -> StopReason | None:
    """The controller's own safety flags, as a stop reason with the operator's one line."""
    if state.emergency_stopped:
        return StopReason(StopCode.EMERGENCY_STOP, "the controller reports an emergency stop: release it, "
                          "power the arm on and release its brakes, then reset")
    if state.protective_stopped:
        return StopReason(StopCode.PROTECTIVE_STOP, "the controller reports a protective stop: remove its "
                          "cause, then reset (the controller unlocks it from 5 s after the stop)")
    if not state.program_running:
        return StopReason(StopCode.CONTROL_SCRIPT_NOT_RUNNING,
                          f"the controller's program is not running (runtime state {state.runtime_state}): "
                          "its RTDE watchdog, a dashboard or pendant stop ended it (the robot link's log "
                          "says how it fed the watchdog); reset to re-upload it")
    return None


@dataclass
class LoopGuards:
    """The loop's watchdogs (servo/safety/watchdogs.py), fresh for every run. Frame age and frame
    interval are judged inside the pipeline (daemon/pipeline.py), so that replay decides the same."""

    state_freshness: RobotStateFreshness
    overrun: LoopOverrun

    @classmethod
    def for_rate(cls, rate_hz: float, min_budget_s: float = 0.0) -> LoopGuards:
        """Controller timestamp frozen for at most robot_state_max_stale_s (servo/safety/watchdogs.py;
        the robot link child checks the same every 10 ms); processing (frame in → command out) over 3
        periods, and over `min_budget_s` (the command timeout, which has stopped the arm by then: a
        120 Hz loop on a busy machine drops frames instead of ending where a 30 Hz one would go on):
        that tick's command is held, five in a row end the run. The first ticks of a run take ~75 ms
        on a loaded machine, so tighter budgets stop healthy runs; the arm's safety does not depend on
        them (the command timeout and the holds do that)."""
        period = 1.0 / rate_hz
        return cls(RobotStateFreshness(robot_state_max_stale_s(rate_hz)),
                   LoopOverrun(period, overrun_factor=3.0, max_consecutive=5, min_budget_s=min_budget_s))


@dataclass
class TickInfo:
    """What the loop reports after each tick (metrics, service watchdog)."""

    t: float  # host time the tick ended
    latency_s: float | None  # frame capture to command sent
    overrun: bool
    safety_status: SafetyStatus | None  # the filter's, when it ran
    hold: StopCode | None = None  # why the tick held the arm without the filter (a lost tag, a late frame)
    frames_dropped: int = 0  # frames the camera numbered between the previous tick's and this one's
    processing_s: float | None = None  # the frame handed to the loop (camera.read returned) to command sent


class ServoLoop:
    def __init__(self, camera: Camera, robot: Robot, pipeline: Pipeline, channel: CommandChannel, *,
                 accel: float, max_duration_s: float, frame_timeout_s: float,
                 tap: Tap | None = None, stop_event: threading.Event | None = None,
                 law_name: str = "", sm: StateMachine, guards: LoopGuards,
                 on_tick: Callable[[TickInfo], object] | None = None) -> None:
        self.camera = camera
        self.robot = robot
        self.pipeline = pipeline
        self.channel = channel
        self.accel = accel
        self.max_duration_s = max_duration_s
        self.frame_timeout_s = frame_timeout_s
        self._tap_to = tap or (lambda channel, t, message: None)
        self._recording_failure: StopReason | None = None
        self._blockage: Blockage | None = None  # the latest tick's (daemon/pipeline.py TickResult)
        self.stop_event = stop_event or threading.Event()
        self.law_name = law_name
        self.sm = sm
        self.guards = guards
        self.on_tick = on_tick
        self._async_reason: StopReason | None = None  # a stop decided outside the loop's thread
        self.stops: list[tuple[float, StopReason]] = []  # (host time, reason) of every stop, holds included
        self._recorded_goal: object | None = None
        self._frames = FrameGaps()
        self._margins = BorderMargins()
        self._transitions: list[Transition] = []
        self._transitions_lock = threading.Lock()
        _listener_for(self.sm).target = self
        channel.on_timeout = self._on_channel_timeout

    def tap(self, channel: str, t: float, message: object) -> None:
        """Records through the run's tap. A recording that cannot be written (a full disk) stops the
        run with its own reason (recording-failed) at the end of the tick, never with an exception;
        nothing more is recorded."""
        if self._recording_failure is not None:
            return
        try:
            self._tap_to(channel, t, message)
        except RecordingError as exc:
            self._recording_failure = exc.stop_reason

    # ------------------------------------------------------------ asynchronous events
    def _on_channel_timeout(self, reason: StopReason) -> None:
        """From the keep-alive thread, which already sent speedStop: the arm holds; the pipeline decides
        from the late frame whether the run goes on (daemon/pipeline.py, frame-late)."""
        if reason.code is StopCode.ROBOT_LINK_STUCK:  # the loop's own call is blocked: latch from here
            self._async_reason = reason
            self.stops.append((time.monotonic(), reason))
            self.sm.fault(str(reason), code=reason.code)
            return
        self._hold(reason)

    def _hold(self, reason: StopReason) -> None:
        """SERVOING → HOLDING once per hold; the reason's label joins the run's stops."""
        if self.sm.state is State.SERVOING:
            self.stops.append((time.monotonic(), reason))
            self._leave_servoing(State.HOLDING, reason)

    def request_stop(self, reason: StopReason) -> None:
        """Ends the run with `reason` before its next command (any thread; the control API's stop). The
        caller stops the arm itself at once (CommandChannel.stop)."""
        self._async_reason = self._async_reason or reason

    def _resume(self) -> None:
        if self.sm.state is State.HOLDING:
            self.sm.transition(State.SERVOING, "resumed: fresh command")

    def _queue_transition(self, t: Transition) -> None:
        # listeners may run in any thread; the recorder is written from the loop's thread only
        with self._transitions_lock:
            self._transitions.append(t)

    def _flush_transitions(self) -> None:
        with self._transitions_lock:
            pending, self._transitions = self._transitions, []
        for t in pending:
            self.tap(ch.STATE, t.t, {"from": t.src.value, "to": t.dst.value, "reason": t.reason})

    def _leave_servoing(self, dst: State, reason: StopReason) -> None:
        """Moves to `dst` if the state machine allows it now (FAULT always; HOLDING only from SERVOING)."""
        try:
            if dst is State.FAULT or self.sm.state is not dst:
                self.sm.transition(dst, str(reason), code=reason.code)
        except TransitionError as exc:
            log.debug("state unchanged at the end of the run: %s", exc.message)

    # ------------------------------------------------------------ the loop
    def run(self) -> RunSummary:
        t0 = time.monotonic()
        if self.sm.state is not State.SERVOING:  # the control API moves it there before the run starts
            self.sm.transition(State.SERVOING, f"servo start (law {self.law_name or 'configured'})")
        self._flush_transitions()
        iterations = 0
        first_error = float("nan")
        last_error = float("nan")
        reason: StopReason | None = None
        converged = False
        try:
            while True:
                reason = self._between_ticks(t0)
                if reason:
                    break
                frame = self._read_frame()
                t_in = time.monotonic()  # the frame is ours: the loop's own share of the latency starts
                state = self.robot.state()
                now = time.monotonic()
                guard = self._input_guard(state, now)
                if guard:
                    reason = guard
                    break
                result = self.pipeline.tick(frame, state, now)
                self._note_blockage(result.blockage, now)
                self._margins.note(frame, result)
                iterations += 1
                if np.isfinite(result.error_px):
                    last_error = result.error_px
                    if not np.isfinite(first_error):
                        first_error = result.error_px
                reason = self._outcome(result, iterations)
                try:
                    if reason is None:
                        reason = self._send(frame, result, t_in)
                finally:  # the tick's record (JPEG, JSON) after its command: not in the latency
                    self._record(frame, state, now, result)
                reason = reason or self._recording_failure
                if reason:
                    converged = reason.code is StopCode.CONVERGED
                    break
        except PlanningError as exc:  # no admissible plan: the arm stops, the run ends holding (a summary)
            log.error("%s", exc.message)
            reason = exc.stop_reason
        except BaseException as exc:  # a VservoError (hardware) or a bug: either way the arm stops first
            if isinstance(exc, VservoError):
                log.error("%s", exc.message)
            self._finish(StopReason.from_error(exc))
            self._detach()
            raise
        self._finish(reason)
        summary = RunSummary(converged=converged, iterations=iterations, final_error_px=last_error,
                             duration_s=time.monotonic() - t0, stop_reason=reason.label,
                             stop_message=reason.message,
                             initial_error_px=first_error, law=self.law_name, final_q=self._final_q(),
                             extra={"final_state": self.sm.state.value, "fault_reason": self.sm.fault_reason,
                                    "holds": [why.label for _, why in self.stops],
                                    "frames_read": self._frames.read, "frames_dropped": self._frames.dropped,
                                    **self._margins.summary()})
        self.tap(ch.SUMMARY, time.monotonic(), summary.to_json())
        self._detach()
        return summary

    def _read_frame(self) -> Frame:
        frame = self.camera.read(self.frame_timeout_s)
        self._frames.note(frame.seq)
        return frame

    def _detach(self) -> None:
        """The run is over: the state machine and the channel (both outlive it) let go of this loop."""
        forwarder = _listener_for(self.sm)
        if forwarder.target is self:
            forwarder.target = None
        if self.channel.on_timeout == self._on_channel_timeout:
            self.channel.on_timeout = None

    def _between_ticks(self, t0: float) -> StopReason | None:
        self._flush_transitions()
        if self._async_reason or self._recording_failure:
            return self._async_reason or self._recording_failure
        if self.stop_event.is_set():
            return StopReason(StopCode.STOP_REQUESTED, "stop requested (signal)")
        if time.monotonic() - t0 > self.max_duration_s:
            timeout = f"no convergence within {self.max_duration_s:g} s"
            if self._blockage is not None:  # the filter held the arm: that, not the time, is the reason
                return StopReason(StopCode.BLOCKED, f"{self._blockage.describe(time.monotonic())}; {timeout}")
            return StopReason(StopCode.MAX_DURATION, timeout)
        return None

    def _note_blockage(self, blockage: Blockage | None, now: float) -> None:
        """Logs when the safety filter starts holding the twist down for good, and when it lets go."""
        before, self._blockage = self._blockage, blockage
        if blockage is not None and (before is None or before.since != blockage.since):
            log.warning("blocked: %s; the safety filter passes %.0f%% of the asked twist",
                        blockage.describe(now), 100 * blockage.passed)
        elif blockage is None and before is not None:
            log.info("no longer blocked: %s", before.describe(now))

    @staticmethod
    def _outcome(result: TickResult, iterations: int) -> StopReason | None:
        """The run ends on this tick: on the goal, or the pipeline's stop (tag lost too long, …)."""
        if result.converged:
            return StopReason(StopCode.CONVERGED, f"on the goal after {iterations} ticks")
        return result.stop_reason

    def _input_guard(self, state: RobotState, now: float) -> StopReason | None:
        """Controller safety flags, then the freshness of the robot state (its timestamp must advance)."""
        found = first_reason(controller_refusal(state), self.guards.state_freshness.check(state, now))
        if found is not None:
            log.warning("stop: %s", found)
        return found

    def _send(self, frame: Frame, result: TickResult, t_in: float) -> StopReason | None:
        """Sends the tick's twist, or speedStop when this tick overran its budget (a command built on a
        frame that old is not sent); the reason to end the run, or None."""
        overrun = self.guards.overrun.check(t_in, time.monotonic())
        late = self.guards.overrun.consecutive > 0
        V_B = np.zeros(6) if late else result.V_B_cmd
        if self._async_reason:  # a stop requested while this tick ran: its command is not sent
            return self._async_reason
        sent = self.channel.send(V_B, self.accel) if np.any(V_B) else self.channel.hold()
        if not sent:
            return self._refusal_reason()
        t_sent = time.monotonic()
        if np.any(V_B):
            self._resume()
        elif late:
            self._hold(StopReason(StopCode.LOOP_OVERRUN, "holding: this tick overran its budget"))
        else:
            why = f"zero twist from the safety filter ({result.safety_status})"
            self._hold(result.hold or StopReason(StopCode.SAFETY_HOLD, why))
        if self.on_tick is not None:
            self.on_tick(TickInfo(t_sent, t_sent - frame.t_capture, late, result.safety_status,
                                  None if result.hold is None else result.hold.code, self._frames.last_gap,
                                  processing_s=t_sent - t_in))
        if overrun is not None:
            log.warning("stop: %s", overrun)
            return overrun
        return None

    def _refusal_reason(self) -> StopReason:
        """Why the controller refused a command: its safety flags when they say, else a plain refusal."""
        refused = StopReason(StopCode.ROBOT_REFUSED_COMMAND, "the controller refused the command")
        try:
            return controller_refusal(self.robot.state()) or refused
        except VservoError:
            return refused

    def _finish(self, reason: StopReason) -> None:
        """speedStop, then the state the run ends in (end_state), recorded. When the RTDE link itself is
        in doubt, the independent path (dashboard `stop`) goes first."""
        self.stops.append((time.monotonic(), reason))
        if reason.link_in_doubt:
            try:
                self.channel.independent_stop()
            except Exception as exc:
                log.error("independent stop after '%s' failed: %s", reason.label, exc)
        self._stop(reason)
        self._leave_servoing(end_state(reason), reason)
        self._flush_transitions()

    def _final_q(self) -> list[float] | None:
        try:
            return [float(v) for v in self.robot.state().q]
        except Exception as exc:
            log.warning("could not read the final joint state: %s", exc)
            return None

    def _stop(self, reason: StopReason) -> None:
        try:
            self.channel.stop(str(reason))
        except Exception as exc:
            log.error("speedStop after '%s' failed: %s", reason.label, exc)
        self.tap(ch.STOP, time.monotonic(), {"reason": reason.label, "code": reason.code.value,
                                             "message": reason.message})

    def _record(self, frame: Frame, state: RobotState, now: float, result: TickResult) -> None:
        """One tick on the recorder's channels, the frame first (drivers/recording/channels.py)."""
        t = frame.t_capture
        self.tap(ch.FRAME, t, frame)
        tick: dict[str, object] = {"now": now, "frame_seq": frame.seq}
        if result.plan_event is not None:  # replay switches plans in at the ticks the run did
            tick["plan"] = result.plan_event
        # which markers of the board this tick rests on (a late frame is not looked at)
        if self.pipeline.settings.board is not None and not result.frame_late:
            tick.update(markers_used=list(result.markers_used),
                        markers_rejected=list(result.markers_rejected))
        self.tap(ch.TICK, t, tick)
        self.tap(ch.DETECTIONS, t, result.detections)
        if result.observation is not None and result.observation.X_CT is not None:
            self.tap(ch.TARGET_POSE, t, {"X_CT": result.observation.X_CT})
        self.tap(ch.ROBOT_STATE, state.t_received, state)
        goal = self.pipeline.goal(frame.camera)
        if goal is not self._recorded_goal:
            self.tap(ch.GOAL, t, goal)
            self._recorded_goal = goal
        plan = result.plan  # the `planned` law's plan, when made or re-made, encoded by the plan worker
        if plan is not None and plan.plan is not None:
            if plan.record is not None:
                self.tap(ch.PLAN, t, codec.EncodedPlan(plan.record, plan.plan.points_px))
            else:
                log.warning("the plan is tracked but not recorded: %s", plan.unrecordable)
        if result.law_output is not None:
            self.tap(ch.LAW, t, result.law_output)
        self.tap(ch.TWIST_RAW, t, result.V_B_raw)
        self.tap(ch.TWIST_CMD, t, result.V_B_cmd)


class BorderMargins:
    """The smallest distance (px) of a servoed corner to the image edge over the run, and, for a law that
    plans, its plan's (the law's `plan_margin_px` diagnostic): the tracked run may come closer to the
    edge than the plan by its tracking error."""

    def __init__(self) -> None:
        self.executed = self.planned = float("inf")

    def note(self, frame: Frame, result: TickResult) -> None:
        if result.observation is not None:
            margins = frame.camera.border_margin(result.observation.points_px)
            self.executed = min(self.executed, float(np.min(margins, initial=np.inf)))
        if result.law_output is not None and "plan_margin_px" in result.law_output.diagnostics:
            self.planned = min(self.planned, result.law_output.diagnostics["plan_margin_px"])

    def summary(self) -> dict[str, float]:
        """{"min_border_margin_px", "plan_margin_px"}, each only when measured."""
        out = {"min_border_margin_px": self.executed, "plan_margin_px": self.planned}
        return {k: round(v, 3) for k, v in out.items() if np.isfinite(v)}


class FrameGaps:
    """Frames read in a run, and frames the camera numbered (Frame.seq) that the loop never got: a
    free-running camera's frames that came while the loop was busy are dropped, and counted here."""

    def __init__(self) -> None:
        self.read = self.dropped = self.last_gap = 0
        self._last_seq: int | None = None

    def note(self, seq: int) -> None:
        self.read += 1
        self.last_gap = 0 if self._last_seq is None else max(0, seq - self._last_seq - 1)
        self.dropped += self.last_gap
        self._last_seq = seq


class _Forwarder:
    """The one listener a loop registers on a state machine, pointed at the loop running now: a
    service runs many loops on one machine, and a listener per loop would keep every past loop alive."""

    def __init__(self) -> None:
        self.target: ServoLoop | None = None

    def __call__(self, t: Transition) -> None:
        target = self.target
        if target is not None:
            target._queue_transition(t)


_FORWARDERS: weakref.WeakKeyDictionary[StateMachine, _Forwarder] = weakref.WeakKeyDictionary()
_FORWARDERS_LOCK = threading.Lock()


def _listener_for(sm: StateMachine) -> _Forwarder:
    with _FORWARDERS_LOCK:
        forwarder = _FORWARDERS.get(sm)
        if forwarder is None:
            forwarder = _FORWARDERS[sm] = _Forwarder()
            sm.add_listener(forwarder)
        return forwarder

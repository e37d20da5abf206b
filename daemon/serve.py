"""The service: one cell kept connected, servo runs started and stopped through
the control API, the state machine latching faults until an operator reset, and the systemd lifecycle.

The robot is behind the supervised link (drivers/robot_link/): the ur-rtde control client runs in a child
process that stops the arm if this one dies.

Threads: the main thread owns the cell and runs the servo loop (signals arrive there); the API thread
only moves the state machine and hands requests over (DaemonControl); the command channel's keep-alive
feeds the RTDE watchdog the whole time. Every stop goes through the command channel.

Operator reset (POST /reset, `vservo reset`): FAULT → IDLE, then the main thread recovers: dashboard
`unlock protective stop` when the controller shows one, re-upload of the control script and re-arming
of the RTDE watchdog (URRobot.restart_control_script); a lost link gets a full reconnect instead. The
API answers once the recovery ended, READY or FAULT again (DaemonControl.reset).
"""

from __future__ import annotations

import logging
import threading
from dataclasses import replace

from vservo.daemon.api.control import DaemonControl, bind_metrics
from vservo.daemon.api.metrics import ServoMetrics
from vservo.daemon.api.requests import StartRequest
from vservo.daemon.app.cell import Cell, Wrappers, law_from_config, make_safety, pipeline_settings
from vservo.daemon.app.gc_policy import no_full_collections
from vservo.daemon.app.run import make_loop
from vservo.daemon.config import Config, GoalConfig
from vservo.daemon.loop import ServoLoop, TickInfo, controller_refusal
from vservo.daemon.pipeline import Pipeline
from vservo.daemon.service.lifecycle import ServiceLifecycle
from vservo.daemon.state_machine import State, StateMachine
from vservo.drivers.robot_link.dashboard import Dashboard
from vservo.drivers.robot_link.proxy import supervised_robot
from vservo.servo.errors import ConfigError, HardwareError, VservoError
from vservo.servo.pose_setting import Pose
from vservo.servo.safety.status import SafetyStatus
from vservo.servo.stop_reason import Outcome, StopCode, StopReason

log = logging.getLogger(__name__)
IDLE_POLL_S = 0.05


class ServoDaemon:
    def __init__(self, config: Config) -> None:
        self.config = config
        self.sm = StateMachine()
        self.metrics = ServoMetrics(states=[s.value for s in State])
        bind_metrics(self.sm, self.metrics)
        self.control = DaemonControl(self.sm, self.metrics, self._on_start, self._on_stop,
                                     run_in_progress=lambda: self._loop is not None, recovers=True)
        self._cell: Cell | None = None
        self._pending: tuple[Config, Pipeline] | None = None
        self._loop: ServoLoop | None = None
        self._wake = threading.Event()
        self._lc: ServiceLifecycle | None = None
        self.live_view = False  # each run's channels to the Foxglove app (vservo serve --live-view)

    # ------------------------------------------------------------ called from the API thread
    def _on_start(self, req: StartRequest) -> None:
        """Builds the run's pipeline now, so a bad law is a 422 before anything moves."""
        cell = self._cell
        if cell is None or cell.parts is None:
            raise HardwareError("the cell is not connected", reason="not-connected")
        self._pending = self._pipeline_for(cell, req)
        self._wake.set()

    def _on_stop(self, reason: str) -> None:
        self._pending = None
        loop, cell = self._loop, self._cell
        if loop is not None:
            loop.request_stop(StopReason(StopCode.API_STOP, reason))
        if cell is not None and cell.parts is not None:
            cell.parts.channel.stop(reason)

    def _run_config(self, req: StartRequest) -> Config:
        """The config this run really uses (the request's target, goal and law), as its recording keeps
        it, so that `vservo replay` rebuilds the same pipeline."""
        c = self.config
        name = req.law or c.law.name
        law = replace(c.law, name=name, params=c.law.params if name == c.law.name else {})
        goal = c.goal if req.goal is None else GoalConfig(
            Pose(tuple(req.goal.translation_m), tuple(req.goal.rotation_uthetadeg)))
        return replace(c, law=law, goal=goal, target=replace(c.target, tag_id=req.target_id))

    def _pipeline_for(self, cell: Cell, req: StartRequest) -> tuple[Config, Pipeline]:
        run_config = self._run_config(req)
        try:
            law = law_from_config(run_config)
        except ConfigError as exc:
            raise ConfigError(f"start: {exc.message}") from None
        arm = cell.parts.arm
        pipeline = cell.parts.pipeline_for(law, make_safety(run_config, arm),
                                           pipeline_settings(run_config, arm.X_EP))
        return run_config, pipeline

    # ------------------------------------------------------------ the main thread
    def main(self, lc: ServiceLifecycle) -> None:
        """Runs until lc.stop_event (SIGTERM/SIGINT). The first connect must succeed (else the error
        ends the service and systemd restarts it); later faults stay latched here."""
        self._lc = lc
        self._connect()
        lc.ready(f"ready: robot {self.config.robot.host}")
        while not lc.stop_event.is_set():
            state, pending = self.sm.state, self._pending
            if state is State.IDLE:
                with lc.pinging():  # a reconnect takes longer than WatchdogSec
                    self._recover()
            elif state is State.SERVOING and pending is not None:
                self._pending = None
                self._servo(*pending, lc)
            else:
                self._watch_idle_robot()
            lc.tick()
            self._wake.wait(IDLE_POLL_S)
            self._wake.clear()

    def _connect(self) -> None:
        self.sm.transition(State.CONNECTING, f"connecting to {self.config.robot.host}")
        try:
            self._cell = Cell(self.config, Wrappers(robot=supervised_robot)).__enter__()
        except VservoError as exc:
            self.sm.fault(f"connect: {exc.stop_reason}", code=exc.stop_reason.code)
            raise
        self.sm.transition(State.READY, "robot connected, camera delivering")

    def _recover(self) -> None:
        """After an operator reset: unlock a protective stop, re-upload the script, re-arm the watchdog."""
        cell = self._cell
        try:
            if cell is not None and cell.parts is not None:
                self.sm.transition(State.CONNECTING, "operator reset: recovering the robot link")
                robot = cell.parts.robot
                if robot.state().protective_stopped:
                    Dashboard(self.config.robot.host).unlock_protective_stop()
                robot.restart_control_script()
                self.sm.transition(State.READY, "control script re-uploaded, RTDE watchdog re-armed")
                return
        except VservoError as exc:
            log.warning("recovery on the open link failed (%s): reconnecting", exc.message)
            if exc.reason == "unlock-refused":
                self.sm.fault(f"reset: {exc.message}", code=exc.stop_reason.code)
                return
        self._close_cell()
        if self.sm.state is State.CONNECTING:
            self.sm.transition(State.IDLE, "reconnecting")
        try:
            self._connect()
        except VservoError as exc:
            log.error("reconnect failed: %s", exc.message)

    def _servo(self, run_config: Config, pipeline: Pipeline, lc: ServiceLifecycle) -> None:
        """One run on the open cell; with `record.folder` set it writes one MCAP file, like `vservo run`."""
        from vservo.daemon.app.recording import open_run_recorder, write_scene

        cell = self._cell
        assert cell is not None and cell.parts is not None
        parts = replace(cell.parts, pipeline=pipeline)
        recorder = None
        try:
            recorder = open_run_recorder(run_config, live_view=self.live_view, X_EP=cell.parts.arm.X_EP)
            if recorder is not None:
                write_scene(recorder, run_config, cell.parts.arm)
            loop = make_loop(parts, run_config, self.sm, lc.stop_event, on_tick=self._on_tick,
                             tap=recorder.write if recorder else None)
            loop.max_duration_s = float("inf")  # a service run ends on convergence, a stop or a fault
            self._loop = loop
            with no_full_collections():
                summary = loop.run()
            self.metrics.end_run(summary.iterations, int(summary.extra.get("frames_dropped", 0)))
            log.info("run ended: %s after %d ticks%s", summary.stop_reason, summary.iterations,
                     f"; recorded to {recorder.path}" if recorder else "")
        except Exception as exc:  # the service goes on; a failure outside the loop latches FAULT too
            why = StopReason.from_error(exc)
            log.error("run ended: %s", why)
            if why.outcome is Outcome.FAULT:  # a refused plan (a hold) moved nothing and latches nothing
                self._latch(why)
        finally:
            self._loop = None
            if recorder is not None:
                recorder.close()

    def _latch(self, reason: StopReason) -> None:
        """FAULT and the arm stopped, unless the loop did both already (the failure was outside it)."""
        if self.sm.state is State.FAULT:
            return
        self.sm.fault(str(reason), code=reason.code)
        cell = self._cell
        if cell is not None and cell.parts is not None:
            try:
                cell.parts.channel.stop(str(reason))
            except Exception as exc:
                log.error("speedStop after '%s' failed: %s", reason.label, exc)

    def _on_tick(self, info: TickInfo) -> None:
        self.metrics.observe_tick(info.t, info.latency_s, info.overrun, info.frames_dropped)
        if info.safety_status not in (None, SafetyStatus.OK):  # a filter stage acted
            self.metrics.count_safety(info.safety_status.value)
        elif info.hold is not None:  # the tick held without the filter: a lost tag, a late frame
            self.metrics.count_safety(info.hold.value)
        if self._lc is not None:
            self._lc.tick(info.t)

    def _watch_idle_robot(self) -> None:
        """Between runs: a safety stop or a lost link is a fault too."""
        cell = self._cell
        if cell is None or cell.parts is None or self.sm.state is State.FAULT:
            return
        try:
            refusal = controller_refusal(cell.parts.robot.state())
        except VservoError as exc:
            refusal = exc.stop_reason
        if refusal:
            self.sm.fault(str(refusal), code=refusal.code)

    # ------------------------------------------------------------ shutdown
    def safe_stop(self, reason: str) -> None:
        """speedStop through the channel, then close the cell (stopScript, disconnect)."""
        cell = self._cell
        if cell is not None and cell.parts is not None:
            try:
                cell.parts.channel.stop(f"service stopping: {reason}")
            except Exception as exc:
                log.error("speedStop on shutdown failed: %s", exc)
        self._close_cell()

    def _close_cell(self) -> None:
        cell, self._cell = self._cell, None
        if cell is not None:
            cell.__exit__(None, None, None)

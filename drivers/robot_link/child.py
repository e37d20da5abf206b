"""The child side of the supervised robot link: the only process that holds the ur-rtde control client
(its constructor holds the GIL for seconds, its reconnect path can loop and segfault: docs/facts/
ur-rtde-facts.md). It answers one request at a time over a multiprocessing pipe and:

- refuses to command a control client that lost its connection (ur-rtde would silently reconnect,
  re-upload its script without the RTDE watchdog and may resend the last command): "robot-link-lost";
- stops the arm and exits the moment its parent dies (PR_SET_PDEATHSIG, a getppid watcher, pipe EOF),
  through the dashboard `stop` (safe while the control client may be mid-call) and then speedStop;
- feeds the controller's RTDE watchdog itself, from a thread of its own (a pause of the
  parent's interpreter, a full garbage collection holding its GIL for 150 ms, must not stop the
  program). Every request from the parent is a heartbeat (its command channel sends one every 10 ms).
  A parent silent for `brake_after_s` (its command timeout) gets the arm braked to rest from here, so a
  latched twist never outlives that; silent for `heartbeat_deadline_s`, the child stops feeding and the
  controller's watchdog ends the program: a parent that hangs cannot keep the arm enabled.
- watches the controller's timestamp from the same thread, every 10 ms: a stream frozen for
  `state_stale_after_s` (the loop's own limit, servo/safety/watchdogs.py, plus half the frame period by
  which the loop's tick-time check is late on average: proxy.supervised_robot) gets the arm braked from
  here, whatever the parent's ticks do, and the link refuses motion
  ("robot-state-stale") until a control-script restart on a stream that advances again.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection

from vservo.drivers.child_lifetime import LogSetup, die_with_parent, parent_exited, raise_priority
from vservo.servo.errors import HardwareError, InputError, VservoError
from vservo.servo.safety.watchdogs import RobotStateFreshness

log = logging.getLogger("vservo.robot_link.child")
PARENT_POLL_S = 0.02
# this process's CPU priority: its feed of the RTDE watchdog must not wait behind a busy host's other work
# (it takes a few % of a core); nice, not SCHED_FIFO, so its threads share one priority and none of them
# holds the GIL while a real-time one waits for it
LINK_NICE = -10
FEED_LATE_EVERY_S = 10.0  # at most one "watchdog feed late" line this often
PARENT_EXIT_WAIT_S = 0.2  # after the stop: how long a SIGTERM waits to be explained by the parent's death


@dataclass(frozen=True)
class LinkParams:
    host: str
    frequency: float = -1.0
    watchdog_hz: float = 10.0
    connect_timeout: float = 5.0
    model: str | None = None  # the configured arm, checked at connect
    brake_after_s: float = 0.1  # parent silent this long: brake (zero twist at stop_decel)
    heartbeat_deadline_s: float = 0.5  # parent silent this long: stop feeding the RTDE watchdog
    stop_decel: float = 2.0
    kick_period_s: float = 0.01
    state_stale_after_s: float = 0.1  # controller timestamp frozen this long: brake, refuse motion


class _Child:
    def __init__(self, conn: Connection, params: LinkParams, parent_pid: int) -> None:
        from vservo.drivers.ur_robot import URRobot

        self.conn, self.params, self.parent_pid = conn, params, parent_pid
        self.robot = URRobot(params.host, frequency=params.frequency, watchdog_hz=params.watchdog_hz,
                             connect_timeout=params.connect_timeout, model=params.model)
        self._gone = threading.Lock()
        self._closing = threading.Event()
        # host time of the parent's last request; None until its first one after connect (the arm is at
        # rest until the parent commands it, and the parent may still be opening its own interfaces)
        self.heartbeat: float | None = None
        self.kick_ok = True  # the last kick reached a running program
        self._late_logged = -FEED_LATE_EVERY_S  # host time of the last "feed late" line
        self.freshness = RobotStateFreshness(params.state_stale_after_s)
        self.stale: str | None = None  # why the stream is judged frozen (latched until a restart)

    def parent_gone(self, why: str) -> None:
        """Stop commanding: dashboard stop (ends the program, so the arm halts whatever the control
        client is doing), then exit. `why` is what noticed. A parent that died is named as such: its
        death closes the pipe and sends SIGTERM, the signal as soon as the thread that started this
        child ends, which can be before the rest of that process is gone (so after the stop the line
        waits up to PARENT_EXIT_WAIT_S for the re-parenting that tells a death from a real SIGTERM)."""
        if not self._gone.acquire(blocking=False):
            return
        from vservo.drivers.robot_link.dashboard import Dashboard

        try:
            Dashboard(self.params.host, timeout=0.5).stop()
            done = "arm stopped through the dashboard"
        except VservoError as exc:
            done = f"dashboard stop failed: {exc.message}"
        deadline = time.monotonic() + PARENT_EXIT_WAIT_S
        while not parent_exited(self.parent_pid) and time.monotonic() < deadline:
            time.sleep(0.005)
        if parent_exited(self.parent_pid):
            why = f"parent process {self.parent_pid} exited"
        log.error("parent gone (%s): %s, exiting", why, done)
        os._exit(0)

    def watch_parent(self) -> None:
        while True:
            time.sleep(PARENT_POLL_S)
            if parent_exited(self.parent_pid):
                self.parent_gone("parent process exited")

    def feed_watchdog(self) -> None:
        """The kicker thread: feeds the RTDE watchdog while the parent's heartbeat is fresh (above), and
        brakes once on a frozen stream."""
        braked_for: float | None = None  # the heartbeat the last brake was for
        while not self._closing.wait(self.params.kick_period_s):
            beat = self.heartbeat
            silent = time.monotonic() - beat if beat is not None else 0.0
            if silent > self.params.heartbeat_deadline_s:
                continue  # the controller's watchdog ends the program: the parent has to recover it
            try:
                with self.robot._lock:  # check and kick as one: never kick a lost link (it would reconnect)
                    if self._closing.is_set():
                        return  # the parent closes the link: its disconnect is no fault
                    self.connected()
                    self.watch_stream()
                    if silent > self.params.brake_after_s and braked_for != beat:
                        log.error("parent silent for %.0f ms: braking", silent * 1e3)
                        braked_for = beat
                        self.robot.command_twist([0.0] * 6, self.params.stop_decel)
                    fed_before = self.robot.feeds.last
                    was_ok, self.kick_ok = self.kick_ok, self.robot.kick_watchdog()
                    self.note_feed(fed_before, was_ok)
            except VservoError as exc:
                log.error("watchdog feed stopped: %s", exc.message)
                self.kick_ok = False
                return
            except Exception as exc:  # a C++ client error: stop feeding, the parent sees the link fail
                log.error("watchdog feed stopped: %s", exc)
                self.kick_ok = False
                return

    def note_feed(self, fed_before: float | None, was_ok: bool) -> None:
        """The link's evidence: a feed late by over half the watchdog period (at most a line per
        FEED_LATE_EVERY_S), and, when the program is found stopped, how this link had fed it."""
        period = 1.0 / self.params.watchdog_hz
        now, last = time.monotonic(), self.robot.feeds.last
        if not self.kick_ok and was_ok:
            log.error("control script not running: %s", self.robot.feeds.describe(period))
        late = fed_before is not None and last is not None and last - fed_before > period / 2
        if late and now - self._late_logged >= FEED_LATE_EVERY_S:
            self._late_logged = now
            log.warning("watchdog feed late: %.0f ms between two feeds (the controller stops the program "
                        "after %.0f ms): this host keeps the robot link waiting",
                        (last - fed_before) * 1e3, period * 1e3)

    def watch_stream(self) -> None:
        """Brake the first time the controller's timestamp is found frozen (speedL(0) does not wait for
        the controller's reply, speedStop would block on the frozen stream), and latch."""
        frozen = self.freshness.check_stamp(self.robot.controller_timestamp(), time.monotonic())
        if frozen is None or self.stale is not None:
            return
        self.stale = frozen.message
        log.error("%s: braking, motion refused until a restart", frozen.message)
        self.robot.command_twist([0.0] * 6, self.params.stop_decel)

    def refuse_if_stale(self) -> None:
        if self.stale is not None:
            raise HardwareError(f"robot at {self.params.host}: {self.stale}", reason="robot-state-stale")

    def restart(self, timeout: float) -> None:
        """restart_control_script, on a stream that advances again (which clears the latch)."""
        with self.robot._lock:
            if self.stale is not None:
                if not self.robot.stream_advances(self.params.state_stale_after_s):
                    self.refuse_if_stale()
                self.freshness = RobotStateFreshness(self.params.state_stale_after_s)
                self.stale = None
            self.robot.restart_control_script(timeout)

    def connected(self) -> None:
        if not self.robot.control_connected():
            raise HardwareError(f"robot at {self.params.host}: control link lost (any reconnect is a fault)",
                                reason="robot-link-lost")

    def dispatch(self, op: str, args: tuple) -> object:
        if op == "state":
            return self.robot.state()
        if op == "tcp_offset":
            return self.robot.tcp_offset()
        self.connected()
        if op == "command_twist":
            self.refuse_if_stale()
            return self.robot.command_twist(*args)
        if op == "stop":
            return self.robot.stop(*args)
        if op == "kick_watchdog":  # a heartbeat: the kicker thread feeds the controller
            return self.kick_ok
        if op == "restart_control_script":
            return self.restart(*args)
        raise InputError(f"robot link: unknown request {op!r}")

    def serve(self) -> None:
        threading.Thread(target=self.watch_parent, name="parent-watch", daemon=True).start()
        try:
            self.robot.connect()
        except VservoError as exc:
            self.conn.send(("error", type(exc).__name__, exc.reason, exc.message))
            return
        self.conn.send(("ok", None))
        threading.Thread(target=self.feed_watchdog, name="watchdog-feed", daemon=True).start()
        while True:
            try:
                op, args = self.conn.recv()
            except (EOFError, OSError):
                self.parent_gone("pipe closed")
                return
            self.heartbeat = time.monotonic()
            if op == "close":
                self._closing.set()
                self.robot.close()
                self.conn.send(("ok", None))
                return
            try:
                self.conn.send(("ok", self.dispatch(op, args)))
            except VservoError as exc:
                self.conn.send(("error", type(exc).__name__, exc.reason, exc.message))
            except Exception as exc:  # a C++ client error: one line to the parent
                self.conn.send(("error", "HardwareError", "robot-call-failed", f"{op}: {exc}"))


def child_main(conn: Connection, params: LinkParams, parent_pid: int, logging_setup: LogSetup) -> None:
    """Entry point of the child process (multiprocessing spawn)."""
    logging_setup.apply()
    if not raise_priority(LINK_NICE):
        log.info("robot link at normal priority: no permission for nice %d (systemd: LimitNICE=%d)",
                 LINK_NICE, LINK_NICE)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the parent, which stops us in order
    child = _Child(conn, params, parent_pid)
    signal.signal(signal.SIGTERM, lambda *_: child.parent_gone("SIGTERM"))
    die_with_parent()
    if parent_exited(parent_pid):  # the parent died before we got here
        child.parent_gone("parent process exited")
    child.serve()

"""The parent side of the supervised robot link: `SupervisedRobot` implements drivers.interfaces.Robot
by asking the child process (drivers/robot_link/child.py), with a timeout on every call.

A call that does not come back in time (the client blocked on a frozen stream), a child that died (the
1.6.5 reconnect segfault) or a control link the child found disconnected is a fault: the parent stops the
arm through the independent path (dashboard `stop`), kills the child and raises HardwareError
("robot-link-stuck" / "robot-link-lost"). `confirm_standstill` reads a receive interface of the parent's
own, so that "the arm is at rest" never depends on the process that commanded it."""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
import time

import numpy as np
from numpy.typing import ArrayLike

from vservo.drivers.child_lifetime import LogSetup
from vservo.drivers.interfaces import RobotState
from vservo.drivers.robot_link.child import LinkParams, child_main
from vservo.drivers.robot_link.dashboard import Dashboard
from vservo.servo import errors
from vservo.servo.errors import HardwareError, VservoError
from vservo.servo.robot_state import joints_at_rest
from vservo.servo.safety.watchdogs import robot_state_max_stale_s

log = logging.getLogger(__name__)
# this process's own receive interface only confirms standstill when the child is gone (confirm_standstill):
# two fields at 50 Hz, not the controller's full 500 Hz stream that the loop would pay for on every tick
STANDSTILL_RX_HZ = 50.0
STANDSTILL_RX_FIELDS = ["timestamp", "actual_qd"]
SPAWN_TIMEOUT_S = 20.0  # a spawned interpreter imports numpy and ur-rtde before it connects


class SupervisedRobot:
    def __init__(self, host: str, frequency: float = -1.0, watchdog_hz: float = 10.0,
                 connect_timeout: float = 5.0, call_timeout_s: float = 0.5,
                 stop_timeout_s: float = 1.0, model: str | None = None, brake_after_s: float = 0.1,
                 stop_decel: float = 2.0, heartbeat_deadline_s: float = 0.5,
                 state_stale_after_s: float = 0.1) -> None:
        self.params = LinkParams(host, float(frequency), float(watchdog_hz), float(connect_timeout), model,
                                 brake_after_s=float(brake_after_s), stop_decel=float(stop_decel),
                                 heartbeat_deadline_s=float(heartbeat_deadline_s),
                                 state_stale_after_s=float(state_stale_after_s))
        self.host = host
        self.call_timeout_s = call_timeout_s
        # speedStop blocks until standstill; the command channel brakes first and sends it at rest
        self.stop_timeout_s = stop_timeout_s
        self.dashboard = Dashboard(host)
        self._lock = threading.Lock()
        self._proc: multiprocessing.process.BaseProcess | None = None
        self._conn = None
        self._rx = None
        self.faulted: str | None = None

    @property
    def child_pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    # ------------------------------------------------------------ life cycle
    def connect(self) -> None:
        ctx = multiprocessing.get_context("spawn")
        parent_conn, child_conn = ctx.Pipe(duplex=True)
        args = (child_conn, self.params, os.getpid(), LogSetup.of_this_process())
        self._proc = ctx.Process(target=child_main, args=args, name="vservo-robot-link", daemon=True)
        self._proc.start()
        child_conn.close()
        self._conn = parent_conn
        self.faulted = None
        self._reply("connect", SPAWN_TIMEOUT_S + self.params.connect_timeout)
        self._open_receive()
        log.info("supervised robot link up (child pid %d)", self._proc.pid)

    def _open_receive(self) -> None:
        import rtde_receive

        from vservo.drivers.ur_robot import client_output_to_log

        try:
            with client_output_to_log():
                self._rx = rtde_receive.RTDEReceiveInterface(self.host, STANDSTILL_RX_HZ,
                                                             STANDSTILL_RX_FIELDS)
        except RuntimeError as exc:
            self.close()
            raise HardwareError(f"robot at {self.host}: standstill receive interface: {exc}",
                                reason="robot-connect-failed") from None

    def close(self) -> None:
        """Asks the child to stop and disconnect; kills it if it does not; never raises."""
        proc, conn, rx = self._proc, self._conn, self._rx
        self._proc = self._conn = self._rx = None
        if conn is not None and proc is not None and proc.is_alive():
            try:
                conn.send(("close", ()))
                if conn.poll(self.stop_timeout_s):
                    conn.recv()
            except (OSError, EOFError):
                pass
        if proc is not None:
            proc.join(timeout=2.0)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=2.0)
        if rx is not None:
            try:
                rx.disconnect()
            except Exception as exc:
                log.debug("receive disconnect: %s", exc)

    # ------------------------------------------------------------ calls
    def _call(self, op: str, *args: object, timeout: float | None = None) -> object:
        timeout = timeout if timeout is not None else self.call_timeout_s
        # another call in flight answers or fails within its own timeout; waiting longer means it hangs
        wait = timeout + self.stop_timeout_s
        if not self._lock.acquire(timeout=wait):
            raise HardwareError(f"robot at {self.host}: link busy for over {wait:.1f} s",
                                reason="robot-link-stuck")
        try:
            if self.faulted:
                raise HardwareError(f"robot link down ({self.faulted}); reconnect first", reason=self.faulted)
            if self._conn is None:
                raise HardwareError(f"robot at {self.host}: not connected", reason="not-connected")
            try:
                self._conn.send((op, args))
            except (OSError, ValueError):
                self._lost(op, "the link process is gone")
            return self._reply(op, timeout)
        finally:
            self._lock.release()

    def _reply(self, op: str, timeout: float) -> object:
        conn = self._conn
        try:
            ready = conn.poll(timeout)
            if not ready:
                self._fail(op, "robot-link-stuck", f"{op} did not return within {timeout * 1e3:.0f} ms")
            reply = conn.recv()
        except (EOFError, OSError):
            self._lost(op, "the link process died")
        if reply[0] == "ok":
            return reply[1]
        _, kind, reason, message = reply
        if reason in ("robot-link-lost", "robot-call-failed"):
            self._fail(op, "robot-link-lost", message)
        raise getattr(errors, kind, HardwareError)(message, reason=reason)

    def _lost(self, op: str, why: str) -> None:
        self._fail(op, "robot-link-lost", why)

    def _fail(self, op: str, reason: str, message: str) -> None:
        """Independent stop, kill the child, latch: no further command goes through this link."""
        self.faulted = reason
        log.error("robot link %s (%s): %s; dashboard stop", reason, op, message)
        try:
            self.dashboard.stop()
        except VservoError as exc:
            log.error("dashboard stop failed too: %s", exc.message)
        if self._proc is not None and self._proc.is_alive():
            self._proc.kill()
        raise HardwareError(f"robot at {self.host}: {message}", reason=reason)

    # ------------------------------------------------------------ Robot protocol
    def state(self) -> RobotState:
        return self._call("state")  # type: ignore[return-value]

    def tcp_offset(self) -> np.ndarray:
        return np.asarray(self._call("tcp_offset"), dtype=float)

    def command_twist(self, V_B: ArrayLike, accel: float) -> bool:
        return bool(self._call("command_twist", np.asarray(V_B, dtype=float), float(accel)))

    def stop(self, decel: float) -> bool:
        return bool(self._call("stop", float(decel), timeout=self.stop_timeout_s))

    def kick_watchdog(self) -> bool:
        """A heartbeat to the child, which feeds the controller's watchdog itself (child.py); False when
        its last kick did not reach a running program."""
        return bool(self._call("kick_watchdog"))

    def restart_control_script(self, timeout: float = 2.0) -> None:
        self._call("restart_control_script", timeout, timeout=timeout + 3.0)

    def independent_stop(self) -> str:
        """Dashboard `stop`: ends the control program whatever the RTDE link does."""
        return self.dashboard.stop()

    def confirm_standstill(self, timeout: float = 1.0) -> bool:
        """True once this process's own receive interface shows every joint at rest, on a stream whose
        controller timestamp still advances (a frozen stream proves nothing)."""
        rx = self._rx
        if rx is None:
            return False
        deadline = time.monotonic() + timeout
        stamp = rx.getTimestamp()
        while time.monotonic() < deadline:
            time.sleep(0.01)
            now_stamp = rx.getTimestamp()
            if now_stamp > stamp and joints_at_rest(rx.getActualQd()):
                return True
            stamp = max(stamp, now_stamp)
        return False


def supervised_robot(config) -> SupervisedRobot:
    """The cell's robot behind the supervised link (the default of daemon.app.cell.Wrappers.robot): the
    child brakes the arm when this process is silent for its command timeout, or when the controller's
    timestamp stands still for the loop's limit plus half a frame period. The loop judges at its ticks, so
    it fires at its limit plus up to one period (half a period on average), then takes the dashboard stop
    (about 20 ms); the child, checking every 10 ms, bounds the reaction to limit + P/2 + 10 ms + one
    speedL, within the fault suite's bound (sim_backends/harness/faults/suite.py), and stays out of the
    way of a short stall of a loaded host that the loop would mostly let go on."""
    rc = config.robot
    period = 1.0 / config.camera.rate_hz
    return SupervisedRobot(rc.host, frequency=rc.frequency_hz, watchdog_hz=rc.watchdog_hz,
                           connect_timeout=rc.connect_timeout_s, model=rc.model,
                           brake_after_s=config.loop.command_timeout_s, stop_decel=rc.stop_decel_m_s2,
                           state_stale_after_s=robot_state_max_stale_s(config.camera.rate_hz) + period / 2)

"""Universal Robots arm through the real ur-rtde 1.6.5 clients (rtde_receive for state, rtde_control
for speedL / speedStop / the RTDE watchdog), implementing `drivers.interfaces.Robot`.

Semantics we rely on (docs/facts/ur-rtde-facts.md): speedL repeats its twist until told otherwise, so the
controller-side watchdog is armed at connect and must be fed (`kick_watchdog`, or any command) faster
than `watchdog_hz`; UR removes the watchdog whenever the program stops, so `restart_control_script`
re-arms it. The client constructors can block for seconds holding the GIL and hang on a half-open
peer, so `connect` first probes every port with a timeout.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import struct
import sys
import tempfile
import threading
import time
from collections.abc import Iterator

import numpy as np
from numpy.typing import ArrayLike

from vservo.drivers.feed_record import FeedRecord
from vservo.drivers.interfaces import Array, RobotState
from vservo.servo.errors import HardwareError, InputError
from vservo.servo.se3 import ur_pose_to_matrix

log = logging.getLogger("vservo.ur_robot")

RTDE_PORT, SCRIPT_PORT, DASHBOARD_PORT = 30004, 30003, 29999
RUNTIME_PLAYING, ROBOT_RUNNING = 2, 7
# The control script samples input_int_register_0 once per period (2 ms e-Series, 8 ms CB3): a command
# written less than a period after a real-time command overwrites it unseen. A kick that soon after a
# speedL would cancel the twist, and the speedL itself already fed the watchdog, so it is skipped.
KICK_GUARD_S = 0.016
SPEEDL_ACCEL_RANGE = (0.0, 150.0)  # UR_TOOL_ACCELERATION_MIN/MAX: speedL throws outside (m/s²)


# ------------------------------------------------ keep the C++ clients' prints out of our output
_quiet_lock = threading.Lock()
_quiet_depth = 0
_quiet_saved: tuple[int, int] | None = None
CLIENT_LOG = os.path.join(tempfile.gettempdir(), f"vservo-ur-rtde-{os.getpid()}.log")


@contextlib.contextmanager
def client_output_to_log() -> Iterator[None]:
    """Redirect file descriptors 1 and 2 to CLIENT_LOG while ur-rtde calls run (they print with
    std::cout / std::cerr). Nested and concurrent uses share one redirection."""
    global _quiet_depth, _quiet_saved
    with _quiet_lock:
        if _quiet_depth == 0:
            sys.stdout.flush()
            sys.stderr.flush()
            try:
                fd = os.open(CLIENT_LOG, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
                saved = (os.dup(1), os.dup(2))
                os.dup2(fd, 1)
                os.dup2(fd, 2)
                os.close(fd)
                _quiet_saved = saved
            except OSError:
                _quiet_saved = None
        _quiet_depth += 1
    try:
        yield
    finally:
        with _quiet_lock:
            _quiet_depth -= 1
            if _quiet_depth == 0 and _quiet_saved is not None:
                for target, fd in zip((1, 2), _quiet_saved, strict=True):
                    os.dup2(fd, target)
                    os.close(fd)
                _quiet_saved = None


def probe_rtde(host: str, timeout: float) -> None:
    """Connect to the RTDE port and ask the protocol version, all within `timeout`; HardwareError if not."""
    deadline = time.monotonic() + timeout
    for port in (RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT):
        try:
            with socket.create_connection((host, port), timeout=max(0.05, deadline - time.monotonic())) as s:
                if port != RTDE_PORT:
                    continue
                s.sendall(struct.pack(">HBH", 5, ord("V"), 2))
                reply = b""
                while len(reply) < 4:
                    chunk = s.recv(4 - len(reply))
                    if not chunk:
                        raise OSError("connection closed during the RTDE handshake")
                    reply += chunk
                if reply[2:3] != b"V" or reply[3] != 1:
                    raise OSError("RTDE protocol version 2 not accepted")
        except TimeoutError:
            raise HardwareError(
                f"robot at {host} unreachable: no answer on port {port} within {timeout:.1f} s",
                reason="robot-unreachable",
            ) from None
        except OSError as exc:
            why = exc.strerror or str(exc)
            raise HardwareError(
                f"robot at {host} unreachable: port {port}: {why}", reason="robot-unreachable"
            ) from None


def _quietly_true(call) -> bool:
    try:
        return bool(call())
    except Exception:
        return False


class URRobot:
    """A UR arm. `frequency=-1` lets ur-rtde pick 500 Hz (e-Series) or 125 Hz (CB3)."""

    def __init__(
        self, host: str, frequency: float = -1.0, watchdog_hz: float = 10.0, connect_timeout: float = 5.0,
        model: str | None = None,
    ) -> None:
        if watchdog_hz <= 0:
            raise InputError(f"robot watchdog_hz must be > 0, got {watchdog_hz}")
        self.host, self.frequency, self.watchdog_hz = host, float(frequency), float(watchdog_hz)
        self.connect_timeout = float(connect_timeout)
        self._rx = None
        self._ctrl = None
        # one caller at a time: the client writes commands to its socket without a lock of its own
        self._lock = threading.RLock()
        self._last_command = -np.inf  # host-monotonic time of the last real-time command
        self.model = model  # the configured arm (ur_type): a controller that is another one is refused
        self.identity = None  # drivers.ur_identity.ControllerIdentity, read at connect
        self.X_EP = np.eye(4)  # the controller's TCP offset, read at connect
        self.feeds = FeedRecord()  # when a command or kick last updated the watchdog's register

    # ------------------------------------------------------------ connection
    def connect(self) -> None:
        import rtde_control  # the compiled clients load only when a real robot is used
        import rtde_receive

        probe_rtde(self.host, self.connect_timeout)
        if self.model is not None:  # before any script upload or motion
            from vservo.drivers.ur_identity import require_model

            self.identity = require_model(self.host, self.model, min(2.0, self.connect_timeout))
        try:
            with client_output_to_log():
                self._rx = rtde_receive.RTDEReceiveInterface(self.host, self.frequency)
                if not self._rx.isConnected():
                    raise HardwareError(f"robot at {self.host}: RTDE receive interface did not connect")
                self._require_advancing_stream()
                self._require_ready_arm()
                self._ctrl = rtde_control.RTDEControlInterface(self.host, self.frequency)
                if not self._ctrl.isProgramRunning():
                    raise HardwareError(f"robot at {self.host}: control script is not running")
                self.X_EP = ur_pose_to_matrix(self._ctrl.getTCPOffset())
                self._arm_watchdog()
        except HardwareError:
            self.close()
            raise
        except (RuntimeError, ValueError, OSError) as exc:
            self.close()
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise HardwareError(f"robot at {self.host}: {msg}", reason="robot-connect-failed") from None
        log.info("connected to robot at %s, watchdog %.3g Hz", self.host, self.watchdog_hz)

    def tcp_offset(self) -> Array:
        """X_EP: the TCP's pose in the flange, as the controller reported it at connect."""
        return self.X_EP.copy()

    def _require_advancing_stream(self) -> None:
        """The control constructor waits forever for a first package: check that time advances first."""
        if not self.stream_advances(min(1.0, self.connect_timeout)):
            raise HardwareError(
                f"robot at {self.host}: RTDE stream not advancing (timestamp {self._rx.getTimestamp():.3f})",
                reason="robot-stale",
            )

    def stream_advances(self, within_s: float) -> bool:
        """True once the controller's timestamp moves, False when it stands still for `within_s`."""
        rx = self._receive()
        t0 = rx.getTimestamp()
        deadline = time.monotonic() + within_s
        while rx.getTimestamp() == t0:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.002)
        return True

    def _require_ready_arm(self) -> None:
        """The control constructor would wait 5 s for a script that cannot start: say why at once."""
        rx = self._rx
        if rx.isEmergencyStopped():
            raise HardwareError(f"robot at {self.host} is emergency-stopped", reason="robot-estop")
        if rx.isProtectiveStopped():
            raise HardwareError(
                f"robot at {self.host} is protective-stopped: unlock it (pendant or dashboard) first",
                reason="robot-protective-stop",
            )
        if rx.getRobotMode() != ROBOT_RUNNING:
            raise HardwareError(
                f"robot at {self.host} is not running (robot mode {rx.getRobotMode()}): power on and "
                "release the brakes first",
                reason="robot-not-running",
            )

    def _command(self, name: str, *args: float | list[float]) -> bool:
        """Call a control-interface command under the lock. What the client prints then (e.g. "RTDE
        control script is not running!") goes to stderr with our logs: the CLI points fd 1 at stderr
        (daemon/cli.py), and fds are not redirected per call, so no other thread's log line is lost."""
        ctrl = self._control()
        with self._lock:
            started = time.monotonic()
            try:
                ok = bool(getattr(ctrl, name)(*args))
            except RuntimeError as exc:
                raise HardwareError(f"robot at {self.host}: {name} failed: {exc}") from None
            if ok:  # the command's write at the start; a blocking one clears the register at its end
                self.feeds.fed(started)
                self.feeds.fed()
            return ok

    def _arm_watchdog(self) -> None:
        if not self._command("setWatchdog", self.watchdog_hz):
            raise HardwareError(f"robot at {self.host}: setWatchdog({self.watchdog_hz:g}) refused")

    def control_connected(self) -> bool:
        """True while the RTDE control interface is connected (False before connect and after close)."""
        ctrl = self._ctrl
        return ctrl is not None and _quietly_true(ctrl.isConnected)

    def _control(self):
        if self._ctrl is None:
            raise HardwareError(f"robot at {self.host}: not connected")
        return self._ctrl

    def _receive(self):
        if self._rx is None:
            raise HardwareError(f"robot at {self.host}: not connected")
        if not self._rx.isConnected():
            raise HardwareError(f"robot at {self.host}: RTDE receive link lost", reason="robot-link-lost")
        return self._rx

    # ------------------------------------------------------------ Robot protocol
    def state(self) -> RobotState:
        """The latest package, read field by field; re-read (up to 3 times) when a newer package
        arrived in between, so that pose, speed and timestamp belong together."""
        rx = self._receive()
        for _ in range(3):
            s = self._read_state(rx)
            if rx.getTimestamp() == s.timestamp:
                break
        return s

    def controller_timestamp(self) -> float:
        """The controller's time (s) in the newest package of the receive stream: stands still when the
        stream froze (a stale stream still answers every getter with the last values)."""
        return float(self._receive().getTimestamp())

    @staticmethod
    def _read_state(rx) -> RobotState:
        timestamp = float(rx.getTimestamp())
        runtime = int(rx.getRuntimeState())
        return RobotState(
            q=np.array(rx.getActualQ()),
            qd=np.array(rx.getActualQd()),
            X_BE=ur_pose_to_matrix(rx.getActualTCPPose()),
            V_B=np.array(rx.getActualTCPSpeed()),
            timestamp=timestamp,
            t_received=time.monotonic(),
            safety_mode=int(rx.getSafetyMode()),
            robot_mode=int(rx.getRobotMode()),
            runtime_state=runtime,
            protective_stopped=bool(rx.isProtectiveStopped()),
            emergency_stopped=bool(rx.isEmergencyStopped()),
            program_running=runtime == RUNTIME_PLAYING,
        )

    def command_twist(self, V_B: Array | ArrayLike, accel: float) -> bool:
        """speedL(V_B, accel): False when the controller refused (script not running, safety stop)."""
        V = np.asarray(V_B, dtype=float)
        if V.shape != (6,) or not np.all(np.isfinite(V)):
            raise InputError(f"twist must be 6 finite numbers (v, ω), got {V_B!r}")
        lo, hi = SPEEDL_ACCEL_RANGE
        if not lo <= accel <= hi:
            raise InputError(f"speedL acceleration {accel} outside [{lo}, {hi}] m/s²")
        if self._refusing():
            return False
        ok = self._command("speedL", V.tolist(), float(accel), 0.0)
        self._last_command = time.monotonic()
        return ok

    def _refusing(self) -> bool:
        """The receive stream already shows a safety stop or no program: the controller would refuse.
        (The control interface reads a stream of its own that can lag this one.)"""
        rx = self._receive()
        return bool(
            rx.isProtectiveStopped() or rx.isEmergencyStopped() or rx.getRuntimeState() != RUNTIME_PLAYING
        )

    def stop(self, decel: float) -> bool:
        """speedStop(decel); blocks until the arm reports standstill. False when refused.

        Nothing feeds the watchdog while it blocks: a braking time |v|/decel over 1/watchdog_hz lets
        the watchdog end the program mid-stop (the arm still stops, at the program-stop rate)."""
        return self._command("speedStop", float(decel))

    def kick_watchdog(self) -> bool:
        """Feed the controller watchdog; False when the script is not running. Skipped (True) within
        KICK_GUARD_S of a twist command, which fed the watchdog and must not be overwritten."""
        if time.monotonic() - self._last_command < KICK_GUARD_S:
            return bool(self._control().isProgramRunning())
        return self._command("kickWatchdog")

    def independent_stop(self) -> str:
        """Dashboard `stop`: ends the control program whatever the RTDE link does."""
        from vservo.drivers.robot_link.dashboard import Dashboard

        return Dashboard(self.host).stop()

    # ------------------------------------------------------------ recovery
    def restart_control_script(self, timeout: float = 2.0) -> None:
        """Re-upload the control script (after a program or protective stop), wait until it runs and
        re-arm the watchdog; HardwareError when it does not come up within `timeout`."""
        ctrl = self._control()
        with self._lock:
            if not ctrl.isProgramRunning():
                # a refused command makes the client clear input_int_register_0; otherwise the new script
                # would execute the last real-time command (a speedL twist) still standing in the register
                self._command("speedStop", 10.0)
            if not self._command("reuploadScript"):
                raise HardwareError(f"robot at {self.host}: control script upload failed")
            deadline = time.monotonic() + timeout
            while not (ctrl.isProgramRunning() and self._receive().getRuntimeState() == RUNTIME_PLAYING):
                if time.monotonic() > deadline:
                    raise HardwareError(
                        f"robot at {self.host}: control script not running {timeout:g} s after "
                        "upload (protective or emergency stop still active?)"
                    )
                time.sleep(0.01)
            self._arm_watchdog()

    def close(self) -> None:
        """speedStop, stopScript, disconnect; never raises."""
        with self._lock:
            ctrl, rx, self._ctrl, self._rx = self._ctrl, self._rx, None, None
        with self._lock, client_output_to_log():
            if ctrl is not None:
                # a command on a dead link makes the client reconnect by itself (and 1.6.5 may loop there)
                live = _quietly_true(ctrl.isConnected) and _quietly_true(ctrl.isProgramRunning)
                steps = (lambda: ctrl.speedStop(10.0), ctrl.stopScript) if live else ()
                for step in (*steps, ctrl.disconnect):
                    try:
                        step()
                    except Exception as exc:  # close must never raise
                        log.debug("robot close: %s", exc)
            if rx is not None:
                try:
                    rx.disconnect()
                except Exception as exc:
                    log.debug("robot close: %s", exc)

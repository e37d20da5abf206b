"""Client side of the emulator: `EmulatorLink` talks to the sim channel, `EmulatorProcess` runs an
emulator as a child process (the ur-rtde constructors hold the GIL, so it cannot share our process)."""

from __future__ import annotations

import json
import logging
import os
import socket
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from vservo.drivers.child_command import module_command
from vservo.servo.errors import HardwareError
from vservo.sim_backends.ur_emulator.emulator import EmulatorOptions
from vservo.sim_backends.ur_emulator.joint_mirror import JointMirror
from vservo.sim_backends.ur_emulator.sim_channel import SIM_PORT

READY_TIMEOUT = 10.0
log = logging.getLogger("vservo.sim.emulator_link")


def wait_until(predicate: Callable[[], bool], timeout: float = 2.0, poll: float = 0.001) -> bool:
    """Poll `predicate` until it holds (True) or `timeout` seconds pass (False)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(poll)
    return True


class EmulatorLink:
    """Newline-delimited JSON requests to an emulator's sim channel: one connection per request, or with
    `keep_open` one connection for every request (a camera asking for the joint angles 120 times a
    second; reopened on the next request after a failure). Thread-safe."""

    def __init__(self, host: str, port: int = SIM_PORT, timeout: float = 1.0,
                 keep_open: bool = False) -> None:
        self.host, self.port, self.timeout, self.keep_open = host, port, timeout, keep_open
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._buf = b""

    def request(self, **request: object) -> dict:
        with self._lock:
            try:
                line = self._exchange((json.dumps(request) + "\n").encode())
            except OSError as exc:
                self._drop()
                raise HardwareError(
                    f"emulator sim channel {self.host}:{self.port} unreachable: {exc}") from None
            finally:
                if not self.keep_open:
                    self._drop()
        try:
            reply = json.loads(line)
        except ValueError:
            raise HardwareError(f"emulator sim channel {self.host}:{self.port} sent no valid reply") from None
        if not reply.get("ok"):
            raise HardwareError(f"emulator refused {request.get('cmd')}: {reply.get('error')}")
        return reply

    def _exchange(self, data: bytes) -> bytes:
        """Sends one request line and returns the reply line (ConnectionResetError when the channel
        closed first)."""
        if self._sock is None:
            self._sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
            self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._buf = b""
        self._sock.sendall(data)
        while b"\n" not in self._buf:
            chunk = self._sock.recv(65536)
            if not chunk:
                raise ConnectionResetError("the emulator closed the sim channel")
            self._buf += chunk
        line, _, self._buf = self._buf.partition(b"\n")
        return line

    def _drop(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def close(self) -> None:
        with self._lock:
            self._drop()

    def state(self) -> dict:
        return self.request(cmd="state")

    def set_q(self, q: ArrayLike) -> None:
        self.request(cmd="set_q", q=[float(v) for v in np.asarray(q, dtype=float)])

    def inject(self, name: str, **kw: object) -> dict:
        return self.request(cmd="fault", name=name, **kw)

    def configure(self, **kw: object) -> dict:
        """Emulator settings at run time, e.g. unlock_delay=0.2."""
        return self.request(cmd="config", **kw)

    def script_text(self) -> str | None:
        return self.request(cmd="script")["text"]


MIRROR_MAX_AGE_S = 0.5  # joint angles older than this: the emulator is gone, not just late


class EmulatorJoints:
    """The emulated arm's joint angles for the simulated camera, `joints()`: read from the emulator's
    shared-memory mirror (joint_mirror.py) when it runs on this host, else one kept-open sim-channel
    request a frame. A mirror gone stale is looked up again (an emulator restarted on the same host has a
    new one); an emulator that is gone is the sim channel's one-line error."""

    def __init__(self, host: str, port: int = SIM_PORT) -> None:
        self.link = EmulatorLink(host, port, keep_open=True)
        self._mirror = self._attach()

    def _attach(self) -> JointMirror | None:
        try:
            return JointMirror.attach(self.link.request(cmd="mirror")["path"])
        except HardwareError as exc:
            log.info("no joint mirror (%s): the camera asks the sim channel every frame", exc.message)
            return None

    def __call__(self) -> np.ndarray:
        if self._mirror is not None:
            try:
                return self._mirror.q(MIRROR_MAX_AGE_S)
            except HardwareError:
                self._mirror = self._attach()
                if self._mirror is not None:
                    return self._mirror.q(MIRROR_MAX_AGE_S)
        return np.asarray(self.link.state()["q"], dtype=float)


class EmulatorProcess:
    """`with EmulatorProcess("127.0.0.2") as emu:` starts the emulator, waits for READY, stops it on exit.

    Logs go to `log_path` (a temporary file unless given)."""

    def __init__(self, host: str, log_path: str | os.PathLike[str] | None = None, log_level: str = "INFO",
                 **options: Any) -> None:
        """`options`: the emulator's own (ur_emulator/emulator.py EmulatorOptions, but for the host)."""
        self.options = EmulatorOptions(host, **options)
        self.host, self.profile, self.sim_port = host, self.options.profile, self.options.sim_port
        self.args = module_command("vservo.sim_backends.ur_emulator", *self.options.argv(), "--log-level",
                                   log_level, "--parent-pid", str(os.getpid()))
        self._temp_log = log_path is None
        if log_path is None:
            fd, log_path = tempfile.mkstemp(prefix=f"ur-emulator-{host}-", suffix=".log")
            os.close(fd)
        self.log_path = Path(log_path)
        self.proc: subprocess.Popen[str] | None = None
        self.link = EmulatorLink(host, self.sim_port)

    def start(self) -> EmulatorProcess:
        env = dict(os.environ)
        with open(self.log_path, "ab") as log:
            self.proc = subprocess.Popen(
                self.args,
                stdout=subprocess.PIPE,
                stderr=log,
                stdin=subprocess.DEVNULL,
                text=True,
                env=env,
            )
        ready = threading.Event()
        threading.Thread(target=self._watch_stdout, args=(ready,), daemon=True).start()
        deadline = time.monotonic() + READY_TIMEOUT
        while not ready.wait(0.05):
            exited = self.proc.poll() is not None
            if exited or time.monotonic() > deadline:
                if exited:
                    self.proc.wait()  # its last line is in the log now
                tail = self._log_tail()
                self.stop()
                why = "exited" if exited else f"not ready within {READY_TIMEOUT:.0f} s"
                raise HardwareError(f"UR emulator on {self.host} {why}" + (f": {tail}" if tail else ""))
        return self

    def _watch_stdout(self, ready: threading.Event) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.strip() == f"READY {self.host}":
                ready.set()

    def _log_tail(self) -> str:
        try:
            lines = self.log_path.read_text().strip().splitlines()
        except OSError:
            return ""
        return lines[-1] if lines else ""

    def stop(self) -> None:
        """Terminate (SIGTERM, then SIGKILL after 3 s). A temporary log is removed after a clean exit."""
        p = self.proc
        if p is None:
            return
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=3.0)
        if self._temp_log and p.returncode == 0:
            self.log_path.unlink(missing_ok=True)

    def __enter__(self) -> EmulatorProcess:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

"""The free-running simulated camera in a process of its own, like a real camera: a
device that exposes on its own clock whatever the host is doing.

In one process, the loop and the renderer share the GIL and two cores: beside a busy loop thread a 3 ms
render waits for the interpreter lock at every Python step (bench/bench_gil_pause.py), and every tick
waits for renders. `RenderProcessCamera` runs a `SimCamera` in a spawned child, which captures a frame
at every slot of its own clock (camera_clock.run_on_clock) and reads the arm's joint angles itself, from
the emulator's shared-memory mirror (ur_emulator/link.py EmulatorJoints); frames come back through
shared memory (sim_backends/frame_ring.py): the loop's `read` waits on a semaphore, copies the newest
frame and never blocks the renderer. `t_capture` is the child's time.monotonic() when it sampled the
joint angles (CLOCK_MONOTONIC is one clock for every process on the host).

Like a camera, it runs on its own clock (frame k due at t0 + k/rate_hz; frames the loop was too busy for
are gaps in seq), but it renders only while someone reads: after IDLE_AFTER_S without a read (an idle
service between runs) it skips its slots until the next read, which waits at most a period for a fresh
frame and never gets one from before the pause.

The child renders with llvmpipe on its calling thread (LP_NUM_THREADS=0, unless the user set it): on
two cores shared with the loop and the emulator, rasteriser threads that hand each frame around cost
more than they parallelise. It stops when told, when its control pipe closes, or when the parent dies.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import multiprocessing
import os
import signal
import threading
import time
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from vservo.drivers.child_lifetime import die_with_parent
from vservo.drivers.interfaces import Frame
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import HardwareError, InputError, MissingExtraError, VservoError
from vservo.sim_backends import SIM_CAMERA
from vservo.sim_backends.camera_clock import CameraClock, run_on_clock
from vservo.sim_backends.frame_ring import KIND_ERROR, Event, FrameRing

if TYPE_CHECKING:
    from vservo.sim_backends.sim_camera import SimCamera

log = logging.getLogger("vservo.sim.render_process")

# nobody read for this long: the child stops rendering until the next read, and a frame this old is
# never handed out (it was made before such a pause)
IDLE_AFTER_S = 0.5
SPAWN_TIMEOUT_S = 60.0  # a spawned interpreter imports numpy, OpenCV and MuJoCo, then makes a renderer
CONTROL_TIMEOUT_S = 5.0
EXIT_WAIT_S = 5.0  # longest wait for an ending child to be reaped (its exit code names how it ended)
PF_EXITING = 0x4  # include/linux/sched.h: the task is exiting
RING_SLOTS = 4


class RenderProcessCamera:
    """A `drivers.interfaces.Camera`: `SimCamera(**camera_kwargs)` rendering in a child process that
    reads the joint angles from the emulator at `host` (the child's clock makes the timing: a `timing`
    in camera_kwargs is ignored). Opened (renderer made, first render done) by the
    constructor; its clock starts with the first read, as SimCamera's own does."""

    def __init__(self, host: str, camera_kwargs: dict[str, Any], warm_q: ArrayLike,
                 spawn_timeout_s: float = SPAWN_TIMEOUT_S) -> None:
        if not {"width", "height", "rate_hz"} <= set(camera_kwargs):
            raise InputError("sim camera: the render process needs width, height and rate_hz "
                             f"(got {sorted(camera_kwargs)})")
        if importlib.util.find_spec("mujoco") is None:  # the child could not render: say so before it starts
            raise MissingExtraError(SIM_CAMERA, "mujoco")
        views = 2 if camera_kwargs.get("stereo_baseline_m") is not None else 1
        shape = (int(camera_kwargs["height"]), int(camera_kwargs["width"]), 3)  # SimCamera's RGB frames
        try:
            self._ring = FrameRing.create(RING_SLOTS, views, shape)
        except OSError as exc:
            raise HardwareError(f"sim camera: no shared memory for its frames: {exc.strerror}",
                                reason="camera-unavailable") from None
        self._lock = threading.Lock()  # one control request at a time
        self._taken = 0  # the number of the last event handed out
        self._started = False
        self._closed = False
        ctx = multiprocessing.get_context("spawn")
        self._wake = ctx.BoundedSemaphore(1)  # released by the child on every event, at most 1 pending
        self._wake.acquire()
        self._control, child_control = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(
            target=render_main, name="vservo-render", daemon=True,
            args=(child_control, self._wake, host, camera_kwargs, [float(v) for v in np.ravel(warm_q)],
                  self._ring.path, views, shape, os.getpid()))
        try:
            self._proc.start()
            child_control.close()
            opened: tuple[PinholeCamera, np.ndarray | None] = self._request("open", timeout=spawn_timeout_s)
            self.camera, self.X_RL = opened
        except BaseException:
            self.close()
            raise
        finally:
            self._ring.unlink()  # mapped by both processes now (or by nobody): the name is not needed
        log.info("sim camera renders in process %d", self._proc.pid)

    @property
    def child_pid(self) -> int | None:
        return self._proc.pid

    @property
    def published(self) -> int:
        """Frames and errors the child has published so far (it renders only while someone reads)."""
        return self._ring.published()

    def hide_markers(self, ids: list[int]) -> None:
        """SimCamera.hide_markers in the child (the fault suite's partial occlusion)."""
        self._request("hide_markers", [int(i) for i in ids])

    def read(self, timeout: float = 1.0) -> Frame:
        """The newest frame not handed out yet, waiting up to `timeout` s for it."""
        if self._closed:
            raise HardwareError("sim camera: used after close")
        now = time.monotonic()
        self._ring.note_read(now)
        if not self._started:
            self._request("start")
            self._started = True
        deadline = now + timeout
        while True:
            event = self._ring.newest()
            if event is not None and event.number > self._taken:
                self._taken = event.number
                frame = self._frame(event, now)
                if frame is not None:
                    return frame
                continue  # overwritten while we were late, or from before a pause: a newer one comes
            if not self._wake.acquire(timeout=max(0.0, deadline - time.monotonic())):
                if self._child_ending():
                    raise HardwareError(f"sim camera: the render process {self._exit_note()}",
                                        reason="camera-lost")
                raise HardwareError(f"sim camera: no frame within {timeout:.3g} s", reason="camera-timeout")

    def _child_ending(self) -> bool:
        """The child is gone, or the kernel is tearing it down (PF_EXITING in /proc/PID/stat): a killed
        renderer's large address space can take the kernel a second to free on a loaded host, and the
        process counts as alive until then."""
        if not self._proc.is_alive():
            return True
        try:
            with open(f"/proc/{self._proc.pid}/stat") as f:
                flags = int(f.read().rsplit(")", 1)[1].split()[6])  # field 9
        except (OSError, ValueError, IndexError):
            return False
        return bool(flags & PF_EXITING)

    def _exit_note(self) -> str:
        """How the child ended, for a one-line error: "exited (code 1)", "was killed (signal 9)"."""
        self._proc.join(timeout=EXIT_WAIT_S)  # its pipe closes, and it is ending, before it is reaped
        code = self._proc.exitcode
        if code is None:
            return "stopped answering"
        return f"was killed (signal {-code})" if code < 0 else f"exited (code {code})"

    def _frame(self, event: Event, now: float) -> Frame | None:
        if event.kind == KIND_ERROR:
            reason, _, message = event.error.partition("\t")
            raise HardwareError(message, reason=reason or None)
        if now - event.t_capture > IDLE_AFTER_S:
            return None
        images = self._ring.images(event)
        if images is None:
            return None
        frame = Frame(image=images[0], t_capture=event.t_capture, seq=event.seq, camera=self.camera)
        if len(images) > 1:
            frame.right = Frame(image=images[1], t_capture=event.t_capture, seq=event.seq, camera=self.camera)
            frame.X_RL = None if self.X_RL is None else self.X_RL.copy()
        return frame

    def _request(self, op: str, *args: object, timeout: float = CONTROL_TIMEOUT_S) -> Any:
        with self._lock:
            if self._closed:
                raise HardwareError("sim camera: used after close")
            try:
                if op != "open":
                    self._control.send((op, args))
                if not self._control.poll(timeout):
                    raise HardwareError(f"sim camera: the render process did not answer {op} within "
                                        f"{timeout:.0f} s", reason="camera-unavailable")
                reply = self._control.recv()
            except (EOFError, OSError):
                raise HardwareError(f"sim camera: the render process {self._exit_note()} during {op}",
                                    reason="camera-lost") from None
        if reply[0] == "error":
            raise HardwareError(reply[2], reason=reply[1])
        return reply[1]

    def close(self) -> None:
        """Stops the child (killed if it does not stop) and frees the frames. Harmless twice."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        with contextlib.suppress(EOFError, OSError):
            self._control.send(("close", ()))
        if self._proc.pid is not None:
            self._proc.join(timeout=5.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(timeout=2.0)
        self._control.close()
        self._ring.unlink()
        self._ring.close()
        self._wake = None  # its named semaphore is unlinked with the last reference


def render_main(control: Connection, wake: Any, host: str, camera_kwargs: dict[str, Any],
                warm_q: list[float], ring_path: str, views: int, shape: tuple[int, ...],
                parent_pid: int) -> None:
    """The child: open the camera and answer "open", then serve control requests on a thread while the
    main thread publishes every frame (or the error instead of it) until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the parent, which closes us
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    die_with_parent()
    os.environ.setdefault("LP_NUM_THREADS", "0")  # read by Mesa when the renderer's GL context is made
    try:
        camera, ring = _open_child(host, camera_kwargs, warm_q, ring_path, views, shape)
    except VservoError as exc:
        control.send(("error", exc.reason, exc.message))
        return
    except Exception as exc:  # a bug or a broken install: one line to the parent
        message = f"sim camera: render process: {type(exc).__name__}: {exc}"
        control.send(("error", "camera-unavailable", message))
        return
    control.send(("ok", (camera.camera, camera.X_RL)))
    started = threading.Event()
    threading.Thread(target=_serve_control, args=(control, camera, started, stop), daemon=True,
                     name="render-control").start()
    try:
        while not (started.wait(0.1) or stop.is_set()):
            if os.getppid() != parent_pid:
                stop.set()
        publisher = _Publisher(ring, wake)
        run_on_clock(CameraClock(1.0 / float(camera_kwargs["rate_hz"])), stop, camera.capture,
                     publisher.frame, publisher.error,
                     wanted=lambda: time.monotonic() - ring.last_read() < IDLE_AFTER_S)
    finally:
        camera.close()


def _open_child(host: str, camera_kwargs: dict[str, Any], warm_q: list[float], ring_path: str, views: int,
                shape: tuple[int, ...]) -> tuple[SimCamera, FrameRing]:
    from vservo.sim_backends.sim_camera import SimCamera  # MuJoCo and its GL backend: errors reach "open"
    from vservo.sim_backends.ur_emulator.link import EmulatorJoints

    # frames come from this process's clock (run_on_clock), the camera only captures them
    camera = SimCamera(joint_state=EmulatorJoints(host), **{**camera_kwargs, "timing": "on-demand"})
    for _ in range(3):  # the renderer made, and llvmpipe's first-frame shader compiles done, before "open"
        camera.render_pair(warm_q)
    return camera, FrameRing.attach(ring_path, RING_SLOTS, views, shape)


class _Publisher:
    """Frames (or why there is none) into the ring, the reader woken after each."""

    def __init__(self, ring: FrameRing, wake: Any) -> None:
        self.ring, self.wake = ring, wake

    def frame(self, frame: Frame) -> None:
        self.ring.put_frame(frame.seq, frame.t_capture,
                            [frame.image] if frame.right is None else [frame.image, frame.right.image])
        self._wake()

    def error(self, exc: VservoError) -> None:
        self.ring.put_error(exc.reason, exc.message)
        self._wake()

    def _wake(self) -> None:
        with contextlib.suppress(ValueError):  # already released: the reader has not waited since
            self.wake.release()


def _serve_control(control: Connection, camera: SimCamera, started: threading.Event,
                   stop: threading.Event) -> None:
    """Answers the parent's requests until "close" or the pipe's end (the parent is gone)."""
    try:
        while not stop.is_set():
            op, args = control.recv()
            try:
                if op == "start":
                    started.set()
                elif op == "hide_markers":
                    camera.hide_markers(*args)
                elif op == "close":
                    stop.set()
                else:
                    raise HardwareError(f"sim camera: render process: unknown request {op!r}")
            except VservoError as exc:
                control.send(("error", exc.reason, exc.message))
            else:
                control.send(("ok", None))
    except (EOFError, OSError):
        stop.set()

"""The simulated eye-in-hand camera: MuJoCo renders what the camera on the UR5e flange sees.

`SimCamera` implements `drivers.interfaces.Camera` (it imports that seam's `Frame`, nothing else from
drivers). Each `read` waits for the next frame time at `rate_hz`, asks `joint_state()` for the arm's
joint angles (the daemon passes the emulator's sim channel), renders, adds optional Gaussian sensor noise
and returns an RGB uint8 frame, top row first, with the intrinsics MuJoCo's `fovy` camera really has
(sim-vision-notes.md: fx = fy = (H/2)/tan(fovy/2), cx = W/2 − 0.5, cy = H/2 − 0.5). With
`stereo_baseline_m` it is a rectified stereo pair (the OAK's two mono cameras, 001 Sec. 2.2): the camera
is the left one, a second image is rendered from `stereo_baseline_m` along its x axis (Frame.right).

Two timings (`timing`): "on-demand" renders when `read` is called, at most at `rate_hz` (the loop is never
handed an old frame, and a slow loop slows the camera down instead of dropping frames); "free-running"
renders on the camera's own clock, frame k at t0 + k/rate_hz whatever the reader does, like the OAK or a
UVC camera: `read` returns the newest frame not yet handed out, and frames the reader was too busy to
take are dropped (gaps in Frame.seq) — the loop then runs on every fresh frame.

The renderer (0.2–0.8 s to create) is made once, on the first frame, and all MuJoCo work runs in one
worker thread owned by the camera: an EGL context can be current in one thread only (another thread's
eglMakeCurrent fails with EGL_BAD_ACCESS), and the daemon may build and read the camera from different
threads.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Literal, TypeVar

from vservo.sim_backends import EGL_FIX, ur5e_mjcf  # ur5e_mjcf sets MUJOCO_GL before mujoco is imported

# isort: split

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.drivers.frame_slot import NewestFrame
from vservo.drivers.interfaces import Frame
from vservo.servo.camera import PinholeCamera
from vservo.servo.collision.shapes import CellShapes
from vservo.servo.errors import HardwareError, InputError, VservoError
from vservo.servo.kinematics import URModel
from vservo.servo.se3 import inv, make_pose
from vservo.servo.target import Board
from vservo.sim_backends.camera_clock import CameraClock, FramePacer, run_on_clock

Array = NDArray[np.float64]
T = TypeVar("T")


def _make_renderer(model: mujoco.MjModel, width: int, height: int) -> mujoco.Renderer:
    """The offscreen renderer, or a one-line HardwareError saying how to get one."""
    backend = os.environ.get("MUJOCO_GL", "")
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as exc:  # EGL/OSMesa/GL failures come as several exception types
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        hint = (
            f"{EGL_FIX}, or apt-get install libosmesa6 and run with MUJOCO_GL=osmesa"
            if backend != "osmesa"
            else "apt-get install libosmesa6, or run with MUJOCO_GL=egl"
        )
        raise HardwareError(
            f"sim camera: MuJoCo offscreen rendering failed with MUJOCO_GL={backend}: {first}; {hint} "
            "(MUJOCO_GL must be set before mujoco is first imported)",
            reason="render-backend",
        ) from exc


def add_sensor_noise(image: NDArray[np.uint8], std: float, rng: np.random.Generator) -> NDArray[np.uint8]:
    """Image plus zero-mean Gaussian noise of `std` grey levels, rounded and clipped to uint8."""
    if std <= 0:
        return image
    noisy = image + rng.normal(0.0, std, image.shape)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


class SettableJoints:
    """A `joint_state` source holding joint angles someone sets (tests, offline demos): `js.q = …`."""

    def __init__(self, q: ArrayLike = ur5e_mjcf.Q_VIEW) -> None:
        self.q = np.asarray(q, dtype=float).copy()

    def __call__(self) -> Array:
        return self.q.copy()


class SimCamera:
    """Rendered camera. `X_EC`: camera pose on the flange; `X_BT`: tag pose in the base; `board`: several
    markers in the target frame T instead of the one tag; `cell`: the obstacles, tool and camera housing
    the safety filter avoids, drawn (servo/collision/shapes.py). A fixed camera (eye-to-hand): `X_BC` its
    pose in the base, the tag (or board) on the flange at `X_EM`, and `X_BT` the pose of the part's tag
    `part_tag_id` when there is one."""

    def __init__(
        self,
        joint_state: Callable[[], ArrayLike],
        width: int = 640,
        height: int = 480,
        fovy_deg: float = 60.0,
        X_EC: ArrayLike = ur5e_mjcf.DEFAULT_X_EC,
        X_BT: ArrayLike = ur5e_mjcf.DEFAULT_X_BT,
        tag_id: int = 0,
        tag_size_m: float = 0.1,
        rate_hz: float = 30.0,
        noise_std: float = 0.0,
        seed: int = 0,
        tag_family: str = "36h11",
        arm: URModel = ur5e_mjcf.DEFAULT_ARM,
        board: Board | None = None,
        stereo_baseline_m: float | None = None,
        timing: Literal["on-demand", "free-running"] = "on-demand",
        X_BC: ArrayLike | None = None,
        X_EM: ArrayLike | None = None,
        part_tag_id: int | None = None,
        cell: CellShapes | None = None,
    ) -> None:
        if timing not in ("on-demand", "free-running"):
            raise InputError(f"sim camera: timing must be on-demand or free-running, got {timing!r}")
        if stereo_baseline_m is not None and not 0 < stereo_baseline_m <= 1.0:
            raise InputError(f"sim camera: stereo_baseline_m must be in (0, 1] m, got {stereo_baseline_m}")
        # the right camera of a rectified pair: b along the left one's x (p_R = X_RL p_L)
        self.X_RL = None if stereo_baseline_m is None else make_pose(None, [-float(stereo_baseline_m), 0, 0])
        if not (width > 0 and height > 0 and 0 < fovy_deg < 180 and rate_hz > 0 and noise_std >= 0):
            raise InputError(
                f"sim camera: need width, height, rate_hz > 0, 0 < fovy_deg < 180 and noise_std >= 0 "
                f"(got {width}x{height}, fovy {fovy_deg}°, {rate_hz} Hz, noise {noise_std})"
            )
        self._joint_state = joint_state
        self.arm = arm  # the rendered arm; the camera rides on its flange
        self.X_EC = np.asarray(X_EC, dtype=float).copy()
        self.X_BT = np.asarray(X_BT, dtype=float).copy()
        self.tag_id = int(tag_id)
        self.tag_size_m = float(tag_size_m)
        if (X_BC is None) != (X_EM is None):
            raise InputError("sim camera: a fixed camera needs both X_BC and the tool marker's X_EM")
        # a fixed camera at X_BC watching the tag on the flange at X_EM; X_BT is then the part's tag
        self.X_BC = None if X_BC is None else np.asarray(X_BC, dtype=float).copy()
        self.X_EM = None if X_EM is None else np.asarray(X_EM, dtype=float).copy()
        self.timing = timing
        self._pacer = FramePacer(1.0 / float(rate_hz))
        self.clock = CameraClock(1.0 / float(rate_hz))  # the free-running sensor's
        self._latest = NewestFrame("sim camera")
        self._producer: threading.Thread | None = None
        self._producer_lock = threading.Lock()
        self._stop_producing = threading.Event()
        self.noise_std = float(noise_std)
        self.camera = PinholeCamera.from_fovy(int(width), int(height), np.deg2rad(fovy_deg))
        self._model = ur5e_mjcf.load_model(
            ur5e_mjcf.Scene(self.X_EC, self.X_BT, self.tag_id, self.tag_size_m, tag_family, fovy_deg,
                            int(width), int(height), arm, board=board, X_BC=self.X_BC, X_EM=self.X_EM,
                            part_tag_id=part_tag_id, cell=cell)
        )
        self._data = mujoco.MjData(self._model)
        self._marker_ids = [tag_id for tag_id, *_ in ur5e_mjcf.marker_layout(ur5e_mjcf.Scene(
            tag_id=self.tag_id, tag_size_m=self.tag_size_m, family=tag_family, board=board))]
        self._option = mujoco.MjvOption()
        self._option.geomgroup[ur5e_mjcf.HIDDEN_GROUP] = 0
        self._renderer: mujoco.Renderer | None = None
        self._gl_thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sim-camera-gl")
        self._closed = False
        self._rng = np.random.default_rng(seed)
        self._seq = 0

    def set_tag_pose(self, X_BT: ArrayLike) -> None:
        """Moves the tag (a moving target, or one model for many test poses)."""
        X_BT = np.asarray(X_BT, dtype=float).copy()
        self._in_gl_thread(ur5e_mjcf.place_body, self._model, ur5e_mjcf.TAG_BODY, X_BT)
        self.X_BT = X_BT

    def hide_markers(self, ids: list[int]) -> None:
        """Covers the markers with these ids (they vanish from the view: a hand over them); every other
        marker is shown."""
        groups = [ur5e_mjcf.HIDDEN_GROUP if tag_id in set(ids) else 0 for tag_id in self._marker_ids]
        self._in_gl_thread(ur5e_mjcf.set_marker_groups, self._model, groups)

    def set_tag_pose_from_camera(self, X_CT: ArrayLike, q: ArrayLike) -> None:
        """Moves the tag to X_CT as seen by the camera when the arm is at q (scenario start poses)."""
        self.set_tag_pose(self.arm.flange(q) @ self.X_EC @ np.asarray(X_CT, dtype=float))

    def true_X_CT(self, q: ArrayLike) -> Array:
        """Ground-truth tag pose in the camera frame at joint angles q (a fixed camera: the tool's)."""
        if self.X_BC is not None and self.X_EM is not None:
            return inv(self.X_BC) @ self.arm.flange(q) @ self.X_EM
        return inv(self.arm.flange(q) @ self.X_EC) @ self.X_BT

    def render(self, q: ArrayLike) -> NDArray[np.uint8]:
        """The noiseless RGB image (H, W, 3) at joint angles q, top row first (the left one of a pair)."""
        return self.render_pair(q)[0]

    def render_pair(self, q: ArrayLike) -> tuple[NDArray[np.uint8], NDArray[np.uint8] | None]:
        """The noiseless left and right images at q (right None for a mono camera)."""
        q = np.asarray(q, dtype=float).ravel()
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise HardwareError(f"sim camera: joint state must be 6 finite angles, got {q!r}")
        return self._in_gl_thread(self._render_in_gl_thread, q)

    def _in_gl_thread(self, fn: Callable[..., T], *args: object) -> T:
        """Runs fn in the camera's one MuJoCo/GL thread and returns its result (or raises its error)."""
        if self._closed:
            raise HardwareError("sim camera: used after close")
        return self._gl_thread.submit(fn, *args).result()

    def _render_in_gl_thread(self, q: Array) -> tuple[NDArray[np.uint8], NDArray[np.uint8] | None]:
        if self._renderer is None:
            self._renderer = _make_renderer(self._model, self.camera.width, self.camera.height)
        ur5e_mjcf.set_joints(self._model, self._data, q)
        if self.X_EM is not None:
            ur5e_mjcf.carry_on_flange(self._model, self._data, self.X_EM)
        self._renderer.update_scene(self._data, camera=ur5e_mjcf.CAMERA_NAME, scene_option=self._option)
        left = self._renderer.render()
        if self.X_RL is None:
            return left, None
        eye = self._data.cam(ur5e_mjcf.CAMERA_NAME)  # MuJoCo's camera x axis is C's x axis
        eye.xpos[:] = eye.xpos - eye.xmat.reshape(3, 3) @ self.X_RL[:3, 3]  # set_joints restores it
        self._renderer.update_scene(self._data, camera=ur5e_mjcf.CAMERA_NAME, scene_option=self._option)
        return left, self._renderer.render()

    def read(self, timeout: float = 1.0) -> Frame:
        if self.timing == "free-running":
            with self._producer_lock:  # the clock starts with the first read, once
                if self._closed:
                    raise HardwareError("sim camera: used after close")
                if self._producer is None:
                    self._producer = threading.Thread(target=self._free_run, name="sim-camera-clock",
                                                      daemon=True)
                    self._producer.start()
            return self._latest.take(timeout)
        self._pacer.wait(timeout)
        seq, self._seq = self._seq, self._seq + 1
        return self.capture(seq)

    def _free_run(self) -> None:
        """The free-running camera's producer thread: every clock slot's frame into the slot."""
        run_on_clock(self.clock, self._stop_producing, self.capture, self._latest.put, self._latest.fail)

    def capture(self, seq: int) -> Frame:
        """Frame number `seq` of the arm as it is now: joint state, render, sensor noise."""
        try:
            q = self._joint_state()
        except VservoError:
            raise
        except Exception as exc:
            raise HardwareError(f"sim camera: joint state unavailable: {exc}") from exc
        t_capture = time.monotonic()  # the image shows the arm at q, sampled now
        image, right = self.render_pair(q)
        image = add_sensor_noise(image, self.noise_std, self._rng)
        frame = Frame(image=image, t_capture=t_capture, seq=seq, camera=self.camera)
        if right is not None:
            right = add_sensor_noise(right, self.noise_std, self._rng)
            frame.right = Frame(image=right, t_capture=t_capture, seq=seq, camera=self.camera)
            frame.X_RL = self.X_RL.copy()
        return frame

    def close(self) -> None:
        """Frees the renderer; the camera cannot be read afterwards. Closing twice is harmless."""
        if self._closed:
            return
        self._stop_producing.set()
        with self._producer_lock:
            producer = self._producer
        if producer is not None:
            producer.join(timeout=5.0)
        self._in_gl_thread(self._close_in_gl_thread)
        self._closed = True
        self._gl_thread.shutdown()

    def _close_in_gl_thread(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

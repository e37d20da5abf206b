"""One MCAP file per daemon run, with Foxglove schemas (channels.py lists the topics).

Crash safety: the writer closes a chunk and flushes it to the file at least every `flush_interval_s`
(and after every dict message: config, calibration, transitions), so after a `kill -9` the file is
readable up to its last chunk (reader.read_recording(path, salvage=True)). A clean close() adds the
summary and footer.

A write that fails (a full disk, an I/O error) raises RecordingError once, with what failed; the
recorder then drops every later message and close() does not raise, so the run that was being
recorded can stop and report (stop reason `recording-failed`) and the file stays readable up to its
last flushed chunk.

With `live_view` the same channels are served to the Foxglove app as they are written (live_view.py:
a viewer that connects late still gets the topics written once).
"""

from __future__ import annotations

import errno
import logging
import os
import resource
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
from foxglove import channels as fch
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from vservo.drivers.interfaces import Detections, Frame, RobotState
from vservo.drivers.recording import channels as ch
from vservo.drivers.recording import codec, collision_scene, foxglove_views, images, robot_scene
from vservo.drivers.recording.environment import METADATA_NAME, numeric_environment
from vservo.drivers.recording.live_view import LiveView, make_channel, mcap_filter
from vservo.servo.collision.model import CollisionModel
from vservo.servo.errors import HardwareError, InputError
from vservo.servo.kinematics.ur import URModel
from vservo.servo.laws.base import Goal, LawOutput

log = logging.getLogger(__name__)


class RecordingError(HardwareError):
    """The recording cannot be written on (a full disk, an I/O error); the message says why and where."""

    def __init__(self, message: str) -> None:
        super().__init__(message, reason="recording-failed")


def _mount_point(path: Path) -> Path:
    path = path.resolve()
    while not os.path.ismount(path) and path != path.parent:
        path = path.parent
    return path


def why_write_failed(path: Path, exc: BaseException) -> str:
    """One line on why writing `path` failed (the MCAP writer's own error says only "I/O error"): a full
    file system by its mount point and free bytes, the process's file size limit, else the error."""
    folder = path.parent
    try:
        st = os.statvfs(folder)
        free = st.f_bavail * st.f_frsize
    except OSError:
        free = None
    if (isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT)) or (
            free is not None and free < 1 << 20):
        shown = "unknown" if free is None else f"{free // 1024} KiB"
        return f"no space left on {_mount_point(folder)} ({shown} free) writing {path}"
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    try:
        size = path.stat().st_size
    except OSError:
        size = 0
    if (isinstance(exc, OSError) and exc.errno == errno.EFBIG) or (
            limit != resource.RLIM_INFINITY and size >= limit - (1 << 16)):
        return f"the file size limit ({limit // 1024} KiB: ulimit -f, LimitFSIZE=) is reached by {path}"
    return f"cannot write {path}: {exc}"


def default_run_path(folder: str | Path, now: datetime | None = None) -> Path:
    """`<folder>/run-YYYYmmdd-HHMMSS.mcap` (UTC), the name a run gets when only the folder is set."""
    now = now or datetime.now(UTC)
    return Path(folder) / f"run-{now:%Y%m%d-%H%M%S}.mcap"


class Recorder:
    """`write(channel, t, message)` with `t` host-monotonic seconds; the message type picks the schema."""

    def __init__(self, path: str | Path, image_encoding: str = "jpeg", live_view: bool = False, *,
                 jpeg_quality: int = 90, flush_interval_s: float = 0.5, live_port: int = 0,
                 compression: str | None = "lz4") -> None:
        if image_encoding not in ch.IMAGE_ENCODINGS:
            raise InputError(f"recorder: image_encoding must be one of {ch.IMAGE_ENCODINGS}, "
                             f"not {image_encoding!r}")
        self.path = Path(path)
        if self.path.is_dir():
            raise InputError(f"{self.path}: is a directory; give a file path (e.g. {self.path / 'run.mcap'}) "
                             "or set record.folder to it")
        if self.path.exists() or self.path.is_symlink():
            raise InputError(f"{self.path}: a file already exists there (a recording is never overwritten); "
                             "choose another path")
        self.image_encoding = image_encoding
        self.jpeg_quality = jpeg_quality
        self.flush_interval_s = flush_interval_s
        self._lock = threading.Lock()
        self._ctx = foxglove.Context()
        self._channels: dict[str, Any] = {}
        self._cameras: dict[str, object] = {}
        self._arm: URModel | None = None  # the arm the scene's link frames follow (write_scene)
        self._target_frame = robot_scene.target_frame(None)
        self._closed = False
        self.failure: str | None = None  # why writing stopped (RecordingError's message), if it did
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            codecs = {"lz4": MCAPCompression.Lz4, "zstd": MCAPCompression.Zstd, None: None}
            options = MCAPWriteOptions(compression=codecs[compression], profile="vservo")
            self._writer = foxglove.open_mcap(self.path, context=self._ctx, writer_options=options,
                                              channel_filter=mcap_filter)
        except (OSError, RuntimeError, ValueError) as exc:
            raise HardwareError(f"{self.path}: cannot create recording: {exc}") from exc
        self._writer.write_metadata("vservo", {
            "recording_version": ch.RECORDING_VERSION, "image_encoding": image_encoding,
            "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        })
        self._writer.write_metadata(METADATA_NAME, numeric_environment())
        self._last_flush = time.monotonic()
        self.live: LiveView | None = None
        if live_view:
            try:
                self.live = LiveView(self._ctx, live_port)
            except HardwareError:
                self._writer.close()
                raise

    @property
    def live_port(self) -> int | None:
        """The websocket port the Foxglove app connects to (ws://127.0.0.1:PORT), when live view is on."""
        return None if self.live is None else self.live.port

    # -- channels -------------------------------------------------------------------------------
    def _log(self, topic: str, kind: Any, message: Any, t_ns: int) -> None:
        """Logs `message` on the channel of `topic` (created on first use: `kind` is a foxglove channel
        class or a vservo JSON schema name), and to the live view's copy of a latched topic."""
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = make_channel(topic, kind, self._ctx)
        channel.log(message, log_time=t_ns)
        if self.live is not None:
            self.live.log(topic, kind, message, t_ns)

    def _json(self, topic: str, schema: str, t_ns: int, message: Any) -> None:
        try:
            data = codec.dumps(message)  # bounded: refuses a message that expands beyond codec.MAX_ITEMS
        except ValueError as exc:
            raise InputError(f"recorder: cannot record {topic}: {exc}") from None
        self._log(topic, schema, data, t_ns)

    # -- writing --------------------------------------------------------------------------------
    def write(self, channel: str, t: float, message: object) -> None:
        """Records one message; RecordingError the first time the file cannot be written."""
        with self._lock:
            if self._closed or self.failure is not None:
                log.debug("recorder closed: dropped a message on %s", channel)
                return
            try:
                self._write(channel, float(t), message)
                now = time.monotonic()
                one_shot = isinstance(message, dict | codec.EncodedPlan)
                if one_shot or now - self._last_flush >= self.flush_interval_s:
                    self._writer.flush()
                    self._last_flush = now
            except (OSError, RuntimeError) as exc:  # foxglove's writer raises RuntimeError(FoxgloveError)
                raise self._failed(exc) from None

    def _failed(self, exc: BaseException) -> RecordingError:
        """Stops writing for good: later writes are dropped, the writer is let go (its close would only
        fail again) and the file keeps what reached the disk."""
        self.failure = why_write_failed(self.path, exc)
        log.error("recording failed: %s; %s is readable up to its last chunk (vservo replay --salvage)",
                  self.failure, self.path.name)
        try:
            self._writer.close()
        except (OSError, RuntimeError) as close_exc:
            log.debug("closing the failed recording: %s", close_exc)
        return RecordingError(self.failure)

    def _write(self, topic: str, t: float, message: object) -> None:
        t_ns = max(0, round(t * 1e9))
        if isinstance(message, Frame):
            self._write_frame(topic, t, t_ns, message)
        elif isinstance(message, Detections):
            self._json(topic, ch.S_DETECTIONS, t_ns, message)
            self._log(topic + ch.ANNOTATIONS, fch.ImageAnnotationsChannel,
                      foxglove_views.detection_annotations(message, t), t_ns)
        elif isinstance(message, Goal):
            self._json(topic, ch.S_GOAL, t_ns, message)
            self._log(topic + ch.ANNOTATIONS, fch.ImageAnnotationsChannel,
                      foxglove_views.goal_annotations(message, t), t_ns)
        elif isinstance(message, RobotState):
            self._json(topic, ch.S_ROBOT_STATE, t_ns, message)
            self._write_arm(t, t_ns, message)
        elif isinstance(message, LawOutput):
            self._json(topic, ch.S_LAW, t_ns, message)
        elif isinstance(message, np.ndarray) or message is None:
            self._json(topic, ch.S_TWIST, t_ns, codec.twist_to_json(message))
        elif isinstance(message, codec.EncodedPlan):
            self._log(topic, ch.S_JSON, message.data, t_ns)
            self._log(topic + ch.ANNOTATIONS, fch.ImageAnnotationsChannel,
                      foxglove_views.plan_annotations(message.points_px, t), t_ns)
        elif isinstance(message, dict):
            self._json(topic, ch.S_JSON, t_ns, message)
            if topic == ch.TARGET_POSE and message.get("X_CT") is not None:
                tf = foxglove_views.frame_transform(np.asarray(message["X_CT"], dtype=float), t,
                                                    robot_scene.CAMERA_OPTICAL, self._target_frame)
                self._log(ch.TF, fch.FrameTransformsChannel, foxglove_views.transforms([tf]), t_ns)
        else:
            raise InputError(f"recorder: cannot record a {type(message).__name__} on {topic}")

    def _write_frame(self, topic: str, t: float, t_ns: int, frame: Frame) -> None:
        img = images.image_message(frame.image, t, self.image_encoding, ch.FRAME_CAMERA, self.jpeg_quality)
        kind = fch.CompressedImageChannel if self.image_encoding == "jpeg" else fch.RawImageChannel
        self._log(topic, kind, img, t_ns)
        if frame.depth_m is not None:
            self._log(topic + ch.DEPTH, fch.RawImageChannel,
                      images.depth_message(frame.depth_m, t, ch.FRAME_CAMERA), t_ns)
        if frame.right is not None:
            right = images.image_message(frame.right.image, t, self.image_encoding, ch.FRAME_CAMERA,
                                         self.jpeg_quality)
            self._log(topic + ch.RIGHT, kind, right, t_ns)
        if self._cameras.get(topic) != frame.camera:
            self._cameras[topic] = frame.camera
            self._log(topic + ch.CAMERA_INFO, fch.CameraCalibrationChannel,
                      foxglove_views.camera_calibration(frame.camera, t, ch.FRAME_CAMERA), t_ns)
        # the meta message closes the frame: the reader assembles image + depth when it arrives
        self._json(topic + ch.META, ch.S_FRAME_META, t_ns, codec.frame_meta(frame, self.image_encoding))

    def write_scene(self, arm: URModel, X_EC: np.ndarray, tag_id: int | None, X_TD: np.ndarray | None,
                    t: float = 0.0, X_BC: np.ndarray | None = None,
                    collision: CollisionModel | None = None) -> None:
        """The frames that do not move (robot_scene.py): the flange, the TCP offset `arm.X_EP`, the camera
        X_EC, the goal X_TD in the target frame (`tag_<id>`, or `board` for tag_id None), and the arm's
        URDF; with `collision`, its obstacles and the arm's shapes (collision_scene.py). From then on every
        robot state is drawn as the arm's link frames at its joint angles. A fixed camera (`X_BC`): the
        camera in the base, and the goal the desired marker pose X_TD⁻¹ in the camera frame (none when
        X_TD is None: a goal that moves with the part)."""
        with self._lock:
            if self._closed or self.failure is not None:
                return
            t_ns = max(0, round(t * 1e9))
            self._arm = arm.with_tcp(np.eye(4))
            self._target_frame = robot_scene.target_frame(tag_id)
            fixed = robot_scene.fixed_transforms(arm, arm.X_EP, X_EC, X_BC)
            if X_TD is not None:
                fixed.append((self._target_frame, robot_scene.GOAL, np.asarray(X_TD, dtype=float))
                             if X_BC is None else
                             (robot_scene.CAMERA_OPTICAL, robot_scene.GOAL, np.linalg.inv(X_TD)))
            try:
                self._log(ch.TF_STATIC, fch.FrameTransformsChannel, foxglove_views.transforms(
                    [foxglove_views.frame_transform(X, t, a, b) for a, b, X in fixed]), t_ns)
                self._json(ch.ROBOT_DESCRIPTION, ch.S_STRING, t_ns, {"data": robot_scene.urdf(arm)})
                if collision is not None:
                    scene = collision_scene.scene_update(collision, t)
                    self._log(ch.COLLISION, fch.SceneUpdateChannel, scene, t_ns)
                self._writer.flush()
            except (OSError, RuntimeError) as exc:
                raise self._failed(exc) from None

    def _write_arm(self, t: float, t_ns: int, state: RobotState) -> None:
        """The arm's link frames at the state's joint angles and its joint state; before write_scene,
        only the TCP pose the controller reported."""
        if self._arm is None:
            items = [foxglove_views.frame_transform(state.X_BE, t, robot_scene.BASE, robot_scene.TCP)]
        else:
            items = [foxglove_views.frame_transform(X, t, a, b)
                     for a, b, X in robot_scene.link_transforms(self._arm, state.q)]
            self._json(ch.JOINT_STATES, ch.S_JOINT_STATE, t_ns, foxglove_views.joint_state(
                t, robot_scene.JOINTS, state.q, state.qd))
        self._log(ch.TF, fch.FrameTransformsChannel, foxglove_views.transforms(items), t_ns)

    def close(self) -> None:
        """Writes the summary and footer. Idempotent; never raises: a footer that cannot be written is
        logged and kept in `failure` (the file is then readable with --salvage)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self.live is not None:
                self.live.close()
            if self.failure is None:
                try:
                    self._writer.close()
                except (OSError, RuntimeError) as exc:
                    self.failure = why_write_failed(self.path, exc)
                    log.error("recording not finished: %s; %s is readable up to its last chunk "
                              "(vservo replay --salvage)", self.failure, self.path.name)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

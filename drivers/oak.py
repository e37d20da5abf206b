"""Luxonis OAK cameras through depthai v3: a colour or mono stream at the configured size and rate,
stereo depth aligned to that camera (per-corner depth), intrinsics from each frame's own
transformation (device calibration, already accounting for crop and resize), host-synchronised
timestamps, and an optional AprilTag node (on the device, or on the host for replayed frames). With
`stereo` it delivers the rectified left/right mono pair of its StereoDepth node as one Frame (the left
view, `Frame.right` the right one, `Frame.X_RL` the calibrated baseline): the stereo rig of Cervera et al.
(001_fe7eab1d737ac024.txt Sec. 2.2); the pipeline detects the tag in both views and matches the corners.

With no device the driver fails at once with one line: it asks `getAllAvailableDevices()` (0.5 s)
instead of letting `dai.Device()` search for 11.5 s (docs/facts/sim-vision-notes.md).

The host-side half (calibration conversion, ImgFrame to Frame, AprilTag results to Detections, the
host AprilTag node) runs without a device and is what the tests cover; the device half cannot be
tested here.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from vservo.drivers.apriltag_cv import to_gray
from vservo.drivers.interfaces import Detection, Detections, Frame
from vservo.drivers.tag_conventions import DEPTHAI_APRILTAG, to_opencv_corners
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import ConfigError, HardwareError, needs_extra
from vservo.servo.se3 import make_pose

os.environ.setdefault("DEPTHAI_LEVEL", "off")  # no USB warning at import (sim-vision-notes.md)

FAMILIES = {"36h11": "TAG_36H11", "36h10": "TAG_36H10", "25h9": "TAG_25H9", "16h5": "TAG_16H5"}
# the OV9282 global-shutter mono cameras on CAM_B/CAM_C: their modes and top rates on RVC2 devices
# (docs.luxonis.com/hardware/sensors/OV9282): 1280x800 at 120 fps is the fast loop's camera
MONO_SOCKETS = ("CAM_B", "CAM_C")
MONO_MAX_FPS = {(1280, 800): 129.0, (1280, 720): 143.0, (640, 400): 255.0}


def _dai() -> Any:
    with needs_extra("the OAK camera"):
        import depthai

    return depthai


# -- host-side conversions --------------------------------------------------------------------------

def _camera(K: Any, dist: Any, width: int, height: int, source: str) -> PinholeCamera:
    K = np.asarray(K, dtype=float)
    d = np.zeros(14)
    given = np.asarray(dist, dtype=float).ravel()[:14]
    d[: given.size] = given
    if np.any(np.abs(d[5:]) > 1e-9):
        # PinholeCamera has OpenCV's 5-coefficient model only (k1 k2 p1 p2 k3)
        raise HardwareError(f"{source}: the calibration uses the rational/thin-prism distortion terms "
                            f"k4..τy, which vservo does not model; recalibrate with 5 coefficients",
                            reason="camera-calibration")
    return PinholeCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], int(width), int(height), tuple(d[:5]))


def camera_from_calibration(calib: Any, socket: str, width: int, height: int) -> PinholeCamera:
    """Intrinsics of `socket` (e.g. "CAM_A") at width x height from a dai.CalibrationHandler."""
    dai = _dai()
    sock = getattr(dai.CameraBoardSocket, socket)
    if calib.getDistortionModel(sock) != dai.CameraModel.Perspective:
        raise HardwareError(f"OAK {socket}: distortion model {calib.getDistortionModel(sock).name} is not "
                            f"supported (Perspective only)", reason="camera-calibration")
    return _camera(calib.getCameraIntrinsics(sock, width, height), calib.getDistortionCoefficients(sock),
                   width, height, f"OAK {socket} calibration")


def stereo_rig_from_calibration(calib: Any, width: int, height: int, left: str = "CAM_B",
                                right: str = "CAM_C") -> tuple[PinholeCamera, np.ndarray]:
    """The rectified pair StereoDepth delivers at width x height: both views with the right camera's
    intrinsics (depthai rectifies both onto them), distortion-free, and X_RL (p_R = X_RL p_L) the shift
    (−b, 0, 0) by the calibrated baseline b (getCameraExtrinsics, in cm)."""
    dai = _dai()
    sock_l, sock_r = getattr(dai.CameraBoardSocket, left), getattr(dai.CameraBoardSocket, right)
    try:
        K = np.asarray(calib.getCameraIntrinsics(sock_r, width, height), dtype=float)
        T = np.asarray(calib.getCameraExtrinsics(sock_l, sock_r), dtype=float)
        b = float(np.linalg.norm(T[:3, 3])) / 100.0
    except RuntimeError:  # no intrinsics or extrinsics for these sockets in the EEPROM
        b = 0.0
    if not 0.0 < b < 1.0:
        raise HardwareError(f"OAK {left}/{right}: no usable stereo calibration (baseline {b:.4g} m)",
                            reason="camera-calibration")
    cam = PinholeCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], int(width), int(height))
    return cam, make_pose(None, [-b, 0.0, 0.0])


def stereo_frame_from_imgframes(left: Any, right: Any, camera: PinholeCamera, X_RL: np.ndarray) -> Frame:
    """The rectified pair of one exposure as one Frame (left view, `right` the other); the two must be
    the same exposure (sequence number), else HardwareError: an unsynchronised pair triangulates a
    moving scene wrong."""
    if left.getSequenceNum() != right.getSequenceNum():
        raise HardwareError(f"OAK stereo: left frame {left.getSequenceNum()} and right frame "
                            f"{right.getSequenceNum()} are not one exposure", reason="camera-sync")
    frame = frame_from_imgframe(left, camera=camera)
    frame.right = frame_from_imgframe(right, camera=camera)
    frame.X_RL = np.asarray(X_RL, dtype=float).copy()
    return frame


def load_calibration(path: str) -> Any:
    """A dai.CalibrationHandler from a JSON file written by `eepromToJsonFile` (or `vservo` tools)."""
    dai = _dai()
    if not os.path.isfile(path):
        raise ConfigError(f"{path}: OAK calibration file not found")
    try:
        return dai.CalibrationHandler(path)
    except RuntimeError as exc:
        raise ConfigError(f"{path}: not an OAK calibration JSON ({str(exc).splitlines()[0]})") from None


def camera_from_imgframe(img: Any) -> PinholeCamera:
    """Intrinsics a frame carries itself (getTransformation: crop and resize included)."""
    tr = img.getTransformation()
    w, h = tr.getSize()
    return _camera(tr.getIntrinsicMatrix(), tr.getDistortionCoefficients(), w, h, "OAK frame")


def frame_from_imgframe(img: Any, depth: Any | None = None, camera: PinholeCamera | None = None) -> Frame:
    """A depthai ImgFrame (GRAY8, RGB888i or BGR888i) to our Frame. `t_capture` is the middle of the
    exposure on the host's monotonic clock (depthai's Clock is steady_clock = time.monotonic)."""
    dai = _dai()
    kind = img.getType()
    if kind == dai.ImgFrame.Type.GRAY8:
        image = np.array(img.getFrame(), dtype=np.uint8).reshape(img.getHeight(), img.getWidth())
    else:
        bgr = img.getCvFrame()  # depthai converts any colour type to BGR for OpenCV
        image = np.ascontiguousarray(bgr[:, :, ::-1])
    depth_m = None
    if depth is not None:
        depth_m = np.asarray(depth.getFrame(), dtype=np.float32) * np.float32(0.001)  # uint16 mm
    t = img.getTimestamp(dai.CameraExposureOffset.MIDDLE).total_seconds()
    return Frame(image=image, t_capture=t, seq=int(img.getSequenceNum()),
                 camera=camera or camera_from_imgframe(img), depth_m=depth_m)


def detections_from_apriltags(msg: Any, frame_seq: int, t_capture: float) -> Detections:
    """depthai AprilTags to our Detections: corners put into OpenCV's order and pixel-centre convention
    by drivers/tag_conventions.py (depthai topLeft.. = our 2, 3, 0, 1, and +0.5 px). No pose here: the
    caller adds IPPE poses if it needs them."""
    tags = []
    for a in msg.aprilTags:
        theirs = [(p.x, p.y) for p in (a.topLeft, a.topRight, a.bottomRight, a.bottomLeft)]
        tags.append(Detection(tag_id=int(a.id), corners=to_opencv_corners(theirs, DEPTHAI_APRILTAG)))
    return Detections(frame_seq=frame_seq, t_capture=t_capture, tags=tags)


def _configure_apriltag(node: Any, family: str, quad_decimate: int) -> None:
    dai = _dai()
    if family not in FAMILIES:
        raise ConfigError(f"detector: unknown tag family {family!r} (known: {', '.join(FAMILIES)})")
    cfg = node.initialConfig
    cfg.setFamily(getattr(dai.AprilTagConfig.Family, FAMILIES[family]))
    cfg.quadDecimate = int(quad_decimate)


def _to_imgframe(frame: Frame) -> Any:
    dai = _dai()
    img = dai.ImgFrame()
    img.setCvFrame(np.ascontiguousarray(to_gray(frame.image)), dai.ImgFrame.Type.GRAY8)
    img.setSequenceNum(int(frame.seq))
    return img


class HostAprilTagDetector:
    """`Detector` running depthai's AprilTag node on the host (`setRunOnHost(True)`, a host-only
    pipeline), e.g. on replayed frames."""

    def __init__(self, family: str = "36h11", quad_decimate: int = 1, timeout_s: float = 2.0) -> None:
        dai = _dai()
        self.timeout_s = timeout_s
        self._pipeline = dai.Pipeline(False)  # host only: no device is looked for
        node = self._pipeline.create(dai.node.AprilTag)
        node.setRunOnHost(True)
        _configure_apriltag(node, family, quad_decimate)
        self._in = node.inputImage.createInputQueue()
        self._out = node.out.createOutputQueue()
        self._node = node
        self._pipeline.start()

    def detect(self, frame: Frame) -> Detections:
        self._in.send(_to_imgframe(frame))
        deadline = time.monotonic() + self.timeout_s
        while (msg := self._out.tryGet()) is None:
            if time.monotonic() > deadline:
                raise HardwareError(f"host AprilTag node: no result within {self.timeout_s} s",
                                    reason="detector-timeout")
            time.sleep(0.0005)
        return detections_from_apriltags(msg, frame.seq, frame.t_capture)

    def close(self) -> None:
        if self._pipeline is not None:
            self._pipeline.stop()
            self._pipeline.wait()  # joins the host threads (else abort at exit)
            self._pipeline = None


# -- the device -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class OakSettings:
    width: int
    height: int
    rate_hz: float
    device_id: str = ""  # device id (mxid), name or IP; empty: the first found
    socket: str = "CAM_A"
    mono: bool = False
    depth: bool = True  # stereo depth from CAM_B/CAM_C aligned to `socket`
    stereo: bool = False  # the rectified CAM_B/CAM_C pair instead of `socket` (Frame.right, X_RL)
    apriltag_on_device: bool = False
    tag_family: str = "36h11"
    quad_decimate: int = 2


def find_device(device_id: str = "") -> Any:
    """The DeviceInfo to open, or a one-line HardwareError at once (never the 11.5 s search)."""
    dai = _dai()
    found = dai.Device.getAllAvailableDevices()
    if not found:
        raise HardwareError("OAK camera: no device found on USB or the network; plug one in (and check "
                            "the udev rules), or set camera.driver to sim or uvc",
                            reason="camera-unavailable")
    if not device_id:
        return found[0]
    for info in found:
        if device_id in (info.getDeviceId(), info.name):
            return info
    names = ", ".join(f"{i.getDeviceId()} ({i.name})" for i in found)
    raise HardwareError(f"OAK camera {device_id}: not found; available: {names}", reason="camera-unavailable")


class OakCamera:
    """`Camera` on an OAK device. `detections` holds the on-device AprilTag result of the frame last
    read, when that node is on."""

    def __init__(self, settings: OakSettings) -> None:
        dai = _dai()
        self.settings = settings
        info = find_device(settings.device_id)
        try:
            self._device = dai.Device(info)
            self._pipeline = dai.Pipeline(self._device)
            self._build(dai)
            self._pipeline.start()
        except RuntimeError as exc:
            raise HardwareError(f"OAK camera {info.getDeviceId()}: {str(exc).splitlines()[0]}",
                                reason="camera-unavailable") from exc
        calib = self._device.readCalibration()
        self.X_RL: np.ndarray | None = None
        if settings.stereo:
            self.camera, self.X_RL = stereo_rig_from_calibration(calib, settings.width, settings.height)
        else:
            self.camera = camera_from_calibration(calib, settings.socket, settings.width, settings.height)
        self.detections: Detections | None = None

    def _build_stereo(self, dai: Any) -> None:
        """CAM_B/CAM_C through StereoDepth: its rectified outputs, grouped per exposure by a Sync node."""
        s, p = self.settings, self._pipeline
        left = p.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_B)
        right = p.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_C)
        kind = dai.ImgFrame.Type.GRAY8
        stereo = p.create(dai.node.StereoDepth).build(
            left.requestOutput((s.width, s.height), type=kind, fps=s.rate_hz),
            right.requestOutput((s.width, s.height), type=kind, fps=s.rate_hz),
            presetMode=dai.node.StereoDepth.PresetMode.ROBOTICS)
        sync = p.create(dai.node.Sync)
        stereo.rectifiedLeft.link(sync.inputs["image"])
        stereo.rectifiedRight.link(sync.inputs["right"])
        self._grouped = True
        self._queue = sync.out.createOutputQueue(maxSize=2, blocking=False)

    def _build(self, dai: Any) -> None:
        s, p = self.settings, self._pipeline
        if s.stereo:
            self._build_stereo(dai)
            return
        sock = getattr(dai.CameraBoardSocket, s.socket)
        kind = dai.ImgFrame.Type.GRAY8 if s.mono else dai.ImgFrame.Type.RGB888i
        cam = p.create(dai.node.Camera).build(sock)
        out = cam.requestOutput((s.width, s.height), type=kind, fps=s.rate_hz)
        self._grouped = s.depth or s.apriltag_on_device
        if not self._grouped:
            self._queue = out.createOutputQueue(maxSize=2, blocking=False)
            return
        sync = p.create(dai.node.Sync)  # image, depth and tags of one exposure arrive as one group
        out.link(sync.inputs["image"])
        if s.depth:
            left = p.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_B)
            right = p.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_C)
            stereo = p.create(dai.node.StereoDepth).build(
                left.requestOutput((640, 400), fps=s.rate_hz), right.requestOutput((640, 400), fps=s.rate_hz),
                presetMode=dai.node.StereoDepth.PresetMode.ROBOTICS)
            stereo.setDepthAlign(sock)
            stereo.setOutputSize(s.width, s.height)
            stereo.setLeftRightCheck(True)
            stereo.setSubpixel(True)
            stereo.depth.link(sync.inputs["depth"])
        if s.apriltag_on_device:
            tags = p.create(dai.node.AprilTag)
            _configure_apriltag(tags, s.tag_family, s.quad_decimate)
            # the tag node takes grey frames: a second output of the same camera, same size and rate
            gray = out if s.mono else cam.requestOutput((s.width, s.height), type=dai.ImgFrame.Type.GRAY8,
                                                        fps=s.rate_hz)
            gray.link(tags.inputImage)
            tags.out.link(sync.inputs["tags"])
        self._queue = sync.out.createOutputQueue(maxSize=2, blocking=False)

    def read(self, timeout: float) -> Frame:
        deadline = time.monotonic() + timeout
        while (group := self._queue.tryGet()) is None:
            if not self._pipeline.isRunning():
                raise HardwareError("OAK camera: the device stopped (unplugged?)", reason="camera-lost")
            if time.monotonic() > deadline:
                raise HardwareError(f"OAK camera: no frame within {timeout:.3g} s", reason="camera-timeout")
            time.sleep(0.001)
        if not self._grouped:
            frame = frame_from_imgframe(group)
            self.camera = frame.camera
            return frame
        names = set(group.getMessageNames())
        if "right" in names:
            return stereo_frame_from_imgframes(group["image"], group["right"], self.camera, self.X_RL)
        frame = frame_from_imgframe(group["image"], group["depth"] if "depth" in names else None)
        self.camera = frame.camera
        if "tags" in names:
            self.detections = detections_from_apriltags(group["tags"], frame.seq, frame.t_capture)
        return frame

    def close(self) -> None:
        self._pipeline.stop()
        self._pipeline.wait()
        self._device.close()


def open_oak_camera(cc: Any, tag_family: str = "36h11") -> OakCamera:
    """From the daemon's camera config (driver oak): `device` (id or empty), `width`, `height`,
    `rate_hz`, `stereo` (the rectified mono pair; no depth map then), `oak_socket` (CAM_B/CAM_C: a
    mono camera), `tag_detector` (oak-device: the AprilTag node on the device, of `tag_family`)."""
    device = "" if str(cc.device) in ("", "0") else str(cc.device)
    stereo = bool(getattr(cc, "stereo", False))
    socket = str(getattr(cc, "oak_socket", "CAM_A"))
    return OakCamera(OakSettings(width=int(cc.width), height=int(cc.height), rate_hz=float(cc.rate_hz),
                                 device_id=device, stereo=stereo, depth=not stereo, socket=socket,
                                 mono=socket in MONO_SOCKETS, tag_family=tag_family,
                                 apriltag_on_device=getattr(cc, "tag_detector", "host") == "oak-device"))

"""What a decoded recording message must be before replay may use it: the right shapes, finite numbers, a
camera that is one. A file edited by hand or damaged in a way its CRCs cannot see (missing or mistyped
fields, fx 0, a NaN joint angle) is refused here, with the field named, instead of failing deep in the
pipeline."""

from __future__ import annotations

import math

import numpy as np

from vservo.drivers.interfaces import Detections, Frame, RobotState
from vservo.servo.camera import PinholeCamera
from vservo.servo.laws.base import Goal, LawOutput

MAX_SIDE_PX = 100_000  # an image side no camera has


class MessageError(ValueError):
    """A decoded message that is not what its schema promises; the text names the field."""


def _array(value: object, name: str, shape: tuple[int | None, ...], finite: bool = True) -> None:
    a = np.asarray(value)
    ok = a.ndim == len(shape) and all(n is None or n == m for n, m in zip(shape, a.shape, strict=True))
    if not ok:
        want = "x".join("N" if n is None else str(n) for n in shape)
        raise MessageError(f"{name}: expected {want} numbers, got shape {'x'.join(map(str, a.shape))}")
    if finite and not np.all(np.isfinite(a)):
        raise MessageError(f"{name}: not finite")


def _number(value: float, name: str, positive: bool = False) -> None:
    if not math.isfinite(value) or (positive and value <= 0):
        raise MessageError(f"{name}: must be a {'positive' if positive else 'finite'} number, got {value}")


def check_camera(camera: PinholeCamera, name: str = "camera") -> None:
    _number(camera.fx, f"{name}.fx", positive=True)
    _number(camera.fy, f"{name}.fy", positive=True)
    _number(camera.cx, f"{name}.cx")
    _number(camera.cy, f"{name}.cy")
    if not 1 <= camera.width <= MAX_SIDE_PX or not 1 <= camera.height <= MAX_SIDE_PX:
        raise MessageError(f"{name}: image size {camera.width}x{camera.height} is not one")
    _array(camera.dist, f"{name}.dist", (5,))


def check_replayable_state(state: RobotState) -> None:
    """A robot state the pipeline can be ticked with: finite joint angles, pose and times."""
    for name in ("q", "qd", "V_B", "X_BE"):
        _array(getattr(state, name), name, np.shape(getattr(state, name)))
    _number(state.timestamp, "timestamp")
    _number(state.t_received, "t_received")


def check_message(value: object) -> None:
    """Raises MessageError naming the field when `value` (a reader.Entry value) is malformed."""
    if isinstance(value, Frame):
        check_camera(value.camera)
        _number(value.t_capture, "t_capture")
        if value.image.ndim not in (2, 3) or value.image.size == 0:
            raise MessageError(f"image: shape {value.image.shape} is not an image")
        if value.right is not None:  # a stereo frame: the right view's camera and the pair's X_RL
            check_camera(value.right.camera)
            _array(value.X_RL, "X_RL", (4, 4))
    elif isinstance(value, RobotState):  # shapes only: a recording keeps what the robot sent, NaN too
        for name, n in (("q", 6), ("qd", 6), ("V_B", 6)):
            _array(getattr(value, name), name, (n,), finite=False)
        _array(value.X_BE, "X_BE", (4, 4), finite=False)
    elif isinstance(value, Detections):
        _number(value.t_capture, "t_capture")
        for k, tag in enumerate(value.tags):
            _array(tag.corners, f"tags[{k}].corners", (4, 2))
            for j, X in enumerate(tag.poses_CT):
                _array(X, f"tags[{k}].poses_CT[{j}]", (4, 4), finite=False)  # NaN: a rejected solution
    elif isinstance(value, Goal):
        _array(value.points_px, "points_px", (None, 2))
        n = len(value.points_px)
        if n == 0:
            raise MessageError("points_px: no points")
        if value.depths_m is not None:
            _array(value.depths_m, "depths_m", (n,), finite=False)
        if value.X_DT is not None:
            _array(value.X_DT, "X_DT", (4, 4))
    elif isinstance(value, LawOutput):
        _array(value.V_C, "V_C", (6,), finite=False)
    elif isinstance(value, np.ndarray):  # a twist
        _array(value, "V", (6,), finite=False)  # a recorded NaN twist is replayed and compared as such

"""Camera calibration files in the formats other tools read and write, beside vservo's own
(calib/calibration_file.py, which detects the format and calls these):

- ROS `camera_info` YAML, as camera_calibration_parsers reads and writes it (sensor_msgs/CameraInfo):
  `image_width`, `image_height`, `camera_name`, `camera_matrix` (K), `distortion_model`,
  `distortion_coefficients` (D), `rectification_matrix` (R), `projection_matrix` (P), each matrix a
  mapping `{rows, cols, data}` with `data` row-major. Plain YAML: read by the strict reader
  (drivers/yaml_file.py).
- OpenCV `FileStorage` YAML, as calibrateCamera tools write it: `image_width`, `image_height`,
  `camera_matrix` and `distortion_coefficients` as `!!opencv-matrix` (rows, cols, dt, data), under a
  `%YAML:1.0` (OpenCV 4) or `%YAML 1.2` (OpenCV 5) directive. Not YAML 1.1: read and written with
  cv2.FileStorage itself.

Both hold the intrinsics only: K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels (pixel (0, 0) the centre
of the top-left pixel, as OpenCV and ROS) and OpenCV's radial-tangential D = (k1, k2, p1, p2, k3); ROS's
`rational_polynomial` and OpenCV's longer D are read when their further terms are zero (vservo's camera
model has five). The hand-eye transform has no place in them (it stays in vservo's format).

Numbers are written repr-exact (the shortest text that reads back to the same double: PyYAML writes
`repr`, cv2.FileStorage writes 17 significant digits), so a file written then read gives the same
camera bit for bit. Each reader raises FieldError naming the key; the caller names the file.
"""

from __future__ import annotations

import math
import re

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from vservo.calib import fields
from vservo.calib.fields import FieldError
from vservo.calib.lattice import MAX_IMAGE_SIDE_PX
from vservo.servo.camera import PinholeCamera

Array = NDArray[np.float64]

FORMATS = ("vservo", "ros", "opencv")
FORMAT_NAMES = {"vservo": "vservo calibration", "ros": "ROS camera_info", "opencv": "OpenCV FileStorage"}
ROS_MODELS = {"plumb_bob": 5, "rational_polynomial": 8}  # D's length for each distortion model
OPENCV_DIST_LENGTHS = (4, 5, 8, 12, 14)  # what cv2.calibrateCamera returns, by its flags
_OPENCV_TAG = re.compile(r"!!opencv-(nd-)?matrix")
# a YAML 1.2 (and yaml-cpp) float that YAML 1.1 reads as a string: `1e-05` (no dot), `1E+20`
_NUMBER_TEXT = re.compile(r"[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?")


def is_opencv(text: str) -> bool:
    """An OpenCV FileStorage YAML file: OpenCV 4's `%YAML:1.0` directive, or an `!!opencv-matrix` tag."""
    return text.lstrip().startswith("%YAML:") or _OPENCV_TAG.search(text) is not None


def is_ros(mapping: dict) -> bool:
    """A ROS camera_info mapping: it has ROS's `camera_matrix` (vservo's files have `camera`)."""
    return "camera_matrix" in mapping


def _five_terms(d: Array, key: str, length: int) -> tuple[float, ...]:
    """The five terms vservo models; the further terms of a longer model must be zero."""
    if np.any(d[5:] != 0.0):
        extra = np.round(d[5:], 9).tolist()
        raise FieldError(f"{key}: terms beyond k1, k2, p1, p2, k3 are not zero ({extra}): vservo's camera "
                         "model has five"[:200])
    out = np.zeros(5)
    out[:min(5, length)] = d[:5]
    return tuple(float(v) for v in out)


def _camera(K: Array, dist: tuple[float, ...], width: object, height: object, key: str) -> PinholeCamera:
    """A checked camera from K (3x3): no skew, last row 0 0 1, then calib.fields.camera's bounds."""
    if K[1, 0] != 0.0 or K[2, 0] != 0.0 or K[2, 1] != 0.0 or K[2, 2] != 1.0:
        raise FieldError(f"{key}: not a camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
    if abs(K[0, 1]) > 1e-9 * abs(K[0, 0]):
        raise FieldError(f"{key}: skew {float(K[0, 1])!r} px: vservo's camera model has none")
    try:
        return fields.camera({"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]),
                              "cy": float(K[1, 2]), "width": width, "height": height, "dist": list(dist)})
    except FieldError as exc:
        text = str(exc)
        if not text.startswith(("width", "height")):
            text = f"{key}: {text}"
        raise FieldError(text.replace("width:", "image_width:", 1).replace("height:", "image_height:", 1)) \
            from None


# ---------------------------------------------------------------- ROS camera_info

def _ros_number(value: object) -> float:
    if isinstance(value, str) and _NUMBER_TEXT.fullmatch(value.strip()):
        return float(value)  # yaml-cpp's `1e-05`: a number to ROS, a string to YAML 1.1
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FieldError(f"expected a number, got {type(value).__name__}")
    try:
        return float(value)
    except OverflowError:  # an integer of 400 digits
        raise FieldError("not finite") from None


def _ros_matrix(d: dict, key: str, rows: int | None, cols: int | None) -> Array:
    """ROS's `{rows, cols, data}` (`data` row-major) as a (rows, cols) array; rows and cols None: a
    vector (1xN or Nx1)."""
    m = d[key]
    if not isinstance(m, dict):
        raise FieldError(f"{key}: expected a mapping rows, cols, data")
    try:
        r, c = fields.integer(m["rows"], 1, 64), fields.integer(m["cols"], 1, 64)
        data = m["data"]
    except KeyError as exc:
        raise FieldError(f"{key}: {exc.args[0]}: missing") from None
    except FieldError as exc:
        raise FieldError(f"{key}: rows, cols: {exc}") from None
    if (rows, cols) == (None, None) and min(r, c) != 1:
        raise FieldError(f"{key}: expected 1xN, got {r}x{c}")
    if rows is not None and (r, c) != (rows, cols):
        raise FieldError(f"{key}: expected {rows}x{cols}, got {r}x{c}")
    if not isinstance(data, list) or len(data) != r * c:
        raise FieldError(f"{key}: data: expected a list of rows x cols = {r * c} numbers")
    try:
        values = np.array([_ros_number(v) for v in data], dtype=float)
    except FieldError as exc:
        raise FieldError(f"{key}: data: {exc}") from None
    if not np.all(np.isfinite(values)):
        raise FieldError(f"{key}: data: not finite")
    return values.reshape(r, c)


def camera_from_ros(d: dict) -> tuple[PinholeCamera, dict]:
    """The camera of a ROS camera_info mapping, and what else it says (`camera_name`). R and P, which
    describe the rectified image, are checked for shape; the camera is the raw one, K and D."""
    for key in ("image_width", "image_height", "camera_matrix"):
        if key not in d:
            raise FieldError(f"{key}: missing")
    K = _ros_matrix(d, "camera_matrix", 3, 3)
    model = d.get("distortion_model", "plumb_bob")  # camera_calibration_parsers assumes plumb_bob
    if model not in ROS_MODELS:
        raise FieldError(f"distortion_model: {str(model)[:40]!r} is not one of {', '.join(ROS_MODELS)} "
                         "(vservo's camera model is OpenCV's radial-tangential one)")
    n = ROS_MODELS[model]
    key = "distortion_coefficients"
    D = _ros_matrix(d, key, None, None).ravel() if key in d else np.zeros(n)
    if D.size != n:
        raise FieldError(f"{key}: {model} has {n} coefficients, got {D.size}")
    for key, shape in (("rectification_matrix", (3, 3)), ("projection_matrix", (3, 4))):
        if key in d:
            _ros_matrix(d, key, *shape)
    name = d.get("camera_name", "")
    if not isinstance(name, str):
        raise FieldError("camera_name: expected text")
    camera = _camera(K, _five_terms(D, "distortion_coefficients", n), d["image_width"], d["image_height"],
                     "camera_matrix")
    return camera, {"camera_name": name} if name else {}


def ros_text(camera: PinholeCamera, name: str = "camera") -> str:
    """A ROS camera_info YAML of `camera` (plumb_bob, R = I, P = [K | 0]: a monocular camera)."""
    fx, fy, cx, cy = (float(v) for v in (camera.fx, camera.fy, camera.cx, camera.cy))
    d = {
        "image_width": int(camera.width), "image_height": int(camera.height), "camera_name": name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [float(v) for v in _dist_of(camera)]},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]},
        "projection_matrix": {"rows": 3, "cols": 4,
                              "data": [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]},
    }
    return yaml.safe_dump(d, sort_keys=False, default_flow_style=None, width=1000)


def _dist_of(camera: PinholeCamera) -> Array:
    d = np.zeros(5)
    given = np.asarray(camera.dist, dtype=float).ravel()[:5]
    d[:given.size] = given
    return d


# ---------------------------------------------------------------- OpenCV FileStorage

_MEMORY = cv2.FILE_STORAGE_MEMORY


def _opencv_problem(exc: BaseException) -> str:
    """cv2's parse error as `line N: what` (its text: `… error: (-212:Parsing error) f in function '(N):
    what'`)."""
    text = str(exc)
    found = re.search(r"in function '\((\d+)\): (.*)'", text)
    if found:
        return f"line {found[1]}: {found[2]}"
    found = re.search(r"error: \([^)]*\) (.*)", text)
    return (found[1] if found else text.splitlines()[0] if text else type(exc).__name__)[:160]


def _opencv_matrix(fs: cv2.FileStorage, key: str) -> Array:
    node = fs.getNode(key)
    if node.empty():
        raise FieldError(f"{key}: missing")
    if not node.isMap():
        raise FieldError(f"{key}: expected an !!opencv-matrix")
    try:
        m = node.mat()
    except cv2.error as exc:
        raise FieldError(f"{key}: not a matrix ({_opencv_problem(exc)})") from None
    if m is None:
        raise FieldError(f"{key}: expected an !!opencv-matrix")
    m = np.asarray(m, dtype=float)
    if not np.all(np.isfinite(m)):
        raise FieldError(f"{key}: not finite")
    return m


def _opencv_int(fs: cv2.FileStorage, key: str) -> int:
    node = fs.getNode(key)
    if node.empty():
        raise FieldError(f"{key}: missing")
    if not node.isInt():
        raise FieldError(f"{key}: expected an integer")
    try:
        return fields.integer(int(node.real()), 1, MAX_IMAGE_SIDE_PX)
    except FieldError as exc:
        raise FieldError(f"{key}: {exc}") from None


def camera_from_opencv(text: str) -> tuple[PinholeCamera, dict]:
    """The camera of an OpenCV FileStorage YAML text (read by cv2.FileStorage), and its
    `avg_reprojection_error` as `rms_px` when it has one."""
    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | _MEMORY)
    except (cv2.error, SystemError) as exc:
        raise FieldError(f"not valid OpenCV FileStorage YAML: {_opencv_problem(exc.__cause__ or exc)}") \
            from None
    try:
        root = fs.root()
        if not root.isMap():
            raise FieldError("not a mapping of calibration values")
        keys = root.keys()
        twice = sorted({k for k in keys if keys.count(k) > 1})
        if twice:
            raise FieldError(f"{twice[0]}: given twice")
        K = _opencv_matrix(fs, "camera_matrix")
        if K.shape != (3, 3):
            raise FieldError(f"camera_matrix: expected 3x3, got {K.shape[0]}x{K.shape[1]}")
        D = np.zeros(5)
        if not fs.getNode("distortion_coefficients").empty():
            D = _opencv_matrix(fs, "distortion_coefficients").ravel()
            if D.size not in OPENCV_DIST_LENGTHS:
                raise FieldError(f"distortion_coefficients: {D.size} terms, not one of OpenCV's "
                                 f"{', '.join(map(str, OPENCV_DIST_LENGTHS))}")
        width, height = _opencv_int(fs, "image_width"), _opencv_int(fs, "image_height")
        extra = {}
        rms = fs.getNode("avg_reprojection_error")
        if not rms.empty() and rms.isReal() and math.isfinite(rms.real()):
            extra["rms_px"] = float(rms.real())
    finally:
        fs.release()
    dist = _five_terms(D, "distortion_coefficients", D.size)
    return _camera(K, dist, width, height, "camera_matrix"), extra


def opencv_text(camera: PinholeCamera, date: str | None = None, rms_px: float | None = None) -> str:
    """OpenCV FileStorage YAML of `camera`, written by cv2.FileStorage (what OpenCV's calibration
    sample writes: image size, camera_matrix 3x3, distortion_coefficients 5x1, doubles)."""
    fs = cv2.FileStorage("", cv2.FILE_STORAGE_WRITE | _MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
    if date:
        fs.write("calibration_time", date)
    fs.write("image_width", int(camera.width))
    fs.write("image_height", int(camera.height))
    fs.write("camera_matrix", np.asarray(camera.K, dtype=np.float64))
    fs.write("distortion_coefficients", _dist_of(camera).reshape(5, 1))
    if rms_px is not None and math.isfinite(rms_px):
        fs.write("avg_reprojection_error", float(rms_px))
    return fs.releaseAndGetString()

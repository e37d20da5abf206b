"""Checked readers for the values of calibration inputs (a capture dataset's files, calib/dataset.py;
a calibration file, calib/calibration_file.py): each returns the value as the calibration uses it, or
raises FieldError saying what is wrong with it (the caller names the file, the line and the key)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from vservo.calib.lattice import MAX_IMAGE_SIDE_PX
from vservo.servo.camera import PinholeCamera
from vservo.servo.se3 import ur_pose_to_matrix
from vservo.servo.target import Board

Array = NDArray[np.float64]

MAX_POSITION_M = 100.0  # robot and target poses are metres in a robot cell
MAX_ROTATION_RAD = 2 * math.pi  # a UR rotation vector's norm is at most π; 2π allows any equivalent one
MAX_TAG_SIZE_M = 10.0
MAX_FOCAL_PX = 1e6


class FieldError(ValueError):
    """A value of a dataset file that the calibration cannot use."""


def number(value: object, low: float, high: float, low_open: bool = False) -> float:
    """A finite number in [low, high] ((low, high] when low_open)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FieldError(f"expected a number, got {type(value).__name__}")
    v = float(value)
    if not (low < v <= high if low_open else low <= v <= high):
        raise FieldError(f"must be {'>' if low_open else '≥'} {low:g} and ≤ {high:g}, got {v!r}")
    return v


def integer(value: object, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise FieldError(f"expected an integer in {low}..{high}, got {value!r}"[:120])
    return int(value)


def numbers(value: object, shape: tuple[int, ...]) -> Array:
    """A finite array of `shape`."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise FieldError(f"expected {'x'.join(map(str, shape))} numbers") from None
    if a.shape != shape:
        raise FieldError(f"expected {'x'.join(map(str, shape))} numbers, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise FieldError("not finite")
    return a


def pose6(value: object) -> Array:
    """A UR pose [x, y, z, rx, ry, rz] (m, rad) as a 4x4 rigid transform: finite, within
    MAX_POSITION_M and MAX_ROTATION_RAD."""
    v = numbers(value, (6,))
    far = np.abs(v[:3]).max() > MAX_POSITION_M or np.abs(v[3:]).max() > MAX_ROTATION_RAD  # no overflow below
    if far or np.linalg.norm(v[:3]) > MAX_POSITION_M or np.linalg.norm(v[3:]) > MAX_ROTATION_RAD:
        raise FieldError(f"not a rigid transform of a robot cell (position within {MAX_POSITION_M:g} m, "
                         f"rotation vector within 2π): {np.round(v, 6).tolist()}"[:160])
    return ur_pose_to_matrix(v)


def rigid(value: object) -> Array:
    """A 4x4 rigid transform: orthonormal rotation (to 1e-6), last row 0 0 0 1, position within
    MAX_POSITION_M."""
    X = numbers(value, (4, 4))
    R = X[:3, :3]
    if (np.abs(R).max() > 1 + 1e-6 or np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0
            or not np.array_equal(X[3], [0, 0, 0, 1]) or np.abs(X[:3, 3]).max() > MAX_POSITION_M):
        raise FieldError("not a rigid transform")
    return X


def camera(value: object) -> PinholeCamera:
    """servo.camera.PinholeCamera.to_dict's mapping: a positive focal length, the principal point near
    the image, 1..MAX_IMAGE_SIDE_PX pixels a side, 5 finite distortion terms."""
    if not isinstance(value, dict):
        raise FieldError("expected a mapping fx, fy, cx, cy, width, height, dist")
    key = "width"
    try:
        w = integer(value["width"], 1, MAX_IMAGE_SIDE_PX)
        key = "height"
        h = integer(value["height"], 1, MAX_IMAGE_SIDE_PX)
        f = []
        for key in ("fx", "fy"):
            f.append(number(value[key], 0.0, MAX_FOCAL_PX, low_open=True))
        key = "cx"
        cx = number(value["cx"], -w, 2 * w)
        key = "cy"
        cy = number(value["cy"], -h, 2 * h)
        key = "dist"
        dist = numbers(value.get("dist", [0.0] * 5), (5,))
    except KeyError:
        raise FieldError(f"{key}: missing") from None
    except FieldError as exc:
        raise FieldError(f"{key}: {exc}") from None
    return PinholeCamera(f[0], f[1], cx, cy, w, h, tuple(dist.tolist()))


def board(value: object) -> Board:
    if not isinstance(value, dict):
        raise FieldError("expected a mapping ids, sizes_m, X_TM")
    ids, sizes, X_TM = value.get("ids"), value.get("sizes_m"), value.get("X_TM")
    if not (isinstance(ids, list) and isinstance(sizes, list) and isinstance(X_TM, list)
            and 0 < len(ids) == len(sizes) == len(X_TM)):
        raise FieldError("ids, sizes_m and X_TM must be lists of one length")
    ids = [integer(i, 0, 2**31 - 1) for i in ids]
    if len(set(ids)) != len(ids):
        raise FieldError("a marker id appears twice")
    sizes = [number(s, 0.0, MAX_TAG_SIZE_M, low_open=True) for s in sizes]
    return Board(ids, sizes, [rigid(X) for X in X_TM])


def corners(value: object, width: int, height: int) -> Array:
    """A tag's 4 corners (4, 2) in pixels, within the image's surroundings (as calib.lattice checks)."""
    uv = numbers(value, (4, 2))
    if np.any((uv[:, 0] < -width) | (uv[:, 0] > 2 * width) | (uv[:, 1] < -height) | (uv[:, 1] > 2 * height)):
        raise FieldError(f"a corner far outside the {width}x{height} image")
    return uv

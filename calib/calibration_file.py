"""The calibration file the daemon reads: vservo's (YAML, or JSON by suffix), or the intrinsics of a ROS
camera_info or OpenCV FileStorage YAML file (calib/calibration_formats.py). `load` tells them apart, here
and nowhere else: OpenCV's `%YAML:1.0` directive or `!!opencv-matrix` tags, else ROS's `camera_matrix`
key, else vservo's keys:

    camera: {fx, fy, cx, cy, width, height, dist}        # servo.camera.PinholeCamera.to_dict (or these
                                                          # keys alone, at the top level)
    intrinsics: {method, date, rms_px, sigma_px, names, std, covariance, quality, division_lambda}
    camera_in_flange:                                     # X_EC, same keys as config camera.camera_in_flange
      translation_m: [x, y, z]
      rotation_uthetadeg: [rx, ry, rz]
    hand_eye: {date, rms_px, std_m_rad, quality}
    camera_in_base: {translation_m, rotation_uthetadeg}   # a fixed camera's X_BC (calib handeye --mount
    marker_in_flange: {translation_m, rotation_uthetadeg} # fixed) and the target on the flange, X_EM
    hand_eye_fixed: {date, rms_px, std, quality}

A new calibration never silently replaces a better one (calib.quality.is_better): `save` refuses unless
forced, and a replaced file is kept as `<file>.prev`. Every file is at most drivers/yaml_file.py's
MAX_BYTES long; vservo and ROS files are read by its strict YAML reader, OpenCV's by cv2.FileStorage.
"""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml
from numpy.typing import NDArray

from vservo.calib import fields
from vservo.calib.calibration_formats import (
    FORMAT_NAMES,
    FORMATS,
    camera_from_opencv,
    camera_from_ros,
    is_opencv,
    is_ros,
    opencv_text,
    ros_text,
)
from vservo.calib.fields import FieldError
from vservo.calib.quality import is_better, quality_score
from vservo.calib.staged import Staged
from vservo.drivers.yaml_file import parse_yaml, read_text
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError
from vservo.servo.se3 import pose_from_rotvec, pose_to_rotvec

Array = NDArray[np.float64]


def now_iso() -> str:
    return dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat()


@dataclass
class CalibrationFile:
    camera: PinholeCamera | None = None
    intrinsics: dict = field(default_factory=dict)  # method, date, rms_px, names, std, covariance, quality
    X_EC: Array | None = None
    hand_eye: dict = field(default_factory=dict)
    kind: str = "vservo"  # the format it was read from: one of calibration_formats.FORMATS
    # a fixed camera's hand-eye (`vservo calib handeye --mount fixed`): the camera in the base, the
    # target on the flange, and that calibration's report
    X_BC: Array | None = None
    X_EM: Array | None = None
    hand_eye_fixed: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d: dict = {}
        if self.camera is not None:
            d["camera"] = self.camera.to_dict()
            d["intrinsics"] = self.intrinsics
        if self.X_EC is not None:
            d["camera_in_flange"] = _pose_dict(self.X_EC)
            d["hand_eye"] = self.hand_eye
        if self.X_BC is not None and self.X_EM is not None:
            d["camera_in_base"], d["marker_in_flange"] = _pose_dict(self.X_BC), _pose_dict(self.X_EM)
            d["hand_eye_fixed"] = self.hand_eye_fixed
        return d

    @staticmethod
    def from_dict(d: dict, source: str = "calibration file") -> CalibrationFile:
        """Every value checked: InputError naming `source` and the key."""
        key = "camera"
        try:
            cam = fields.camera(d["camera"]) if "camera" in d else None
            poses = {}
            for key, what in (("camera_in_flange", "a camera pose on a flange"),
                              ("camera_in_base", "a camera pose in the base"),
                              ("marker_in_flange", "a marker pose on a flange")):
                poses[key] = _pose_of(d[key], what) if key in d else None
            key = "camera_in_base"
            if (poses["camera_in_base"] is None) != (poses["marker_in_flange"] is None):
                raise FieldError("camera_in_base and marker_in_flange come together (calib handeye --mount "
                                 "fixed)")
            for key in ("intrinsics", "hand_eye", "hand_eye_fixed"):
                if not isinstance(d.get(key, {}), dict):
                    raise FieldError("expected a mapping")
        except KeyError as exc:
            raise InputError(f"{source}: {key}: {exc.args[0]} is missing") from None
        except FieldError as exc:
            raise InputError(f"{source}: {key}: {exc}") from None
        return CalibrationFile(cam, dict(d.get("intrinsics", {})), poses["camera_in_flange"],
                               dict(d.get("hand_eye", {})), X_BC=poses["camera_in_base"],
                               X_EM=poses["marker_in_flange"],
                               hand_eye_fixed=dict(d.get("hand_eye_fixed", {})))


def _pose_dict(X: Array) -> dict:
    p, r = pose_to_rotvec(X)
    return {"translation_m": p.tolist(), "rotation_uthetadeg": np.rad2deg(r).tolist()}


def _pose_of(c: object, what: str) -> Array:
    """A pose mapping (translation_m, rotation_uthetadeg) of a calibration file; FieldError otherwise."""
    if not isinstance(c, dict):
        raise FieldError("expected a mapping translation_m, rotation_uthetadeg")
    t, r = fields.numbers(c["translation_m"], (3,)), fields.numbers(c["rotation_uthetadeg"], (3,))
    if np.abs(t).max() > fields.MAX_POSITION_M or np.abs(r).max() > 360.0:
        raise FieldError(f"not {what} (metres, degrees)")
    return pose_from_rotvec(t, np.deg2rad(r))


def _plain(x: object) -> object:
    """numpy scalars/arrays to plain Python for YAML/JSON."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return x


def _json(text: str, source: str) -> object:
    def pairs(items: list[tuple[str, object]]) -> dict:
        out: dict = {}
        for k, v in items:
            if k in out:
                raise InputError(f"{source}: duplicate key {k!r}")
            out[k] = v
        return out

    try:
        return json.loads(text, object_pairs_hook=pairs)
    except ValueError as exc:
        raise InputError(f"{source}: not valid JSON ({str(exc).splitlines()[0]})") from None


def load(path: str | Path) -> CalibrationFile:
    """The calibration file at `path`, in whichever of FORMATS it is; InputError naming the file (and the
    format, when not vservo's) and the key."""
    path = Path(path)
    source = str(path)
    text = read_text(path, "calibration file")
    kind = "opencv"
    try:
        if is_opencv(text):
            camera, extra = camera_from_opencv(text)
            return CalibrationFile(camera, extra, kind=kind)
        d = _json(text, source) if path.suffix.lower() == ".json" else parse_yaml(text, source)
        if not isinstance(d, dict):
            raise InputError(f"{path}: not a calibration file (vservo's, ROS camera_info or OpenCV "
                             "FileStorage YAML)")
        kind = "ros"
        if is_ros(d):
            camera, extra = camera_from_ros(d)
            return CalibrationFile(camera, extra, kind=kind)
    except FieldError as exc:
        raise InputError(f"{path} ({FORMAT_NAMES[kind]}): {exc}") from None
    if "camera" not in d and "fx" in d:
        d = {"camera": d}  # PinholeCamera.to_dict's keys alone
    return CalibrationFile.from_dict(d, source)


def camera_of(path: str | Path | None) -> PinholeCamera | None:
    """The intrinsics of the calibration file at `path` (None: no file given); InputError when it holds
    none."""
    if path is None:
        return None
    cal = load(path)
    if cal.camera is None:
        raise InputError(f"{path} holds no intrinsics: run `vservo calib intrinsics --out {path}`")
    return cal.camera


def no_place_for_hand_eye(path: str | Path, kind: str) -> str:
    """Why a hand-eye transform cannot be written into the file at `path`, which is of format `kind`."""
    return (f"{path} is a {FORMAT_NAMES[kind]} file, which has no place for the hand-eye transform: give "
            "--out FILE.yaml for a vservo calibration file (it gets these intrinsics too)")


def _text(path: Path, cal: CalibrationFile, fmt: str) -> str:
    if fmt == "ros":
        return ros_text(cal.camera, str(cal.intrinsics.get("camera_name") or "camera"))
    if fmt == "opencv":
        rms = cal.intrinsics.get("rms_px")
        return opencv_text(cal.camera, cal.intrinsics.get("date"),
                           float(rms) if isinstance(rms, (int, float)) else None)
    d = _plain(cal.to_dict())  # floats as repr: the same doubles read back
    return json.dumps(d, indent=2) if path.suffix.lower() == ".json" else yaml.safe_dump(d, sort_keys=False)


def _write(path: Path, cal: CalibrationFile, staged: Staged | None, fmt: str = "vservo") -> None:
    """Stages the file (and the previous one as `.prev`); commits at once unless `staged` is given."""
    text = _text(path, cal, fmt)
    own = staged is None
    staged = Staged() if staged is None else staged
    with staged:
        if path.exists():
            try:
                staged.write(path.with_name(path.name + ".prev"), path.read_bytes())
            except OSError as exc:
                raise InputError(f"cannot read {path}: {exc.strerror}; nothing written") from None
        staged.write(path, text)
    if own:
        staged.commit()


def save_intrinsics(path: str | Path, camera: PinholeCamera, intrinsics: dict, force: bool = False,
                    staged: Staged | None = None, fmt: str = "vservo") -> str:
    """Writes (or updates the intrinsics of) a calibration file in format `fmt` (one of FORMATS), or
    stages it in `staged`; returns a one-line note. Refuses to replace better intrinsics unless forced.
    Replacing camera intrinsics drops a stored hand-eye transform only if the image size changed; a ROS or
    OpenCV file keeps none, so replacing a file that holds one needs --force."""
    path = Path(path)
    if fmt not in FORMATS:
        raise InputError(f"--format {fmt}: not one of {', '.join(FORMATS)}")
    if fmt != "vservo" and path.suffix.lower() not in (".yaml", ".yml"):
        raise InputError(f"--format {fmt} writes YAML: name the file .yaml or .yml, not {path.name}")
    old = load(path) if path.exists() else CalibrationFile()
    note = f"wrote {path}"
    if old.camera is not None:
        new_q, old_q = intrinsics.get("quality", {}), old.intrinsics.get("quality", {})
        if not force and not is_better(new_q, old_q):
            raise InputError(
                f"{path} holds a better calibration (score {quality_score(old_q):.4g} vs "
                f"{quality_score(new_q):.4g} px); pass --force to replace it")
        note = f"replaced {path} (previous kept as {path.name}.prev)"
    X_EC = old.X_EC
    if old.camera is not None and (old.camera.width, old.camera.height) != (camera.width, camera.height):
        X_EC = None
    if fmt != "vservo":
        if X_EC is not None and not force:
            raise InputError(f"{path} holds a hand-eye transform, which a {FORMAT_NAMES[fmt]} file has no "
                             "place for: write to another file, or pass --force to drop it")
        X_EC = None
        note += f" ({FORMAT_NAMES[fmt]}: the intrinsics only)"
    _write(path, CalibrationFile(camera, _plain(intrinsics), X_EC, old.hand_eye if X_EC is not None else {}),
           staged, fmt)
    return note


def save_hand_eye(path: str | Path, X_EC: Array, hand_eye: dict, force: bool = False,
                  camera: PinholeCamera | None = None, intrinsics: dict | None = None,
                  X_EM: Array | None = None) -> str:
    """Adds X_EC to a vservo calibration file (the only format with a place for it). Refuses to replace
    a hand-eye result with a smaller translation uncertainty unless forced. `camera` and `intrinsics`,
    those the hand-eye was computed with, go into a file that has none, and must be those of a file that
    has some. With `X_EM`, a fixed camera's result: X_EC is then X_BC, written with X_EM as
    camera_in_base and marker_in_flange beside any eye-in-hand one."""
    path = Path(path)
    old = load(path) if path.exists() else CalibrationFile()
    if old.kind != "vservo":
        raise InputError(no_place_for_hand_eye(path, old.kind))
    cam, intr = old.camera, old.intrinsics
    if camera is not None and cam is None:
        cam, intr = camera, dict(intrinsics or {})
    elif camera is not None and cam != camera:
        raise InputError(f"{path} holds other intrinsics than those the hand-eye was computed with: write "
                         "it to another --out file")
    note = f"wrote {path}"
    fixed = X_EM is not None
    previous, old_report = (old.X_BC, old.hand_eye_fixed) if fixed else (old.X_EC, old.hand_eye)
    if previous is not None:
        new_s = float(hand_eye.get("quality", {}).get("score", np.inf))
        old_s = float(old_report.get("quality", {}).get("score", np.inf))
        if not force and not new_s <= old_s:
            raise InputError(f"{path} holds a better hand-eye calibration (score {old_s:.4g} vs "
                             f"{new_s:.4g}); pass --force to replace it")
        note = f"replaced the hand-eye transform in {path} (previous kept as {path.name}.prev)"
    if fixed:
        new = replace(old, camera=cam, intrinsics=_plain(intr), X_BC=X_EC, X_EM=X_EM,
                      hand_eye_fixed=_plain(hand_eye))
    else:
        new = replace(old, camera=cam, intrinsics=_plain(intr), X_EC=X_EC, hand_eye=_plain(hand_eye))
    _write(path, new, None)
    return note

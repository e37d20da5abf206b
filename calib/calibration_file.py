"""The calibration file the daemon reads (YAML, or JSON by suffix).

    camera: {fx, fy, cx, cy, width, height, dist}        # servo.camera.PinholeCamera.to_dict; what
                                                          # drivers/uvc.py load_intrinsics reads
    intrinsics: {method, date, rms_px, sigma_px, names, std, covariance, quality, division_lambda}
    camera_in_flange:                                     # X_EC, same keys as config camera.camera_in_flange
      translation_m: [x, y, z]
      rotation_uthetadeg: [rx, ry, rz]
    hand_eye: {date, rms_px, std_m_rad, quality}

A new calibration never silently replaces a better one (calib.quality.is_better): `save` refuses unless
forced, and a replaced file is kept as `<file>.prev`.
"""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from numpy.typing import NDArray

from vservo.calib import fields
from vservo.calib.fields import FieldError
from vservo.calib.quality import is_better, quality_score
from vservo.calib.staged import Staged
from vservo.drivers import yaml_file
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

    def to_dict(self) -> dict:
        d: dict = {}
        if self.camera is not None:
            d["camera"] = self.camera.to_dict()
            d["intrinsics"] = self.intrinsics
        if self.X_EC is not None:
            p, r = pose_to_rotvec(self.X_EC)
            d["camera_in_flange"] = {"translation_m": p.tolist(),
                                     "rotation_uthetadeg": np.rad2deg(r).tolist()}
            d["hand_eye"] = self.hand_eye
        return d

    @staticmethod
    def from_dict(d: dict, source: str = "calibration file") -> CalibrationFile:
        """Every value checked: InputError naming `source` and the key."""
        key = "camera"
        try:
            cam = fields.camera(d["camera"]) if "camera" in d else None
            X_EC = None
            if "camera_in_flange" in d:
                key = "camera_in_flange"
                c = d["camera_in_flange"]
                if not isinstance(c, dict):
                    raise FieldError("expected a mapping translation_m, rotation_uthetadeg")
                t, r = fields.numbers(c["translation_m"], (3,)), fields.numbers(c["rotation_uthetadeg"], (3,))
                if np.abs(t).max() > fields.MAX_POSITION_M or np.abs(r).max() > 360.0:
                    raise FieldError("not a camera pose on a flange (metres, degrees)")
                X_EC = pose_from_rotvec(t, np.deg2rad(r))
            for key in ("intrinsics", "hand_eye"):
                if not isinstance(d.get(key, {}), dict):
                    raise FieldError("expected a mapping")
        except KeyError as exc:
            raise InputError(f"{source}: {key}: {exc.args[0]} is missing") from None
        except FieldError as exc:
            raise InputError(f"{source}: {key}: {exc}") from None
        return CalibrationFile(cam, dict(d.get("intrinsics", {})), X_EC, dict(d.get("hand_eye", {})))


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


def load(path: str | Path) -> CalibrationFile:
    path = Path(path)
    if path.suffix.lower() != ".json":
        d = yaml_file.read_yaml(path, "calibration file")  # bounded, strict; a device or folder refused
    else:
        try:
            d = json.loads(yaml_file.read_text(path, "calibration file"))
        except ValueError as exc:
            raise InputError(f"{path}: unreadable calibration file ({str(exc).splitlines()[0]})") from None
    if not isinstance(d, dict):
        raise InputError(f"{path}: not a vservo calibration file")
    return CalibrationFile.from_dict(d, str(path))


def _write(path: Path, cal: CalibrationFile, staged: Staged | None) -> None:
    """Stages the file (and the previous one as `.prev`); commits at once unless `staged` is given."""
    d = _plain(cal.to_dict())
    text = json.dumps(d, indent=2) if path.suffix.lower() == ".json" else yaml.safe_dump(d, sort_keys=False)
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
                    staged: Staged | None = None) -> str:
    """Writes (or updates the intrinsics of) a calibration file, or stages it in `staged`; returns a
    one-line note. Refuses to replace better intrinsics unless forced. Replacing camera intrinsics drops
    a stored hand-eye transform only if the image size changed."""
    path = Path(path)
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
    _write(path, CalibrationFile(camera, _plain(intrinsics), X_EC, old.hand_eye if X_EC is not None else {}),
           staged)
    return note


def save_hand_eye(path: str | Path, X_EC: Array, hand_eye: dict, force: bool = False) -> str:
    """Adds X_EC to a calibration file. Refuses to replace a hand-eye result with a smaller
    translation uncertainty unless forced."""
    path = Path(path)
    old = load(path) if path.exists() else CalibrationFile()
    note = f"wrote {path}"
    if old.X_EC is not None:
        new_s = float(hand_eye.get("quality", {}).get("score", np.inf))
        old_s = float(old.hand_eye.get("quality", {}).get("score", np.inf))
        if not force and not new_s <= old_s:
            raise InputError(f"{path} holds a better hand-eye calibration (score {old_s:.4g} vs "
                             f"{new_s:.4g}); pass --force to replace it")
        note = f"replaced the hand-eye transform in {path} (previous kept as {path.name}.prev)"
    _write(path, CalibrationFile(old.camera, old.intrinsics, X_EC, _plain(hand_eye)), None)
    return note

"""A rigid transform as the project's files give it (configs, scenarios, boards, calibration files): a
translation in metres and a θu rotation vector in degrees (the axis times the angle)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vservo.servo.schema import setting
from vservo.servo.se3 import pose_from_rotvec

Vec3 = tuple[float, ...]


@dataclass(frozen=True)
class Pose:
    """X_AB of a frame B in a frame A: translation (m) and θu rotation (degrees)."""

    translation_m: Vec3 = setting(length=3, default=(0.0, 0.0, 0.0), ge=-1000.0, le=1000.0,
                                  help="origin of B in A")
    rotation_uthetadeg: Vec3 = setting(length=3, default=(0.0, 0.0, 0.0), ge=-360.0, le=360.0,
                                       help="θu: the rotation axis times the angle, degrees")

    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous transform."""
        return pose_from_rotvec(self.translation_m, np.deg2rad(self.rotation_uthetadeg))

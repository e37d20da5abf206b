"""Where a desired camera pose may be, for the config's goal and the control API's alike: the camera in
front of the tag (the tag's z axis points at the viewer), facing it, not too close or far, not too far
off the tag's axis. A goal outside them ends a run in tag-lost, or never sees the tag at all."""

from __future__ import annotations

import math
from dataclasses import dataclass

from vservo.servo.se3 import inv, pose_from_rotvec


@dataclass(frozen=True)
class GoalBounds:
    """The bounds of a desired camera pose X_TD in the target frame T (m)."""

    min_distance_m: float = 0.05
    max_distance_m: float = 2.0
    max_lateral_m: float = 1.0
    max_tag_id: int = 586  # AprilTag 36h11 has ids 0..586 (`vservo serve` sets the target family's)


def goal_problem(translation_m: tuple[float, ...], rotation_uthetadeg: tuple[float, ...],
                 bounds: GoalBounds = GoalBounds()) -> tuple[str, str] | None:
    """The first reason the desired camera pose (translation in m, θu rotation in degrees: the keys of
    goal.camera_in_target) is outside `bounds`, as (key, what is wrong), key "" for the pose as a whole;
    None when it is inside."""
    t, lo, hi = translation_m, bounds.min_distance_m, bounds.max_distance_m
    if not lo <= t[2] <= hi:
        return "translation_m", (f"z = {t[2]:g} m: the camera must be {lo:g}..{hi:g} m in front of the tag "
                                 "(z out of the tag)")
    if math.hypot(t[0], t[1]) > bounds.max_lateral_m:
        return "translation_m", (f"is {math.hypot(t[0], t[1]):g} m off the tag's axis (at most "
                                 f"{bounds.max_lateral_m:g} m)")
    angle = math.hypot(*rotation_uthetadeg)
    if angle > 180.0 + 1e-9:
        return "rotation_uthetadeg", f"has angle {angle:g}° (at most 180°)"
    X_DT = inv(pose_from_rotvec(translation_m, [math.radians(v) for v in rotation_uthetadeg]))
    z_ahead = float(X_DT[2, 3])  # depth of the tag centre in the desired camera frame
    if z_ahead < lo:
        return "", (f"the tag would be {z_ahead:g} m along the camera's optical axis; the camera must face "
                    "the tag (e.g. rotation_uthetadeg [180, 0, 0])")
    return None

"""The control-law interface. Laws are pure: same observation, goal and internal state in, same twist
out (that is what makes replay bit-identical)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from vservo.servo.camera import PinholeCamera
from vservo.servo.se3 import transform_points
from vservo.servo.stereo import StereoView

Array = NDArray[np.float64]


@dataclass
class Observation:
    """What the camera sees of the target at one tick.

    `points_px` (N, 2): feature points (tag corners) in pixels, OpenCV convention.
    `depths_m` (N,): depth Z of each point in the camera frame, when known (tag pose or depth image).
    `X_CT`: target pose in the camera frame, when estimated.
    `q`: the arm's joint angles, for laws that plan in joint space (`planned` with joint limits).
    `stereo`: the right camera's view of the same points (servo/stereo.py), when the camera is a pair.
    """

    points_px: Array
    camera: PinholeCamera
    depths_m: Array | None = None
    X_CT: Array | None = None
    t: float = 0.0
    q: Array | None = None  # joint angles (rad) at the time of the frame, when the robot is known
    stereo: StereoView | None = None  # the right view (001 Sec. 2.2), matched corner for corner


@dataclass
class Goal:
    """The desired view: feature points, their depths and the target pose seen from the desired camera
    pose D (X_DT)."""

    points_px: Array
    depths_m: Array | None = None
    X_DT: Array | None = None


def goal_from_points(camera: PinholeCamera, X_DT: Array, points_T: Array) -> Goal:
    """The desired view of target points (N, 3, in T) from the desired camera pose D: pixels, depths."""
    p_D = transform_points(X_DT, points_T)
    return Goal(points_px=camera.project(p_D), depths_m=p_D[:, 2].copy(), X_DT=np.array(X_DT, dtype=float))


@dataclass
class LawOutput:
    V_C: Array  # camera twist (v, ω) in the camera frame, m/s and rad/s
    error_px: float  # RMS feature error over points, pixels
    diagnostics: dict[str, float] = field(default_factory=dict)


class ControlLaw(Protocol):
    name: str

    def step(self, observation: Observation, goal: Goal) -> LawOutput: ...

    def reset(self) -> None:
        """Clears internal state (filters, previous solutions) before a new goal."""
        ...


def rms_error_px(points_px: Array, goal_px: Array) -> float:
    """RMS over feature points of the pixel distance to the goal."""
    d = np.asarray(points_px, dtype=float) - np.asarray(goal_px, dtype=float)
    per_point = np.add.reduce(d * d, axis=1)  # np.mean(np.sum(…)) without their wrappers: same sums
    if per_point.size == 0:
        return math.nan
    return math.sqrt(float(np.add.reduce(per_point)) / per_point.shape[0])

"""Synthetic hand-eye data: a planar target, robot poses looking at it from a cap of directions (or, for
a fixed camera, carrying it through the same relative poses in front of the camera), pixel noise and
robot pose noise (X_BE,meas = X_BE,true · exp(δ)⁻¹, δ ~ N(0, σ_robot))."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vservo.calib.handeye import HandEyeData, NoiseModel
from vservo.calib.lattice import look_at
from vservo.servo.camera import PinholeCamera
from vservo.servo.se3 import exp_se3, exp_so3, inv, make_pose, pose_from_rotvec, transform_points

Array = NDArray[np.float64]

X_EC_TRUE = pose_from_rotvec([0.032, -0.051, 0.062], [0.02, -0.015, 1.58])  # camera beside the flange
X_BT_TRUE = make_pose(exp_so3([np.pi, 0.0, 0.0]), [0.45, 0.05, 0.02])  # tag on the table, facing up


def board_points(n: int = 7, pitch_m: float = 0.025) -> Array:
    g = (np.arange(n) - (n - 1) / 2) * pitch_m
    gx, gy = np.meshgrid(g, g)
    return np.stack([gx.ravel(), gy.ravel(), np.zeros(n * n)], axis=1)


def camera_poses(n: int, tilt_deg: float, rng: np.random.Generator,
                 distance_m: float | tuple[float, float] = 0.35) -> Array:
    """X_TC for n cameras around the target normal within `tilt_deg`, rolled up to ±45°, at
    `distance_m` from the target's origin (a pair: uniform in that range, as a capture grid's layers)."""
    out = []
    for _ in range(n):
        d = distance_m if np.isscalar(distance_m) else rng.uniform(*distance_m)
        tilt = np.deg2rad(rng.uniform(0.3, 1.0) * tilt_deg)
        az = rng.uniform(0, 2 * np.pi)
        eye = d * np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
        X_TC = look_at(eye, np.zeros(3), up=np.array([0.0, 1.0, 0.0]))
        out.append(X_TC @ make_pose(exp_so3([0, 0, np.deg2rad(rng.uniform(-45, 45))])))
    return np.array(out)


def synthetic(n_views: int, rng: np.random.Generator, noise: NoiseModel, tilt_deg: float = 30.0,
              camera: PinholeCamera | None = None, distance_m: float | tuple[float, float] = 0.35
              ) -> tuple[HandEyeData, HandEyeData]:
    """(measured data, exact data) of one eye-in-hand session."""
    cam = camera or PinholeCamera(900.0, 900.0, 639.5, 399.5, 1280, 800)
    X_TC = camera_poses(n_views, tilt_deg, rng, distance_m)
    X_BE = np.array([X_BT_TRUE @ Xtc @ inv(X_EC_TRUE) for Xtc in X_TC])
    return _session(X_BE, X_TC, rng, noise, cam, "hand")


def synthetic_fixed(n_views: int, rng: np.random.Generator, noise: NoiseModel, X_BC: Array, X_EM: Array,
                    tilt_deg: float = 30.0, camera: PinholeCamera | None = None,
                    distance_m: float | tuple[float, float] = 0.35) -> tuple[HandEyeData, HandEyeData]:
    """(measured data, exact data) of one eye-to-hand session: the camera fixed at X_BC, the target on
    the flange at X_EM carried through the relative poses X_CM = X_TC⁻¹ of `camera_poses`."""
    cam = camera or PinholeCamera(900.0, 900.0, 639.5, 399.5, 1280, 800)
    X_TC = camera_poses(n_views, tilt_deg, rng, distance_m)
    X_BE = np.array([X_BC @ inv(Xtc) @ inv(X_EM) for Xtc in X_TC])
    return _session(X_BE, X_TC, rng, noise, cam, "fixed")


def _session(X_BE: Array, X_TC: Array, rng: np.random.Generator, noise: NoiseModel, cam: PinholeCamera,
             mount: str) -> tuple[HandEyeData, HandEyeData]:
    board = board_points()
    uv = np.array([cam.project(transform_points(inv(Xtc), board)) for Xtc in X_TC])
    exact = HandEyeData(X_BE, uv, board, cam, mount)
    w = np.array([noise.sigma_t_m] * 3 + [noise.sigma_r_rad] * 3)
    X_meas = np.array([Xb @ inv(exp_se3(w * rng.standard_normal(6))) for Xb in X_BE])
    uv_meas = uv + noise.sigma_px * rng.standard_normal(uv.shape)
    return HandEyeData(X_meas, uv_meas, board, cam, mount), exact

"""Single-view projection models as functions of a flat parameter vector, for least squares and the
Cramér–Rao bound (docs/facts/calibration-notes.md, "Implementable math").

Parameter layout: ``[fx, fy, cx, cy, *distortion, rx, ry, rz, tx, ty, tz]`` where (r, t) is X_CW (world
points W into the camera frame C, r the θu vector of R_CW). Two distortion models:

- ``opencv``: OpenCV's radial-tangential model (servo.camera.PinholeCamera); the free terms are a subset
  of ``k1, k2, p1, p2, k3`` (the others are held at zero).
- ``division``: the one-parameter division model in pixels about the principal point,
  ``u_u − c = (u_d − c) / (1 + λ r_d²)`` (the linear-with-distortion method, calib/eigen.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from servo.camera import PinholeCamera
from servo.se3 import exp_so3, log_so3, make_pose

Array = NDArray[np.float64]

OPENCV_TERMS = ("k1", "k2", "p1", "p2", "k3")
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy")
POSE_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz")


@dataclass(frozen=True)
class Model:
    """Which distortion model and which of its terms are free."""

    kind: str = "opencv"  # "opencv" | "division"
    dist_terms: tuple[str, ...] = ("k1", "k2", "p1", "p2")

    def __post_init__(self) -> None:
        if self.kind == "division":
            object.__setattr__(self, "dist_terms", ("lambda",))
        elif any(t not in OPENCV_TERMS for t in self.dist_terms):
            raise ValueError(f"unknown distortion terms {self.dist_terms}")

    @property
    def intrinsic_names(self) -> tuple[str, ...]:
        return INTRINSIC_NAMES + self.dist_terms

    @property
    def names(self) -> tuple[str, ...]:
        return self.intrinsic_names + POSE_NAMES

    @property
    def n_intrinsics(self) -> int:
        return len(self.intrinsic_names)


def pack(model: Model, camera: PinholeCamera, X_CW: Array, division_lambda: float = 0.0) -> Array:
    """Parameter vector of a camera and its pose."""
    if model.kind == "division":
        dist = [division_lambda]
    else:
        d = dict(zip(OPENCV_TERMS, np.asarray(camera.dist, dtype=float).tolist() + [0.0] * 5, strict=False))
        dist = [d[t] for t in model.dist_terms]
    r = log_so3(X_CW[:3, :3])
    return np.concatenate([[camera.fx, camera.fy, camera.cx, camera.cy], dist, r, X_CW[:3, 3]])


def camera_of(model: Model, theta: Array, width: int, height: int) -> PinholeCamera:
    """The PinholeCamera of a parameter vector (for the division model: its distortion-free K)."""
    dist = [0.0] * 5
    if model.kind == "opencv":
        for name, value in zip(model.dist_terms, theta[4 : model.n_intrinsics], strict=True):
            dist[OPENCV_TERMS.index(name)] = float(value)
    return PinholeCamera(*(float(v) for v in theta[:4]), width, height, tuple(dist))


def pose_of(model: Model, theta: Array) -> Array:
    """X_CW of a parameter vector."""
    n = model.n_intrinsics
    return make_pose(exp_so3(theta[n : n + 3]), theta[n + 3 : n + 6])


def division_distort(uv_u: Array, c: Sequence[float], lam: float) -> Array:
    """Distorted pixels of undistorted ones under the division model: solve r_u = r_d / (1 + λ r_d²)
    for r_d (the root that tends to r_u as λ → 0)."""
    d = np.atleast_2d(uv_u) - np.asarray(c, dtype=float)
    r_u = np.hypot(d[:, 0], d[:, 1])
    disc = 1.0 - 4.0 * lam * r_u**2
    if np.any(disc < 0):
        raise ValueError("point beyond the division model's fold")
    # r_d / r_u = 2 / (1 + sqrt(1 − 4 λ r_u²)), stable for λ r_u² → 0
    scale = 2.0 / (1.0 + np.sqrt(disc))
    return np.asarray(c, dtype=float) + d * scale[:, None]


def division_undistort(uv_d: Array, c: Sequence[float], lam: float) -> Array:
    """Undistorted pixels: u_u = c + (u_d − c) / (1 + λ r_d²) (closed form)."""
    d = np.atleast_2d(uv_d) - np.asarray(c, dtype=float)
    r2 = d[:, 0] ** 2 + d[:, 1] ** 2
    return np.asarray(c, dtype=float) + d / (1.0 + lam * r2)[:, None]


def project(model: Model, theta: Array, X_W: Array, width: int = 0, height: int = 0) -> Array:
    """Pixels (N, 2) of world points (N, 3) under the parameters."""
    X_CW = pose_of(model, theta)
    p_C = X_W @ X_CW[:3, :3].T + X_CW[:3, 3]
    cam = camera_of(model, theta, width, height)
    if model.kind == "opencv":
        return cam.project(p_C)
    uv_u = cam.project(p_C, distort=False)
    return division_distort(uv_u, (cam.cx, cam.cy), float(theta[4]))


def step_sizes(theta: Array) -> Array:
    """Central-difference steps: relative for large parameters, absolute for small ones."""
    return 1e-6 * np.maximum(np.abs(theta), 1e-2)


def jacobian(model: Model, theta: Array, X_W: Array) -> Array:
    """∂uv/∂θ (2N, p) by central differences (truncation error ~1e-12 relative at these steps)."""
    h = step_sizes(theta)
    cols = []
    for j in range(theta.size):
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h[j]
        tm[j] -= h[j]
        cols.append((project(model, tp, X_W) - project(model, tm, X_W)).ravel() / (2 * h[j]))
    return np.stack(cols, axis=1)

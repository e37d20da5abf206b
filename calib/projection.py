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

from vservo.servo.camera import PinholeCamera
from vservo.servo.se3 import exp_so3, log_so3, make_pose, skew, transform_points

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
    p_C = transform_points(X_CW, X_W)
    cam = camera_of(model, theta, width, height)
    if model.kind == "opencv":
        return cam.project(p_C)
    uv_u = cam.project(p_C, distort=False)
    return division_distort(uv_u, (cam.cx, cam.cy), float(theta[4]))


def step_sizes(theta: Array) -> Array:
    """Central-difference steps: relative for large parameters, absolute for small ones."""
    return 1e-6 * np.maximum(np.abs(theta), 1e-2)


def jacobian(model: Model, theta: Array, X_W: Array) -> Array:
    """∂uv/∂θ (2N, p): analytic for OpenCV's model, central differences for the division model."""
    if model.kind == "opencv":
        return jacobian_opencv(model, theta, X_W)
    return jacobian_numeric(model, theta, X_W)


def jacobian_numeric(model: Model, theta: Array, X_W: Array) -> Array:
    """∂uv/∂θ by central differences (truncation error ~1e-12 relative at these steps)."""
    h = step_sizes(theta)
    cols = []
    for j in range(theta.size):
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h[j]
        tm[j] -= h[j]
        cols.append((project(model, tp, X_W) - project(model, tm, X_W)).ravel() / (2 * h[j]))
    return np.stack(cols, axis=1)


def left_jacobian_so3(r: Array) -> Array:
    """J_l(r) with exp([r + δ]×) ≈ exp([J_l δ]×) exp([r]×)."""
    th = float(np.linalg.norm(r))
    K = skew(r)
    if th < 1e-8:
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return np.eye(3) + (1 - np.cos(th)) / th**2 * K + (th - np.sin(th)) / th**3 * K @ K


def jacobian_opencv(model: Model, theta: Array, X_W: Array) -> Array:
    """Chain rule through pose, perspective division, OpenCV's distortion and K (rows u0, v0, u1, …)."""
    n_int = model.n_intrinsics
    fx, fy = theta[0], theta[1]
    d = dict.fromkeys(OPENCV_TERMS, 0.0)
    d.update(zip(model.dist_terms, theta[4:n_int], strict=True))
    k1, k2, p1, p2, k3 = (d[t] for t in OPENCV_TERMS)
    r = theta[n_int : n_int + 3]
    R = exp_so3(r)
    RX = X_W @ R.T
    p_C = RX + theta[n_int + 3 : n_int + 6]
    Z = p_C[:, 2]
    x, y = p_C[:, 0] / Z, p_C[:, 1] / Z
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    dR = k1 + 2 * k2 * r2 + 3 * k3 * r2**2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    n = len(X_W)
    J = np.zeros((n, 2, theta.size))
    J[:, 0, 0], J[:, 1, 1], J[:, 0, 2], J[:, 1, 3] = xd, yd, 1.0, 1.0
    dist_cols = {
        "k1": (x * r2, y * r2), "k2": (x * r2**2, y * r2**2), "k3": (x * r2**3, y * r2**3),
        "p1": (2 * x * y, r2 + 2 * y * y), "p2": (r2 + 2 * x * x, 2 * x * y),
    }
    for j, term in enumerate(model.dist_terms):
        J[:, 0, 4 + j] = fx * dist_cols[term][0]
        J[:, 1, 4 + j] = fy * dist_cols[term][1]
    # ∂(xd, yd)/∂(x, y)
    dxx = radial + 2 * x * x * dR + 2 * p1 * y + 6 * p2 * x
    dxy = 2 * x * y * dR + 2 * p1 * x + 2 * p2 * y
    dyy = radial + 2 * y * y * dR + 6 * p1 * y + 2 * p2 * x
    D = np.stack([np.stack([fx * dxx, fx * dxy], 1), np.stack([fy * dxy, fy * dyy], 1)], 1)  # (n, 2, 2)
    # ∂(x, y)/∂p_C
    P = np.zeros((n, 2, 3))
    P[:, 0, 0] = P[:, 1, 1] = 1 / Z
    P[:, 0, 2], P[:, 1, 2] = -x / Z, -y / Z
    DP = D @ P  # (n, 2, 3) = ∂uv/∂p_C
    Jl = left_jacobian_so3(r)
    dpdr = -np.einsum("nij,jk->nik", _skew_rows(RX), Jl)  # ∂(R X)/∂r = −[R X]× J_l(r)
    J[:, :, n_int : n_int + 3] = DP @ dpdr
    J[:, :, n_int + 3 : n_int + 6] = DP
    return J.reshape(2 * n, theta.size)


def _skew_rows(v: Array) -> Array:
    """[v]× for each row of v (n, 3)."""
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return S

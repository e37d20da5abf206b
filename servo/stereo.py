"""A calibrated stereo pair as the 3-D sensor of Cervera et al. (001_fe7eab1d737ac024.txt Sec. 2.2):
the right view of an observation, triangulation of matched corners with their covariance from the pixel
noise (first-order propagation), the target pose fitted to the triangulated points, and the rig frame M
midway between the cameras that the disparity feature (001 eqs. (12)–(15)) is written in.

Frames: L is the left camera (the observation's camera C), R the right one; X_RL maps points of L into
R (p_R = R_RL p_L + t_RL). A rectified (parallel) pair has R_RL = I and t_RL = (−b, 0, 0), b > 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError
from vservo.servo.se3 import make_pose

Array = NDArray[np.float64]
PARALLEL_TOL = 1e-6  # |R_RL − I| and off-axis translation (relative to b) allowed for a parallel rig


@dataclass
class StereoView:
    """The right camera's view of the same feature points as the observation's (left) view, matched by
    tag id and corner order: pixels (N, 2), its camera model and the calibrated transform X_RL."""

    points_px: Array
    camera: PinholeCamera
    X_RL: Array


def rectified_baseline(X_RL: ArrayLike, left: PinholeCamera, right: PinholeCamera) -> float:
    """Baseline b (m) of a parallel rig with equal intrinsics (001 Sec. 2.2 assumes one); InputError
    when the pair is not one (unrectified images cannot give the disparity feature)."""
    X = np.asarray(X_RL, dtype=float)
    b = -float(X[0, 3])
    parallel = np.allclose(X[:3, :3], np.eye(3), atol=PARALLEL_TOL) and b > 0
    parallel = parallel and bool(np.all(np.abs(X[1:3, 3]) <= PARALLEL_TOL * max(b, 1e-9)))
    if not parallel:
        raise InputError("stereo: the pair is not rectified (X_RL must be a pure shift (−b, 0, 0), b > 0)")
    same = (left.fx, left.fy, left.cx, left.cy) == (right.fx, right.fy, right.cx, right.cy)
    if not same or left.has_distortion or right.has_distortion:
        raise InputError("stereo: a parallel rig needs equal, distortion-free intrinsics in both views")
    return b


def epipolar_band(uv_left: ArrayLike, width: int, height: int,
                  margin_px: float = 24.0) -> tuple[int, int, int, int]:
    """(u0, u1, v0, v1): the window of a rectified right image where the points seen at `uv_left` can
    be: the same rows (v_r = v_l), columns left of them (u_r = u_l − d, d > 0), `margin_px` around."""
    uv = np.atleast_2d(np.asarray(uv_left, dtype=float))
    v0 = int(max(np.floor(uv[:, 1].min() - margin_px), 0))
    v1 = int(min(np.ceil(uv[:, 1].max() + margin_px) + 1, height))
    u1 = int(min(np.ceil(uv[:, 0].max() + margin_px) + 1, width))
    return 0, max(u1, 1), v0, max(v1, v0 + 1)


def check_match(uv_left: ArrayLike, view: StereoView, left: PinholeCamera) -> None:
    """InputError unless every matched point of a rectified pair has a finite, positive disparity
    u_l − u_r (a point in front of the rig); unrectified pairs are checked by `triangulate`."""
    try:
        rectified_baseline(view.X_RL, left, view.camera)
    except InputError:
        return
    d = np.asarray(uv_left, dtype=float)[:, 0] - np.asarray(view.points_px, dtype=float)[:, 0]
    if not np.all(np.isfinite(d) & (d > 0)):
        raise InputError(f"stereo: a right-view match has a disparity of {float(np.min(d)):.3g} px "
                         "(must be > 0)")


def X_LM(baseline_m: float) -> Array:
    """Pose of the rig frame M (midway between the cameras, axes of L) in L."""
    return make_pose(None, [baseline_m / 2.0, 0.0, 0.0])


def _normalised(uv: Array, camera: PinholeCamera) -> tuple[Array, Array]:
    """Normalised undistorted coordinates (N, 2) and their Jacobians d(x, y)/d(u, v) (N, 2, 2): exact
    for a distortion-free camera, central differences of the undistortion otherwise."""
    xy = camera.pixels_to_normalized(uv)
    n = xy.shape[0]
    if not camera.has_distortion:
        return xy, np.broadcast_to(np.diag([1.0 / camera.fx, 1.0 / camera.fy]), (n, 2, 2)).copy()
    J = np.empty((n, 2, 2))
    h = 1e-3  # px
    for k in range(2):
        step = np.zeros(2)
        step[k] = h
        plus, minus = camera.pixels_to_normalized(uv + step), camera.pixels_to_normalized(uv - step)
        J[:, :, k] = (plus - minus) / (2 * h)
    return xy, J


def triangulate(uv_left: ArrayLike, left: PinholeCamera, uv_right: ArrayLike, right: PinholeCamera,
                X_RL: ArrayLike, noise_px: ArrayLike = (0.5, 0.5)) -> tuple[Array, Array]:
    """3-D points p_L (N, 3) in the left camera of matched pixels, and their covariances (N, 3, 3).

    Each view gives two equations linear in p (x p_z − p_x = 0 in L; (x r₃ − r₁)·p = t₁ − x t₃ in R),
    solved by least squares, p = (MᵀM)⁻¹Mᵀc. The covariance is J Σ Jᵀ with Σ = diag(σ_u², σ_v²) per
    pixel (`noise_px` = (σ_u, σ_v), the same in both views) and J = ∂p/∂(u_l, v_l, u_r, v_r), the
    derivative of the least-squares solution including its residual term: equation k alone depends on
    coordinate θ_k, so ∂p/∂θ_k = (MᵀM)⁻¹ (m_k (∂c_k − ∂m_k·p) + ∂m_k r_k), r = c − M p."""
    uv_l = np.atleast_2d(np.asarray(uv_left, dtype=float))
    uv_r = np.atleast_2d(np.asarray(uv_right, dtype=float))
    if uv_l.shape != uv_r.shape or uv_l.shape[1] != 2:
        raise InputError(f"stereo: {uv_l.shape[0]} left and {uv_r.shape[0]} right points do not match")
    X = np.asarray(X_RL, dtype=float)
    R, t = X[:3, :3], X[:3, 3]
    sigma = np.asarray(noise_px, dtype=float).reshape(2)
    xy_l, J_l = _normalised(uv_l, left)
    xy_r, J_r = _normalised(uv_r, right)
    n = uv_l.shape[0]
    P, C = np.empty((n, 3)), np.empty((n, 3, 3))
    e = np.eye(3)
    for i in range(n):
        (xl, yl), (xr, yr) = xy_l[i], xy_r[i]
        # rows m_k, right-hand sides c_k, and their derivatives by θ_k = (x_l, y_l, x_r, y_r)[k]
        m = np.array([xl * e[2] - e[0], yl * e[2] - e[1], xr * R[2] - R[0], yr * R[2] - R[1]])
        c = np.array([0.0, 0.0, t[0] - xr * t[2], t[1] - yr * t[2]])
        dm = np.array([e[2], e[2], R[2], R[2]])
        dc = np.array([0.0, 0.0, -t[2], -t[2]])
        try:
            N_inv = np.linalg.inv(m.T @ m)
        except np.linalg.LinAlgError:  # the two rays coincide (a degenerate match)
            raise InputError("stereo: the two views' rays of a point are parallel (bad match)") from None
        p = N_inv @ (m.T @ c)
        r = c - m @ p
        J_theta = np.column_stack([N_inv @ (m[k] * (dc[k] - dm[k] @ p) + dm[k] * r[k]) for k in range(4)])
        J_px = np.zeros((4, 4))  # d(x_l, y_l, x_r, y_r)/d(u_l, v_l, u_r, v_r)
        J_px[:2, :2], J_px[2:, 2:] = J_l[i], J_r[i]
        J = J_theta @ J_px
        P[i] = p
        C[i] = J @ np.diag(np.tile(sigma**2, 2)) @ J.T
    if np.any(P[:, 2] <= 0) or not np.all(np.isfinite(P)):
        raise InputError("stereo: a triangulated point is not in front of the left camera (bad match)")
    return P, C


def fit_pose(points_T: ArrayLike, p_C: ArrayLike) -> Array:
    """X_CT minimising Σ‖X_CT p_T − p_C‖² (rigid, no scale): centroids and the SVD of the cross
    covariance, with the reflection guard (Arun, Huang & Blostein 1987)."""
    A = np.atleast_2d(np.asarray(points_T, dtype=float))
    B = np.atleast_2d(np.asarray(p_C, dtype=float))
    a, b = A.mean(axis=0), B.mean(axis=0)
    U, _, Vt = np.linalg.svd((A - a).T @ (B - b))
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0)])
    R = Vt.T @ D @ U.T
    return make_pose(R, b - R @ a)

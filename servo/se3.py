"""Rigid transforms as 4x4 homogeneous matrices, rotations as θu (axis times angle) vectors.

Monogram notation (docs/architecture.md): `X_AB` is the pose of frame B in frame A, so
`X_AC = X_AB @ X_BC` and `p_A = X_AB @ p_B`. Twists are ordered (v, ω).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

_EPS = 1e-12


def skew(w: ArrayLike) -> Array:
    """[w]× such that skew(w) @ p == cross(w, p)."""
    x, y, z = np.asarray(w, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def exp_so3(theta_u: ArrayLike) -> Array:
    """Rotation matrix R = exp([θu]×) (Rodrigues)."""
    theta_u = np.asarray(theta_u, dtype=float)
    theta = float(np.linalg.norm(theta_u))
    K = skew(theta_u)
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + (np.sin(theta) / theta) * K + ((1.0 - np.cos(theta)) / theta**2) * K @ K


def log_so3(R: ArrayLike) -> Array:
    """θu with θ in [0, π] such that exp_so3(θu) == R. At θ = π the sign of u is chosen with u's
    largest component positive."""
    R = np.asarray(R, dtype=float)
    cos_theta = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos_theta))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-6:
        return 0.5 * w
    if np.pi - theta > 1e-4:
        return theta / (2.0 * np.sin(theta)) * w
    # near π: sym(R) = cosθ I + (1 − cosθ) uuᵀ; take the best-conditioned column of (sym(R) + I)/2
    B = ((R + R.T) / 2.0 + np.eye(3)) / 2.0
    k = int(np.argmax(np.diag(B)))
    u = B[:, k] / np.sqrt(max(B[k, k], _EPS))
    # resolve the sign with the antisymmetric part when it carries information
    if np.dot(u, w) < 0:
        u = -u
    if abs(np.dot(u, w)) < 1e-9 and u[np.argmax(np.abs(u))] < 0:
        u = -u
    return theta * u / np.linalg.norm(u)


def make_pose(R: ArrayLike | None = None, p: ArrayLike | None = None) -> Array:
    """4x4 pose from a rotation matrix and a translation."""
    X = np.eye(4)
    if R is not None:
        X[:3, :3] = np.asarray(R, dtype=float)
    if p is not None:
        X[:3, 3] = np.asarray(p, dtype=float)
    return X


def pose_from_rotvec(p: ArrayLike, theta_u: ArrayLike) -> Array:
    """Pose from translation and θu rotation vector (UR's pose format is (p, θu))."""
    return make_pose(exp_so3(theta_u), p)


def pose_to_rotvec(X: ArrayLike) -> tuple[Array, Array]:
    """(p, θu) of a pose."""
    X = np.asarray(X, dtype=float)
    return X[:3, 3].copy(), log_so3(X[:3, :3])


def ur_pose_to_matrix(pose6: ArrayLike) -> Array:
    """UR's 6-vector [x, y, z, rx, ry, rz] (m, rotation vector in rad) to a 4x4 pose."""
    pose6 = np.asarray(pose6, dtype=float)
    return pose_from_rotvec(pose6[:3], pose6[3:])


def matrix_to_ur_pose(X: ArrayLike) -> Array:
    """4x4 pose to UR's 6-vector [x, y, z, rx, ry, rz]."""
    p, r = pose_to_rotvec(X)
    return np.concatenate([p, r])


def inv(X: ArrayLike) -> Array:
    """Inverse of a rigid transform."""
    X = np.asarray(X, dtype=float)
    R, p = X[:3, :3], X[:3, 3]
    return make_pose(R.T, -R.T @ p)


def transform_points(X_AB: ArrayLike, p_B: ArrayLike) -> Array:
    """Points (N, 3) in B expressed in A."""
    X_AB = np.asarray(X_AB, dtype=float)
    p_B = np.atleast_2d(np.asarray(p_B, dtype=float))
    return p_B @ X_AB[:3, :3].T + X_AB[:3, 3]


def adjoint(X_AB: ArrayLike) -> Array:
    """6x6 adjoint mapping a twist (v, ω) expressed in B at B's origin to the same rigid-body
    motion expressed in A at A's origin: V_A = adjoint(X_AB) @ V_B."""
    X_AB = np.asarray(X_AB, dtype=float)
    R, p = X_AB[:3, :3], X_AB[:3, 3]
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[:3, 3:] = skew(p) @ R
    Ad[3:, 3:] = R
    return Ad


def rotate_twist(R_AB: ArrayLike, V_B: ArrayLike) -> Array:
    """Re-express a twist's components in A without moving its reference point (what speedL wants
    for a tool twist given in the tool frame: base-frame axes, TCP reference point)."""
    R_AB = np.asarray(R_AB, dtype=float)
    V_B = np.asarray(V_B, dtype=float)
    return np.concatenate([R_AB @ V_B[:3], R_AB @ V_B[3:]])


def exp_se3(V: ArrayLike, dt: float = 1.0) -> Array:
    """Pose reached after applying the body twist V = (v, ω) for dt: X_new = X_old @ exp_se3(V, dt)."""
    V = np.asarray(V, dtype=float) * dt
    v, w = V[:3], V[3:]
    theta = float(np.linalg.norm(w))
    R = exp_so3(w)
    K = skew(w)
    if theta < 1e-8:
        Vm = np.eye(3) + 0.5 * K + K @ K / 6.0
    else:
        Vm = (
            np.eye(3)
            + ((1.0 - np.cos(theta)) / theta**2) * K
            + ((theta - np.sin(theta)) / theta**3) * K @ K
        )
    return make_pose(R, Vm @ v)


def log_se3(X: ArrayLike) -> Array:
    """Body twist V (v, ω) with exp_se3(V) == X."""
    X = np.asarray(X, dtype=float)
    w = log_so3(X[:3, :3])
    theta = float(np.linalg.norm(w))
    K = skew(w)
    if theta < 1e-8:
        Vinv = np.eye(3) - 0.5 * K + K @ K / 12.0
    else:
        Vinv = (
            np.eye(3)
            - 0.5 * K
            + (1.0 / theta**2) * (1.0 - (theta * np.sin(theta)) / (2.0 * (1.0 - np.cos(theta)))) * K @ K
        )
    return np.concatenate([Vinv @ X[:3, 3], w])


def rotation_angle(R: ArrayLike) -> float:
    """θ ∈ [0, π] of a rotation matrix, |log_so3(R)|: θ = atan2(|w|, tr R − 1) with w the vee of
    R − Rᵀ (|w| = 2 sin θ, tr R − 1 = 2 cos θ), accurate at every angle (arccos of the trace alone
    loses half the digits near 0 and π)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(R, dtype=float).tolist()
    return math.atan2(math.hypot(r21 - r12, r02 - r20, r10 - r01), r00 + r11 + r22 - 1.0)


def pose_distance(X_A: ArrayLike, X_B: ArrayLike) -> tuple[float, float]:
    """(translation distance in m, rotation angle in rad) between two poses: |p_B − p_A| (what
    X_A⁻¹ X_B's translation R_Aᵀ(p_B − p_A) measures) and the angle of R_Aᵀ R_B."""
    X_A, X_B = np.asarray(X_A, dtype=float), np.asarray(X_B, dtype=float)
    (xa, ya, za), (xb, yb, zb) = X_A[:3, 3].tolist(), X_B[:3, 3].tolist()
    return math.hypot(xb - xa, yb - ya, zb - za), rotation_angle(X_A[:3, :3].T @ X_B[:3, :3])

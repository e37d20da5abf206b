"""Linear calibration: the direct linear transform (Abdel-Aziz & Karara), the "Linear" column of the
source's Table III (000_95bdf1f8cc59db75.txt, Table III; method in docs/facts/calibration-notes.md)."""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from vservo.calib.lattice import Lattice
from vservo.calib.projection import Model, pack
from vservo.calib.result import IntrinsicsResult, make_result
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError
from vservo.servo.se3 import make_pose

Array = NDArray[np.float64]

PINHOLE = Model("opencv", ())


def normalising_transform(x: Array) -> Array:
    """Hartley normalisation: centroid to the origin, RMS distance √d (d = dimension)."""
    d = x.shape[1]
    c = x.mean(axis=0)
    rms = np.sqrt(np.mean(np.sum((x - c) ** 2, axis=1)))
    s = np.sqrt(d) / rms
    T = np.eye(d + 1)
    T[:d, :d] *= s
    T[:d, d] = -s * c
    return T


def homogeneous(x: Array) -> Array:
    return np.hstack([x, np.ones((len(x), 1))])


def check_non_coplanar(X_W: Array, min_points: int = 6) -> None:
    """Raises InputError when the points cannot determine a 3×4 projection."""
    if len(X_W) < min_points:
        raise InputError(f"need at least {min_points} lattice points, got {len(X_W)}")
    s = np.linalg.svd(X_W - X_W.mean(axis=0), compute_uv=False)
    if s[2] < 1e-6 * s[0]:
        raise InputError("lattice points are coplanar: a linear calibration needs a 3-D lattice")


def dlt_rows(Xn: Array, un: Array) -> Array:
    """Rows [X̃ᵀ, 0ᵀ, −ũX̃ᵀ] and [0ᵀ, X̃ᵀ, −ṽX̃ᵀ] per point (calibration-notes, DLT)."""
    Xh = homogeneous(Xn)
    z = np.zeros_like(Xh)
    r1 = np.hstack([Xh, z, -un[:, :1] * Xh])
    r2 = np.hstack([z, Xh, -un[:, 1:2] * Xh])
    return np.vstack([r1, r2])


def solve_dlt(X_W: Array, uv: Array) -> Array:
    """P (3, 4) with uv ∝ P [X; 1], least squares in Hartley-normalised coordinates."""
    check_non_coplanar(X_W)
    Tw, Tq = normalising_transform(X_W), normalising_transform(uv)
    Xn = (homogeneous(X_W) @ Tw.T)[:, :3]
    un = (homogeneous(uv) @ Tq.T)[:, :2]
    _, _, Vt = np.linalg.svd(dlt_rows(Xn, un), full_matrices=False)
    Pn = Vt[-1].reshape(3, 4)
    return np.linalg.inv(Tq) @ Pn @ Tw  # P = Tq⁻¹ P̃ Tw


def decompose(P: Array) -> tuple[Array, Array]:
    """(K with K₃₃ = 1 and positive diagonal, X_CW) from P = K [R | t] (RQ decomposition)."""
    M = P[:, :3]
    if np.linalg.det(M) < 0:  # a projection and its negative are the same; keep det R > 0
        P = -P
        M = -M
    K, R = scipy.linalg.rq(M)
    S = np.diag(np.sign(np.diag(K)))
    K, R = K @ S, S @ R
    t = np.linalg.solve(K, P[:, 3])
    K = K / K[2, 2]
    return K, make_pose(R, t)


def camera_from_K(K: Array, width: int, height: int) -> PinholeCamera:
    """Zero-skew camera of K (the skew a linear method estimates is dropped)."""
    return PinholeCamera(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), width, height)


def calibrate_dlt(lattice: Lattice) -> IntrinsicsResult:
    """The linear method: DLT, then RQ; no distortion."""
    P = solve_dlt(lattice.X_W, lattice.uv)
    K, X_CW = decompose(P)
    theta = pack(PINHOLE, camera_from_K(K, lattice.width, lattice.height), X_CW)
    return make_result("linear", PINHOLE, theta, lattice, skew=float(K[0, 1]))

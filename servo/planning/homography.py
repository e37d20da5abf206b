"""Scaled Euclidean reconstruction from two views of a planar target (002_26c9a03aa09f40ed.txt §IV-A):
the projective homography G between the desired and the current image (eq. (15) with β = 0), the
Euclidean homography H = Â⁻¹ G Â (eq. (17)), its decomposition H = Rᵀ − Rᵀ t_d n*ᵀ (eq. (18)) and the
depth ratios ρ = Z/d* (eq. (19)).

Frames: R = R_DC (current camera in the desired one), t_d = t_DC / d*, n* the unit normal of the target
plane in D with n*ᵀ P = d* for its points, so that m_C ∝ H m_D for normalised points m."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.servo.errors import InputError
from vservo.servo.se3 import skew

Array = NDArray[np.float64]


def homogeneous(xy: ArrayLike) -> Array:
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    return np.hstack([xy, np.ones((xy.shape[0], 1))])


def _normaliser(p: Array) -> Array:
    c = p.mean(axis=0)
    s = np.sqrt(2.0) / max(float(np.mean(np.linalg.norm(p - c, axis=1))), 1e-12)
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def estimate_homography(p_from: ArrayLike, p_to: ArrayLike, planar_tol: float = 1e-3) -> Array:
    """G with p_to ∝ G p_from (N ≥ 4 points, pixels or normalised), by the normalised linear (DLT)
    algorithm. Raises InputError when the points do not fit one homography (a non-planar target):
    the relative algebraic residual must stay below `planar_tol`."""
    a, b = np.atleast_2d(np.asarray(p_from, dtype=float)), np.atleast_2d(np.asarray(p_to, dtype=float))
    if a.shape != b.shape or a.shape[0] < 4 or a.shape[1] != 2:
        raise InputError("a homography needs at least 4 matched points in both images")
    Ta, Tb = _normaliser(a), _normaliser(b)
    ha, hb = homogeneous(a) @ Ta.T, homogeneous(b) @ Tb.T
    rows = []
    for (x, y, w), (u, v, z) in zip(ha, hb, strict=True):
        rows.append([0, 0, 0, -z * x, -z * y, -z * w, v * x, v * y, v * w])
        rows.append([z * x, z * y, z * w, 0, 0, 0, -u * x, -u * y, -u * w])
    _, sv, Vt = np.linalg.svd(np.asarray(rows))
    if a.shape[0] > 4 and sv[-1] > planar_tol * sv[0]:
        raise InputError("the target points do not fit one homography: unknown-target planning needs "
                         "a planar target (002 eq. (15) with β = 0)")
    G = np.linalg.inv(Tb) @ Vt[-1].reshape(3, 3) @ Ta
    return G / np.cbrt(np.linalg.det(G))


def decompose(H: ArrayLike, m_star: ArrayLike, m_now: ArrayLike) -> tuple[Array, Array, Array]:
    """(R, t_d, n*) of a Euclidean homography with m_now ∝ H m_star (eq. (18)).

    Of the four algebraic solutions of H = R' + t' nᵀ (Faugeras & Lustman [5], in the SVD form), the
    ones that put every point in front of both cameras remain; of those, the plane whose normal is
    nearest the desired optical axis (a taught desired view faces the target)."""
    H = np.asarray(H, dtype=float)
    ms, mn = homogeneous(np.asarray(m_star)[:, :2]), homogeneous(np.asarray(m_now)[:, :2])
    H = H / np.linalg.svd(H, compute_uv=False)[1]
    if np.any(np.einsum("ni,ij,nj->n", mn, H, ms) < 0):  # positive depth: m_nowᵀ H m_star > 0
        H = -H
    _, s2, Vt = np.linalg.svd(H.T @ H)
    V = Vt.T
    if np.linalg.det(V) < 0:
        V = -V
    s1, s3 = s2[0], s2[2]
    if s1 - s3 < 1e-12:  # a pure rotation: no translation, any plane
        R_prime = H / np.cbrt(np.linalg.det(H))
        return R_prime.T, np.zeros(3), np.array([0.0, 0.0, 1.0])
    v1, v2, v3 = V[:, 0], V[:, 1], V[:, 2]
    a, c = np.sqrt(max(1.0 - s3, 0.0)), np.sqrt(max(s1 - 1.0, 0.0))
    candidates = []
    for u in ((a * v1 + c * v3) / np.sqrt(s1 - s3), (a * v1 - c * v3) / np.sqrt(s1 - s3)):
        U = np.column_stack([v2, u, skew(v2) @ u])
        W = np.column_stack([H @ v2, H @ u, skew(H @ v2) @ (H @ u)])
        R_prime = W @ U.T
        n = skew(v2) @ u
        t_prime = (H - R_prime) @ n
        candidates += [(R_prime, t_prime, n), (R_prime, -t_prime, -n)]
    valid = []
    for R_prime, t_prime, n in candidates:
        if np.all(ms @ n > 0):  # n*ᵀ m_star = d*/Z_star > 0: points in front of D
            valid.append((R_prime, t_prime, n))
    if not valid:
        raise InputError("homography decomposition: no solution puts the target in front of the camera")
    R_prime, t_prime, n = max(valid, key=lambda s: abs(s[2][2]))
    R = R_prime.T
    return R, -R @ t_prime, n


def depth_ratios(R: ArrayLike, t_d: ArrayLike, n: ArrayLike, m_now: ArrayLike) -> Array:
    """ρ = Z/d* of each point on the plane in the current camera, 002 eq. (19) (first case):
    ρ = (1 − n*ᵀ t_d) / (n*ᵀ R m)."""
    m = homogeneous(np.asarray(m_now)[:, :2])
    R, n = np.asarray(R, dtype=float), np.asarray(n, dtype=float)
    return (1.0 - float(n @ np.asarray(t_d, dtype=float))) / (m @ R.T @ n)


def image_of(R: ArrayLike, t_d: ArrayLike, n: ArrayLike, K: ArrayLike, p_star: ArrayLike) -> Array:
    """Pixels (N, 2) of the plane's points for the partial pose (R, t_d): μ p = G p* with
    G = Â (Rᵀ − Rᵀ t_d n*ᵀ) Â⁻¹. 002 eqs. (22)–(24) (β = 0: every point on the plane)."""
    R, K = np.asarray(R, dtype=float), np.asarray(K, dtype=float)
    H = R.T - np.outer(R.T @ np.asarray(t_d, dtype=float), np.asarray(n, dtype=float))
    G = K @ H @ np.linalg.inv(K)
    p = homogeneous(p_star) @ G.T
    return p[:, :2] / p[:, 2:3]

"""Scaled Euclidean reconstruction from two views of a planar target (002_26c9a03aa09f40ed.txt §IV-A):
the projective homography G between the desired and the current image (eq. (15) with β = 0), the
Euclidean homography H = Â⁻¹ G Â (eq. (17)), its decomposition H = Rᵀ − Rᵀ t_d n*ᵀ (eq. (18)) and the
depth ratios ρ = Z/d* (eq. (19)).

Frames: R = R_DC (current camera in the desired one), t_d = t_DC / d*, n* the unit normal of the target
plane in D with n*ᵀ P = d* for its points, so that m_C ∝ H m_D for normalised points m."""

from __future__ import annotations

import itertools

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


def _pairs(p_from: ArrayLike, p_to: ArrayLike, least: int, what: str) -> tuple[Array, Array]:
    a, b = np.atleast_2d(np.asarray(p_from, dtype=float)), np.atleast_2d(np.asarray(p_to, dtype=float))
    if a.shape != b.shape or a.shape[0] < least or a.shape[1] != 2:
        raise InputError(f"{what} needs at least {least} matched points in both images")
    return a, b


def _dlt(a: Array, b: Array) -> tuple[Array, float]:
    """G with b ∝ G a by the normalised DLT, and the relative algebraic residual σ_min/σ_max."""
    Ta, Tb = _normaliser(a), _normaliser(b)
    ha, hb = homogeneous(a) @ Ta.T, homogeneous(b) @ Tb.T
    rows = []
    for (x, y, w), (u, v, z) in zip(ha, hb, strict=True):
        rows.append([0, 0, 0, -z * x, -z * y, -z * w, v * x, v * y, v * w])
        rows.append([z * x, z * y, z * w, 0, 0, 0, -u * x, -u * y, -u * w])
    _, sv, Vt = np.linalg.svd(np.asarray(rows))
    G = np.linalg.inv(Tb) @ Vt[-1].reshape(3, 3) @ Ta
    return G / np.cbrt(np.linalg.det(G)), float(sv[-1] / sv[0]) if a.shape[0] > 4 else 0.0


def fits_one_homography(p_from: ArrayLike, p_to: ArrayLike, planar_tol: float = 1e-3) -> bool:
    """The points fit one homography (a planar target, or any four points): the relative algebraic
    residual of the DLT stays below `planar_tol`."""
    return _dlt(*_pairs(p_from, p_to, 4, "a homography"))[1] <= planar_tol


def estimate_homography(p_from: ArrayLike, p_to: ArrayLike, planar_tol: float = 1e-3) -> Array:
    """G with p_to ∝ G p_from (N ≥ 4 points, pixels or normalised), by the normalised linear (DLT)
    algorithm. Raises InputError when the points do not fit one homography (a non-planar target):
    the relative algebraic residual must stay below `planar_tol`."""
    G, residual = _dlt(*_pairs(p_from, p_to, 4, "a homography"))
    if residual > planar_tol:
        raise InputError("the target points do not fit one homography (002 eq. (15) with β = 0): a "
                         "non-planar target needs the reference plane of three points (off_plane_pose)")
    return G


def fundamental_matrix(m_from: ArrayLike, m_to: ArrayLike) -> Array:
    """F with m_toᵀ F m_from = 0 and rank 2, from N ≥ 8 matched points by the normalised eight-point
    algorithm (Hartley & Zisserman, Alg. 11.1)."""
    a, b = _pairs(m_from, m_to, 8, "the fundamental matrix")
    Ta, Tb = _normaliser(a), _normaliser(b)
    ha, hb = homogeneous(a) @ Ta.T, homogeneous(b) @ Tb.T
    rows = np.einsum("ni,nj->nij", hb, ha).reshape(-1, 9)  # x'_i x_j: m_toᵀ F m_from = F : (x' xᵀ)
    _, sv, Vt = np.linalg.svd(rows)
    if a.shape[0] > 8 and sv[-2] < 1e-9 * sv[0]:
        raise InputError("the fundamental matrix is not determined: the points are on one plane or a "
                         "critical surface with both camera centres")
    U, s, Vt2 = np.linalg.svd(Vt[-1].reshape(3, 3))
    F = U @ np.diag([s[0], s[1], 0.0]) @ Vt2
    return Tb.T @ F @ Ta


def plane_homography(F: ArrayLike, m_from: ArrayLike, m_to: ArrayLike) -> Array:
    """The homography of the plane through three points, m_to ∝ H m_from on it, from F and their
    matches (Hartley & Zisserman, Result 13.6): H = A − e' (M⁻¹ b)ᵀ, A = [e']ₓ F, e' the epipole in
    the second image, M the three points' rows, b_i = (x'_i × A x_i)·(x'_i × e') / ‖x'_i × e'‖²."""
    F = np.asarray(F, dtype=float)
    x, xp = homogeneous(np.asarray(m_from)[:3, :2]), homogeneous(np.asarray(m_to)[:3, :2])
    e = epipole(F)
    A = skew(e) @ F
    cross = np.cross(xp, e)
    b = np.einsum("ni,ni->n", np.cross(xp, x @ A.T), cross) / np.einsum("ni,ni->n", cross, cross)
    return A - np.outer(e, np.linalg.solve(x, b))


def epipole(F: ArrayLike) -> Array:
    """e' with Fᵀ e' = 0: the image of the first camera's centre in the second (unit, homogeneous)."""
    return np.linalg.svd(np.asarray(F, dtype=float))[0][:, 2]


def reference_points(m_star: ArrayLike) -> Array:
    """Indices of the three points spanning the largest triangle in the desired image: the reference
    plane Π of a non-planar target (002 §IV-A, eq. (16)), the best-conditioned one."""
    m = np.asarray(m_star, dtype=float)[:, :2]
    best, pick = -1.0, (0, 1, 2)
    for i, j, k in itertools.combinations(range(len(m)), 3):
        (a, b), (c, d) = m[j] - m[i], m[k] - m[i]
        area = abs(float(a * d - b * c))
        if area > best:
            best, pick = area, (i, j, k)
    return np.array(pick)


def off_plane_pose(m_star: ArrayLike, m_now: ArrayLike) -> tuple[Array, Array, Array, Array, Array]:
    """(R, t_d, n*, c, reference) of a non-planar target from N ≥ 8 matched normalised points: the
    homography of the plane Π through the three `reference` points (reference_points), decomposed as
    eq. (18) (t_d = t/d*, d* the distance of Π from D), and each point's parallax c_j = d(M_j, Π)/Z*_j
    of eqs. (24)–(25), the least-squares solution of μ m_j = H m*_j + c_j Rᵀ t_d in the current view
    (the sign comes with it). Of the decompositions, the one whose translation points at the epipole."""
    ms, mn = _pairs(m_star, m_now, 8, "a non-planar target")
    ref = reference_points(ms)
    F = fundamental_matrix(ms, mn)
    H = plane_homography(F, ms[ref], mn[ref])
    e = epipole(F)
    candidates = decompositions(H, ms[ref], mn[ref])

    def along_epipole(sol: tuple[Array, Array, Array]) -> float:
        a = sol[0].T @ sol[1]
        return abs(float(a @ e)) / max(float(np.linalg.norm(a)), 1e-300)

    R, t_d, n = max(candidates, key=along_epipole)
    a = R.T @ t_d
    Hm = homogeneous(ms) @ (R.T - np.outer(a, n)).T
    hn = homogeneous(mn)
    across = np.cross(a, hn)
    c = -np.einsum("ni,ni->n", np.cross(Hm, hn), across) / np.einsum("ni,ni->n", across, across)
    c[ref] = 0.0  # on Π by definition
    return R, t_d, n, c, ref


def points_at(R: ArrayLike, t_d: ArrayLike, n: ArrayLike, m_star: ArrayLike,
              c: ArrayLike) -> tuple[Array, Array]:
    """(normalised points (N, 2), ρ = Z/d* (N,)) of the target for the partial pose (R, t_d), eqs.
    (22)–(24) in normalised coordinates: μ m = H m* + c Rᵀ t_d with H = Rᵀ − Rᵀ t_d n*ᵀ, μ = Z/Z*, and
    Z*/d* = 1/(n*ᵀ m* − c) (c = d(M, Π)/Z*, zero on Π)."""
    R, t_d, n, c = (np.asarray(v, dtype=float) for v in (R, t_d, n, c))
    ms = homogeneous(np.asarray(m_star)[:, :2])
    a = R.T @ t_d
    v = ms @ (R.T - np.outer(a, n)).T + np.outer(c, a)
    return v[:, :2] / v[:, 2:3], v[:, 2] / (ms @ n - c)


def decompose(H: ArrayLike, m_star: ArrayLike, m_now: ArrayLike) -> tuple[Array, Array, Array]:
    """(R, t_d, n*) of a Euclidean homography with m_now ∝ H m_star (eq. (18)): of `decompositions`, the
    plane whose normal is nearest the desired optical axis (a taught desired view faces the target)."""
    return max(decompositions(H, m_star, m_now), key=lambda s: abs(s[2][2]))


def decompositions(H: ArrayLike, m_star: ArrayLike, m_now: ArrayLike) -> list[tuple[Array, Array, Array]]:
    """The solutions (R, t_d, n*) of H = Rᵀ − Rᵀ t_d n*ᵀ (eq. (18)) that put every point in front of
    both cameras: of the four algebraic solutions of H = R' + t' nᵀ (Faugeras & Lustman [5], in the SVD
    form), those with n*ᵀ m* > 0 at every point (m_now ∝ H m_star)."""
    Hn: Array = np.asarray(H, dtype=float)
    ms, mn = homogeneous(np.asarray(m_star)[:, :2]), homogeneous(np.asarray(m_now)[:, :2])
    Hn = Hn / np.linalg.svd(Hn, compute_uv=False)[1]
    if np.any(np.einsum("ni,ij,nj->n", mn, Hn, ms) < 0):  # positive depth: m_nowᵀ H m_star > 0
        Hn = -Hn
    _, s2, Vt = np.linalg.svd(Hn.T @ Hn)
    V = Vt.T
    if np.linalg.det(V) < 0:
        V = -V
    s1, s3 = s2[0], s2[2]
    if s1 - s3 < 1e-12:  # a pure rotation: no translation, any plane
        R_prime = Hn / np.cbrt(np.linalg.det(Hn))
        return [(R_prime.T, np.zeros(3), np.array([0.0, 0.0, 1.0]))]
    v1, v2, v3 = V[:, 0], V[:, 1], V[:, 2]
    a, c = np.sqrt(max(1.0 - s3, 0.0)), np.sqrt(max(s1 - 1.0, 0.0))
    candidates = []
    for u in ((a * v1 + c * v3) / np.sqrt(s1 - s3), (a * v1 - c * v3) / np.sqrt(s1 - s3)):
        U = np.column_stack([v2, u, skew(v2) @ u])
        W = np.column_stack([Hn @ v2, Hn @ u, skew(Hn @ v2) @ (Hn @ u)])
        R_prime = W @ U.T
        n = skew(v2) @ u
        t_prime = (Hn - R_prime) @ n
        candidates += [(R_prime, t_prime, n), (R_prime, -t_prime, -n)]
    valid = []
    for R_prime, t_prime, n in candidates:
        if np.all(ms @ n > 0):  # n*ᵀ m_star = d*/Z_star > 0: points in front of D
            valid.append((R_prime, t_prime, n))
    if not valid:
        raise InputError("homography decomposition: no solution puts the target in front of the camera")
    return [(R_prime.T, -R_prime.T @ t_prime, n) for R_prime, t_prime, n in valid]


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

"""Visual features and their interaction matrices (ṡ = L V_C for a static target, V_C = (v, ω) in C).

Point features follow 001_fe7eab1d737ac024.txt eq. (2) (= 000_95bdf1f8cc59db75.txt eq. (2) in OpenCV's
camera frame, z forward); pixel versions multiply by the intrinsic block of A (001 eq. (3)). Segment angle
θ_ij and σ = √area are the partitioned scheme's features (000 eq. (11)); 2D+depth, disparity, 3-D points
and the pose in F_p are Cervera's (001 eqs. (4)–(6), (12)–(16), (21)–(25)).
"""

from __future__ import annotations

import math
import typing
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.servo.camera import PinholeCamera
from vservo.servo.se3 import inv, log_so3

Array = NDArray[np.float64]
InteractionAt = Literal["current", "desired", "mean"]
INTERACTION_AT: tuple[str, ...] = ("current", "desired", "mean")
_TWO_PI = 2 * math.pi


def point_interaction(xy: ArrayLike, Z: ArrayLike, scale: tuple[float, float] = (1.0, 1.0)) -> Array:
    """Stacked (2N, 6) interaction matrix of normalised image points xy (N, 2) at depths Z (N,), rows
    of x and y multiplied by `scale` (1 for normalised coordinates).
    001_fe7eab1d737ac024.txt eq. (2) with A = I. Built on Python floats, row by row: for a tag's few
    points that is cheaper than a dozen numpy column operations, with the same IEEE operations."""
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    n = xy.shape[0]
    Z = np.asarray(Z, dtype=float)
    if Z.shape != (n,):
        Z = np.broadcast_to(Z, (n,))
    sx, sy = float(scale[0]), float(scale[1])
    rows: list[list[float]] = []
    for (x, y), z in zip(xy.tolist(), Z.tolist(), strict=True):
        iz = 1.0 / z if z != 0.0 else math.copysign(math.inf, z)  # as numpy's 1/0
        xy_, zero = x * y, 0.0 * x  # 0·x, not 0: the SVD's last bits depend on the sign of a zero
        rows.append([-iz * sx, zero * sx, x * iz * sx, xy_ * sx, -(1 + x * x) * sx, y * sx])
        rows.append([zero * sy, -iz * sy, y * iz * sy, (1 + y * y) * sy, -xy_ * sy, -x * sy])
    return np.array(rows, dtype=float).reshape(-1, 6)


def point_interaction_px(xy: ArrayLike, Z: ArrayLike, camera: PinholeCamera) -> Array:
    """(2N, 6) interaction matrix of pixel coordinates: the intrinsic block of A times eq. (2).
    001_fe7eab1d737ac024.txt eqs. (2)–(3) (no skew: α_uv = 0)."""
    return point_interaction(xy, Z, (camera.fx, camera.fy))


def interaction_at(L_current: Array | None, L_desired: Array | None, at: str) -> Array:
    """The interaction matrix used by the law: at the current or desired features, or their mean (only
    the one(s) `at` needs must be given)."""
    if at not in INTERACTION_AT:
        raise ValueError(f"interaction must be one of {INTERACTION_AT}, got {at!r}")
    needed = {"current": (L_current,), "desired": (L_desired,), "mean": (L_current, L_desired)}[at]
    if any(L is None for L in needed):
        raise ValueError(f"the interaction at {at!r} needs its features' matrices")
    if at == "current":
        return typing.cast(Array, L_current)
    if at == "desired":
        return typing.cast(Array, L_desired)
    return 0.5 * (typing.cast(Array, L_current) + typing.cast(Array, L_desired))


def ideal_pixels(points_px: ArrayLike, camera: PinholeCamera) -> tuple[Array, Array]:
    """(normalised undistorted xy, ideal pixels K·xy) of measured (distorted) pixels."""
    xy = camera.pixels_to_normalized(points_px)
    return xy, camera.normalized_to_pixels(xy, distort=False)


# --- partitioned-IBVS features, 000_95bdf1f8cc59db75.txt Sec. V -------------------------------------


def longest_segment(points: ArrayLike) -> tuple[int, int]:
    """Indices (i, j), i < j, of the longest segment between feature points (000 Sec. V)."""
    P = np.asarray(points, dtype=float).reshape(-1, 2).tolist()  # a handful of points: Python floats
    best, pair = -1.0, (0, 1)
    for i, (ui, vi) in enumerate(P):
        for j in range(i + 1, len(P)):
            du, dv = ui - P[j][0], vi - P[j][1]
            d2 = du * du + dv * dv
            if d2 > best:  # the first of equal lengths, in (i, j) row order
                best, pair = d2, (i, j)
    return pair


def _segment(points: ArrayLike, pair: tuple[int, int]) -> tuple[float, float]:
    """(du, dv) of the directed segment i→j, as Python floats (a tag's handful of points)."""
    P = np.asarray(points, dtype=float)
    (ui, vi), (uj, vj) = P[pair[0]].tolist(), P[pair[1]].tolist()
    return uj - ui, vj - vi


def segment_length(points: ArrayLike, pair: tuple[int, int]) -> float:
    du, dv = _segment(points, pair)
    return math.sqrt(du * du + dv * dv)


# Python's float % is np.mod (fmod, then the divisor's sign), so the angle folds below give numpy's numbers
def segment_angle(points: ArrayLike, pair: tuple[int, int]) -> float:
    """θ_ij ∈ [0, 2π): angle from the u axis to the directed segment i→j (000 Fig. 5). With v pointing
    down, θ grows clockwise on the screen; a camera rotation ω_z about its optical axis gives θ̇ = −ω_z.
    (np.arctan2, not math.atan2: they differ in the last bit, and an error of exactly ±π is folded
    by that bit.)"""
    du, dv = _segment(points, pair)
    return float(np.arctan2(dv, du)) % _TWO_PI


def wrap_angle(a: float, direction: str = "shortest") -> float:
    """An angle error folded into (−π, π] ("shortest"), [0, 2π) ("positive") or (−2π, 0] ("negative")."""
    a = float(a)
    if direction == "shortest":
        return math.pi - (math.pi - a) % _TWO_PI
    if direction == "positive":
        return a % _TWO_PI
    if direction == "negative":
        return -((-a) % _TWO_PI)
    raise ValueError(f"rotation direction must be shortest, positive or negative, got {direction!r}")


def _turn(a: tuple[float, float], b: tuple[float, float], c: tuple[float, float]) -> float:
    """z of (b − a) × (c − a): positive for a counter-clockwise turn."""
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def convex_hull(points: ArrayLike) -> Array:
    """Vertices (M, 2) of the convex hull, counter-clockwise in (u, v) (Andrew's monotone chain), on
    Python floats: a tag's handful of points costs less than numpy's per-call overhead."""
    P = sorted(set(map(tuple, np.asarray(points, dtype=float).reshape(-1, 2).tolist())))
    if len(P) < 3:
        return np.array(P, dtype=float).reshape(-1, 2)

    def half(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for p in seq:
            while len(out) >= 2 and _turn(out[-2], out[-1], p) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(P), half(P[::-1])
    return np.array(lower[:-1] + upper[:-1])


def polygon_area(vertices: ArrayLike) -> float:
    """Unsigned area of a simple polygon (shoelace)."""
    V = np.asarray(vertices, dtype=float)
    if V.shape[0] < 3:
        return 0.0
    x, y = V[:, 0], V[:, 1]
    nxt = np.concatenate([V[1:], V[:1]])  # the next vertex of each (np.roll(V, -1, axis=0))
    return 0.5 * abs(float(np.dot(x, nxt[:, 1]) - np.dot(y, nxt[:, 0])))


def sqrt_area(points: ArrayLike) -> float:
    """σ = √area of the polygon the feature points span (their convex hull). 000 eq. (11)."""
    return float(np.sqrt(polygon_area(convex_hull(points))))


# --- Cervera's 3-D features, 001_fe7eab1d737ac024.txt Sec. 2–3 ---------------------------------------


def points_3d(xy: ArrayLike, Z: ArrayLike) -> Array:
    """p_i = Z_i (x_i, y_i, 1): 3-D points (N, 3) in C from normalised coordinates and depth."""
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    p = np.empty((xy.shape[0], 3))
    p[:, 2] = Z  # broadcasts a scalar depth
    p[:, :2] = xy * p[:, 2:]
    return p


def linear_point_interaction(A: ArrayLike, p_C: ArrayLike) -> Array:
    """(3N, 6) interaction matrix of s_i = A p_i: rows [−A, A[p_i]×]. 001 eqs. (5), (15), (16)."""
    A = np.asarray(A, dtype=float)
    p_C = np.atleast_2d(np.asarray(p_C, dtype=float))
    n = p_C.shape[0]
    S = np.zeros((n, 3, 3))  # [p_i]× for every point at once
    x, y, z = p_C[:, 0], p_C[:, 1], p_C[:, 2]
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 0], S[:, 1, 2], S[:, 2, 0], S[:, 2, 1] = -z, y, z, -x, -y, x
    L = np.empty((n, 3, 6))
    L[:, :, :3] = -A
    L[:, :, 3:] = A @ S
    return L.reshape(-1, 6)


def depth2d_matrix(camera: PinholeCamera) -> Array:
    """A of s_i = (u Z, v Z, Z) = A p_i, the intrinsic matrix. 001 eqs. (3)–(4)."""
    return camera.K


def disparity_matrix(camera: PinholeCamera, baseline_m: float) -> Array:
    """A of the stereo feature s_i = A p_i for a parallel rig of baseline b, frame C midway between the
    two cameras (no skew). 001 eq. (14)."""
    fu, fv, u0, v0, b = camera.fx, camera.fy, camera.cx, camera.cy, baseline_m
    return np.array([[2 / b, 0.0, 2 * u0 / (b * fu)], [0.0, 2 * fv / (b * fu), 2 * v0 / (b * fu)],
                     [0.0, 0.0, 1 / (b * fu)]])


def stereo_pixels(p_C: ArrayLike, camera: PinholeCamera, baseline_m: float) -> tuple[Array, Array]:
    """Ideal pixels (N, 2) of points in the left and right cameras at x = ∓b/2 of C (parallel rig)."""
    p_C = np.atleast_2d(np.asarray(p_C, dtype=float))
    half = np.array([baseline_m / 2, 0.0])
    xy, Z = p_C[:, :2], p_C[:, 2:3]  # camera.project(p_C ± (b/2, 0, 0), distort=False), both at once:
    return (camera.normalized_to_pixels((xy + half) / Z, distort=False),
            camera.normalized_to_pixels((xy - half) / Z, distort=False))


def disparity_feature(uv_left: ArrayLike, uv_right: ArrayLike) -> Array:
    """s_i = ((u_l + u_r), (v_l + v_r), 1) / (u_l − u_r), (N, 3). 001 eq. (12)."""
    L = np.atleast_2d(np.asarray(uv_left, dtype=float))
    R = np.atleast_2d(np.asarray(uv_right, dtype=float))
    s = np.empty((L.shape[0], 3))
    s[:, :2] = L + R
    s[:, 2] = 1.0
    s /= (L[:, 0] - R[:, 0])[:, None]
    return s


def pose_in_fp(X_CT: ArrayLike, X_DT: ArrayLike) -> Array:
    """s = (ᵖp_o, uθ) of the object in F_p, with ᶜT_p = ᵈT_o: ᵖT_o = (ᵈT_o)⁻¹ ᶜT_o. 001 eqs. (21)–(24).
    (In monogram names: o = T, ᶜT_o = X_CT, ᵈT_o = X_DT.)"""
    X_PT = inv(X_DT) @ np.asarray(X_CT, dtype=float)
    return np.concatenate([X_PT[:3, 3], log_so3(X_PT[:3, :3])])

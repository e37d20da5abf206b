"""Depth and pose for the control laws: from the tag pose (both IPPE solutions, chosen consistently over
time), from a depth image (per corner), or by refining a pose on the image points (virtual visual
servoing: Gauss–Newton on the reprojection error with the point interaction matrix)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.servo.errors import InputError
from vservo.servo.features import point_interaction
from vservo.servo.se3 import exp_se3, inv, pose_distance, transform_points

Array = NDArray[np.float64]


def depths_on_plane(xy: ArrayLike, X_CT: ArrayLike) -> Array:
    """Depth Z of each normalised ray (x, y, 1) where it meets the tag plane z_T = 0 of pose X_CT."""
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    X_CT = np.asarray(X_CT, dtype=float)
    n, p0 = X_CT[:3, 2], X_CT[:3, 3]
    denom = xy @ n[:2] + n[2]
    if np.any(np.abs(denom) < 1e-9):
        raise InputError("a feature ray is parallel to the tag plane: no depth from the tag pose")
    return float(n @ p0) / denom


def depths_from_model(X_CT: ArrayLike, points_T: ArrayLike) -> Array:
    """Depth Z in C of the target's model points (N, 3) given in T."""
    return transform_points(X_CT, points_T)[:, 2]


def depths_from_image(depth_m: ArrayLike, points_px: ArrayLike, window: int = 2) -> Array:
    """Median valid depth (m) in a (2w+1)² window around each pixel; NaN where none is valid (0 or NaN
    pixels carry no data, drivers/interfaces.py Frame.depth_m)."""
    D = np.asarray(depth_m, dtype=float)
    uv = np.rint(np.atleast_2d(np.asarray(points_px, dtype=float))).astype(int)
    out = np.full(uv.shape[0], np.nan)
    h, w = D.shape
    for k, (u, v) in enumerate(uv):
        patch = D[max(v - window, 0) : min(v + window + 1, h), max(u - window, 0) : min(u + window + 1, w)]
        good = patch[np.isfinite(patch) & (patch > 0)]
        if good.size:
            out[k] = float(np.median(good))
    return out


def depths_measured_else_model(depth_m: ArrayLike, points_px: ArrayLike,
                               model_depths: Array | None) -> Array:
    """The depth image's value at each point where it has data, else the model's depth (NaN where
    neither has one; model_depths None: the image's alone)."""
    measured = depths_from_image(depth_m, points_px)
    return measured if model_depths is None else np.where(np.isfinite(measured), measured, model_depths)


def refine_pose(
    X_CT: ArrayLike, points_T: ArrayLike, xy: ArrayLike, iterations: int = 10, tol: float = 1e-12
) -> Array:
    """Pose X_CT minimising the normalised reprojection error of the model points, from a start pose.
    Each step moves a virtual camera by V = −L⁺ r (the point interaction matrix, 001 eq. (2))."""
    X = np.asarray(X_CT, dtype=float).copy()
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    for _ in range(iterations):
        p_C = transform_points(X, points_T)
        if np.any(p_C[:, 2] <= 0):
            raise InputError("pose refinement put a target point behind the camera")
        r = (p_C[:, :2] / p_C[:, 2:3] - xy).ravel()
        V = -np.linalg.lstsq(point_interaction(p_C[:, :2] / p_C[:, 2:3], p_C[:, 2]), r, rcond=None)[0]
        X = inv(exp_se3(V)) @ X  # the virtual camera moved by V: X_C'T = X_C'C X_CT
        if float(r @ r) < tol:
            break
    return X


class PoseSelector:
    """Chooses one of the IPPE solutions of a planar tag pose, consistently over time.

    The first call takes the solution with the lowest reprojection error; later calls take the one
    nearest the previous choice (translation in m + rotation in rad), unless its reprojection error is
    worse than `ambiguity_ratio` times the other's (then the image itself disambiguates)."""

    def __init__(self, ambiguity_ratio: float = 4.0) -> None:
        self.ambiguity_ratio = ambiguity_ratio
        self.previous: Array | None = None

    def reset(self) -> None:
        self.previous = None

    def choose(self, poses_CT: list[Array], reprojection_errors_px: list[float] | None = None) -> Array:
        if not poses_CT:
            raise InputError("no pose solution to choose from")
        errs = [float(e) for e in (reprojection_errors_px or [0.0] * len(poses_CT))]
        best = _argmin(errs)
        pick = best
        if self.previous is not None:
            near = _argmin([sum(pose_distance(self.previous, X)) for X in poses_CT])
            if errs[near] <= self.ambiguity_ratio * max(errs[best], 1e-9):
                pick = near
        self.previous = np.asarray(poses_CT[pick], dtype=float)
        return self.previous


def _argmin(values: list[float]) -> int:
    """np.argmin of a short list of floats: the first smallest (the first NaN, as numpy, if any)."""
    for k, v in enumerate(values):
        if v != v:
            return k
    return min(range(len(values)), key=values.__getitem__)

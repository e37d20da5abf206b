"""Stereo measurement with calibrated cameras and the source's Table III error measures
(000_95bdf1f8cc59db75.txt, Table III; protocol in docs/facts/calibration-notes.md): δX, δY, δZ and δD
on random test points, δN the normal of a tilted planar patch, δL the length of gauge bars."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vservo.calib.lattice import look_at
from vservo.calib.result import IntrinsicsResult
from vservo.servo.camera import PinholeCamera
from vservo.servo.se3 import exp_so3, inv, transform_points

Array = NDArray[np.float64]


def triangulate(P1: Array, P2: Array, uv1: Array, uv2: Array) -> Array:
    """Linear (DLT) triangulation of undistorted pixels (N, 2) seen by two 3×4 projections."""
    rows = []
    for P, uv in ((P1, uv1), (P2, uv2)):
        rows.append(uv[:, :1] * P[2] - P[0])
        rows.append(uv[:, 1:2] * P[2] - P[1])
    A = np.stack(rows, axis=1)  # (N, 4, 4)
    _, _, Vt = np.linalg.svd(A)
    Xh = Vt[:, -1, :]
    return Xh[:, :3] / Xh[:, 3:]


@dataclass
class StereoRig:
    """Two cameras and their poses X_CW in the lattice (world) frame."""

    cameras: tuple[PinholeCamera, PinholeCamera]
    X_CW: tuple[Array, Array]


def table3_rig(baseline_m: float = 0.26, distance_m: float = 0.62) -> StereoRig:
    """The protocol's pair: 260 mm apart, verged on the lattice centre at about 620 mm, f ≈ 1400 px,
    k1 ≈ −0.17, k2 ≈ 0.07, principal points 10–15 px off centre."""
    cam1 = PinholeCamera(1400.0, 1401.0, 651.5, 500.0, 1280, 1024, (-0.17, 0.07, 0.0, 0.0, 0.0))
    cam2 = PinholeCamera(1398.0, 1399.5, 626.0, 524.5, 1280, 1024, (-0.165, 0.068, 0.0, 0.0, 0.0))
    z = -np.sqrt(distance_m**2 - (baseline_m / 2) ** 2)
    poses = tuple(inv(look_at(np.array([s * baseline_m / 2, 0.0, z]), np.zeros(3))) for s in (-1, 1))
    return StereoRig((cam1, cam2), poses)  # type: ignore[arg-type]


@dataclass
class Targets:
    """Measurement targets in the world frame."""

    points: Array  # (n, 3) random test points
    patch: Array  # (36, 3) a 6×6 planar patch
    patch_normal: Array  # (3,)
    bars: Array  # (m, 2, 3) gauge bar end points
    bar_length_m: float


def make_targets(rng: np.random.Generator, extent_m: tuple[float, float, float] = (0.32, 0.32, 0.2),
                 n_points: int = 60, n_bars: int = 20, bar_length_m: float = 0.15) -> Targets:
    half = np.asarray(extent_m) / 2
    pts = rng.uniform(-half, half, (n_points, 3))
    g = np.linspace(-0.06, 0.06, 6)
    gx, gy = np.meshgrid(g, g)
    R = exp_so3([np.deg2rad(30.0), 0.0, 0.0])  # tilted 30° about the world x axis
    patch = np.stack([gx.ravel(), gy.ravel(), np.zeros(36)], axis=1) @ R.T
    d = rng.standard_normal((n_bars, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    c = rng.uniform(-half, half, (n_bars, 3)) * 0.5  # centres kept inside so the ends stay near the lattice
    bars = np.stack([c - d * bar_length_m / 2, c + d * bar_length_m / 2], axis=1)
    return Targets(pts, patch, R[:, 2], bars, bar_length_m)


def plane_normal(P: Array) -> Array:
    _, _, Vt = np.linalg.svd(P - P.mean(axis=0))
    return Vt[-1]


def measure(rig: StereoRig, calibs: tuple[IntrinsicsResult, IntrinsicsResult], X_W: Array,
            sigma_px: float = 0.0, rng: np.random.Generator | None = None) -> Array:
    """Points triangulated from the true cameras' images using each calibration's own undistortion
    and projection matrix."""
    uvs = []
    for cam, X_CW, cal in zip(rig.cameras, rig.X_CW, calibs, strict=True):
        uv = cam.project(transform_points(X_CW, X_W))
        if rng is not None and sigma_px > 0:
            uv = uv + sigma_px * rng.standard_normal(uv.shape)
        uvs.append(cal.undistort(uv))
    return triangulate(calibs[0].projection_matrix(), calibs[1].projection_matrix(), *uvs)


def table3_metrics(rig: StereoRig, calibs: tuple[IntrinsicsResult, IntrinsicsResult], targets: Targets,
                   sigma_px: float = 0.0, rng: np.random.Generator | None = None) -> dict[str, float]:
    """δX, δY, δZ, δD (mean absolute/3-D errors on the test points), δN (|n̂ − n| of the patch normal)
    and δL (mean absolute bar-length error), metres."""
    e = measure(rig, calibs, targets.points, sigma_px, rng) - targets.points
    n_hat = plane_normal(measure(rig, calibs, targets.patch, sigma_px, rng))
    n_hat = n_hat if n_hat @ targets.patch_normal > 0 else -n_hat
    ends = measure(rig, calibs, targets.bars.reshape(-1, 3), sigma_px, rng).reshape(-1, 2, 3)
    lengths = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
    return {
        "dX": float(np.mean(np.abs(e[:, 0]))), "dY": float(np.mean(np.abs(e[:, 1]))),
        "dZ": float(np.mean(np.abs(e[:, 2]))), "dD": float(np.mean(np.linalg.norm(e, axis=1))),
        "dN": float(np.linalg.norm(n_hat - targets.patch_normal)),
        "dL": float(np.mean(np.abs(lengths - targets.bar_length_m))),
    }

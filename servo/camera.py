"""Pinhole camera with OpenCV's distortion model (k1, k2, p1, p2, k3).

Pixel convention is OpenCV's: pixel (0, 0) is the centre of the top-left pixel; camera frame x right,
y down, z forward. Normalised coordinates are x = X/Z, y = Y/Z before distortion.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]
_SCALAR_POINTS = 16  # up to this many points undistort as Python floats


def _dist5(dist: ArrayLike) -> Array:
    d = np.zeros(5)
    given = np.asarray(dist, dtype=float).ravel()[:5]
    d[: given.size] = given
    return d


@dataclass(frozen=True)
class PinholeCamera:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    @property
    def K(self) -> Array:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @cached_property
    def _coeffs(self) -> tuple[float, float, float, float, float]:
        """(k1, k2, p1, p2, k3) as floats, computed once per camera (the camera is immutable)."""
        k1, k2, p1, p2, k3 = (float(v) for v in _dist5(self.dist))
        return k1, k2, p1, p2, k3

    @cached_property
    def has_distortion(self) -> bool:
        return any(v != 0.0 for v in self._coeffs)

    @cached_property
    def _centre_focal(self) -> tuple[Array, Array]:
        """(c, f) as (2, 1) columns for the (2, N) coordinate arrays the undistortion works on."""
        return np.array([[self.cx], [self.cy]]), np.array([[self.fx], [self.fy]])

    def with_intrinsics_error(self, rel: float) -> PinholeCamera:
        """The same camera with focal lengths and principal point offset by a relative error."""
        return PinholeCamera(
            self.fx * (1 + rel), self.fy * (1 + rel), self.cx * (1 + rel), self.cy * (1 + rel),
            self.width, self.height, self.dist,
        )

    def _distortion(self, x: Any, y: Any) -> tuple[Any, Any, Any]:
        """(radial factor, tangential dx, dy) of OpenCV's model at undistorted (x, y), floats or arrays,
        term by term (the order of the operations fixes the result's last bits)."""
        k1, k2, p1, p2, k3 = self._coeffs
        r2 = x * x + y * y
        # r2 * r2 is numpy's r2**2 (a square) for floats too (float pow() may differ in the last bit)
        radial = 1 + k1 * r2 + k2 * (r2 * r2) + k3 * r2**3
        return radial, 2 * p1 * x * y + p2 * (r2 + 2 * x * x), p1 * (r2 + 2 * y * y) + 2 * p2 * x * y

    def distort_normalized(self, xy: ArrayLike) -> Array:
        """Apply OpenCV's radial-tangential model to normalised coordinates (N, 2)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        x, y = xy[:, 0], xy[:, 1]
        radial, dx, dy = self._distortion(x, y)
        return np.stack([x * radial + dx, y * radial + dy], axis=1)

    def normalized_to_pixels(self, xy: ArrayLike, distort: bool = True) -> Array:
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        if distort and self.has_distortion:
            xy = self.distort_normalized(xy)
        c, f = self._centre_focal
        return xy * f.T + c.T

    def project(self, p_C: ArrayLike, distort: bool = True) -> Array:
        """Pixels (N, 2) of points (N, 3) given in the camera frame. Points need Z > 0."""
        p_C = np.atleast_2d(np.asarray(p_C, dtype=float))
        xy = p_C[:, :2] / p_C[:, 2:3]
        return self.normalized_to_pixels(xy, distort)

    def pixels_to_normalized(self, uv: ArrayLike, undistort: bool = True, iterations: int = 20) -> Array:
        """Normalised undistorted coordinates (N, 2) of pixels (N, 2), by the fixed-point iteration
        x ← (x_d − δ_tangential(x)) / radial(x) from x = x_d (the same scheme as cv2.undistortPoints).
        It stops early once an iterate maps exactly onto itself: further iterations would return the
        same numbers, so the result is that of all `iterations`. A few points (a tag's corners) are
        iterated as Python complex numbers, many (edge samples) as a complex array: numpy's per-call
        cost dominates on 4."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        if undistort and self.has_distortion and uv.shape[0] <= _SCALAR_POINTS:
            flat = uv.ravel().tolist()
            if math.isfinite(sum(flat)):  # no NaN or inf (a sum that overflows goes the array way too)
                try:  # Python numbers: no numpy error state to manage
                    fx, fy, cx, cy = self.fx, self.fy, self.cx, self.cy
                    zs = [self._undistort(complex((u - cx) / fx, (v - cy) / fy), iterations, operator.eq)
                          for u, v in zip(flat[::2], flat[1::2], strict=True)]
                    return np.array(zs).view(np.float64).reshape(-1, 2)  # (re, im) pairs: (x, y)
                except (ZeroDivisionError, OverflowError):  # let numpy give inf/nan as for many points
                    pass
        c, f = self._centre_focal
        xd = (uv.T - c) / f  # (2, N)
        if not (undistort and self.has_distortion):
            return xd.T
        with np.errstate(all="ignore"):
            z = self._undistort(xd[0] + 1j * xd[1], iterations, np.array_equal)
            return np.stack([z.real, z.imag], axis=1)

    @cached_property
    def _tangential(self) -> tuple[complex, complex]:
        """(2P, P̄) with P = p2 + i·p1: OpenCV's tangential term in complex form (see `_undistort`)."""
        _, _, p1, p2, _ = self._coeffs
        return 2 * complex(p2, p1), complex(p2, -p1)

    def _undistort(self, zd: Any, iterations: int, same: Callable[[Any, Any], bool]) -> Any:
        """The fixed-point iteration on z = x + i·y, a Python complex or a complex array `zd` (`same`
        compares two iterates): z ← (z_d − δ(z)) / radial(|z|²). `_distortion`'s tangential pair
        (δx, δy) = (2p1xy + p2(r² + 2x²), p1(r² + 2y²) + 2p2xy) is, with P = p2 + i·p1,
        δ = δx + i·δy = 2r²·P + P̄·z² (as r² + 2x² = 2r² + Re z², r² + 2y² = 2r² − Re z², 2xy = Im z²),
        and radial = 1 + k1 r² + k2 r⁴ + k3 r⁶ in Horner form: a dozen operations a step instead of thirty
        on separate x and y (the same iterates to rounding). Without tangential terms every iterate is
        z_d scaled by a real s (z = z_d / radial), so only s is iterated."""
        k1, k2, _, _, k3 = self._coeffs
        P2, P_conj = self._tangential
        if P2 == 0:  # radial only: z = s·z_d with one real unknown, s ← 1 / radial(|z_d|²·s²)
            rd2 = zd.real * zd.real + zd.imag * zd.imag
            s = 1.0
            for _ in range(iterations):
                r2 = rd2 * (s * s)
                s_new = 1 / (1 + r2 * (k1 + r2 * (k2 + r2 * k3)))
                if same(s_new, s):
                    break
                s = s_new
            return zd * s
        z = zd
        for _ in range(iterations):
            x, y = z.real, z.imag
            r2 = x * x + y * y
            z_new = (zd - (r2 * P2 + P_conj * (z * z))) / (1 + r2 * (k1 + r2 * (k2 + r2 * k3)))
            if same(z_new, z):
                break
            z = z_new
        return z

    def undistort_pixels(self, uv: ArrayLike) -> Array:
        """Pixels of an ideal (distortion-free) camera with the same K."""
        return self.normalized_to_pixels(self.pixels_to_normalized(uv), distort=False)

    def in_image(self, uv: ArrayLike) -> NDArray[np.bool_]:
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        return (
            (uv[:, 0] >= -0.5) & (uv[:, 0] <= self.width - 0.5)
            & (uv[:, 1] >= -0.5) & (uv[:, 1] <= self.height - 0.5)
        )

    def border_margin(self, uv: ArrayLike) -> Array:
        """Signed distance (px) of each pixel to the nearest image edge; negative outside."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        u, v = uv[:, 0], uv[:, 1]
        to_u = np.minimum(u + 0.5, self.width - 0.5 - u)
        return np.minimum(to_u, np.minimum(v + 0.5, self.height - 0.5 - v))

    @staticmethod
    def from_fovy(width: int, height: int, fovy_rad: float) -> PinholeCamera:
        """The camera MuJoCo renders for a `fovy` camera (docs/facts/sim-vision-notes.md: fx = fy,
        principal point at the image centre in the pixel-centre convention)."""
        fy = (height / 2.0) / np.tan(fovy_rad / 2.0)
        return PinholeCamera(fy, fy, width / 2.0 - 0.5, height / 2.0 - 0.5, width, height)

    def to_dict(self) -> dict:
        return {
            "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
            "width": self.width, "height": self.height, "dist": list(self.dist),
        }

    @staticmethod
    def from_dict(d: dict) -> PinholeCamera:
        return PinholeCamera(
            float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]),
            int(d["width"]), int(d["height"]), tuple(float(v) for v in d.get("dist", (0,) * 5)),
        )

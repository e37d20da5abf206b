"""Pinhole camera with OpenCV's distortion model (k1, k2, p1, p2, k3).

Pixel convention is OpenCV's: pixel (0, 0) is the centre of the top-left pixel; camera frame x right,
y down, z forward. Normalised coordinates are x = X/Z, y = Y/Z before distortion.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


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

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(np.asarray(self.dist) != 0.0))

    def with_intrinsics_error(self, rel: float) -> PinholeCamera:
        """The same camera with focal lengths and principal point offset by a relative error."""
        return PinholeCamera(
            self.fx * (1 + rel), self.fy * (1 + rel), self.cx * (1 + rel), self.cy * (1 + rel),
            self.width, self.height, self.dist,
        )

    def distort_normalized(self, xy: ArrayLike) -> Array:
        """Apply OpenCV's radial-tangential model to normalised coordinates (N, 2)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        k1, k2, p1, p2, k3 = _dist5(self.dist)
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=1)

    def normalized_to_pixels(self, xy: ArrayLike, distort: bool = True) -> Array:
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        if distort and self.has_distortion:
            xy = self.distort_normalized(xy)
        return np.stack([self.fx * xy[:, 0] + self.cx, self.fy * xy[:, 1] + self.cy], axis=1)

    def project(self, p_C: ArrayLike, distort: bool = True) -> Array:
        """Pixels (N, 2) of points (N, 3) given in the camera frame. Points need Z > 0."""
        p_C = np.atleast_2d(np.asarray(p_C, dtype=float))
        xy = p_C[:, :2] / p_C[:, 2:3]
        return self.normalized_to_pixels(xy, distort)

    def pixels_to_normalized(self, uv: ArrayLike, undistort: bool = True, iterations: int = 20) -> Array:
        """Normalised undistorted coordinates (N, 2) of pixels (N, 2), by fixed-point iteration
        (the same scheme as cv2.undistortPoints)."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        xd = np.stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy], axis=1)
        if not (undistort and self.has_distortion):
            return xd
        k1, k2, p1, p2, k3 = _dist5(self.dist)
        x = xd.copy()
        for _ in range(iterations):
            xx, yy = x[:, 0], x[:, 1]
            r2 = xx * xx + yy * yy
            radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
            dx = 2 * p1 * xx * yy + p2 * (r2 + 2 * xx * xx)
            dy = p1 * (r2 + 2 * yy * yy) + 2 * p2 * xx * yy
            x = np.stack([(xd[:, 0] - dx) / radial, (xd[:, 1] - dy) / radial], axis=1)
        return x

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
        return np.min(
            np.stack(
                [uv[:, 0] + 0.5, self.width - 0.5 - uv[:, 0], uv[:, 1] + 0.5, self.height - 0.5 - uv[:, 1]],
                axis=1,
            ),
            axis=1,
        )

    @staticmethod
    def from_fovy(width: int, height: int, fovy_rad: float) -> PinholeCamera:
        """The camera MuJoCo renders for a `fovy` camera (docs/sim-vision-notes: fx = fy,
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

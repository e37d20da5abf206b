"""What every intrinsic calibration method returns: camera, pose, residuals and parameter covariance."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from vservo.calib.crb import bound, fisher_information
from vservo.calib.lattice import Lattice
from vservo.calib.projection import Model, camera_of, division_undistort, jacobian, pose_of, project
from vservo.servo.camera import PinholeCamera

Array = NDArray[np.float64]


@dataclass
class IntrinsicsResult:
    method: str
    model: Model
    theta: Array  # flat parameters, layout in calib/projection.py
    camera: PinholeCamera  # for the division model: K only (undistort with `undistort`)
    X_CW: Array
    residuals: Array  # (N, 2) observed − predicted, pixels, all points
    inliers: NDArray[np.bool_]
    sigma_px: float  # per-coordinate noise estimated from the inlier residuals
    cov: Array  # (p, p) covariance of theta: σ̂² (JᵀJ)⁻¹ at the estimate, inliers only
    extra: dict = field(default_factory=dict)

    @property
    def names(self) -> tuple[str, ...]:
        return self.model.names

    @property
    def n_params(self) -> int:
        return self.theta.size

    @property
    def rms_px(self) -> float:
        """Per-point RMS reprojection error over inliers (as cv2.calibrateCamera reports it)."""
        r = self.residuals[self.inliers]
        return float(np.sqrt(np.mean(np.sum(r * r, axis=1))))

    @property
    def division_lambda(self) -> float | None:
        return float(self.theta[4]) if self.model.kind == "division" else None

    def intrinsics(self) -> dict[str, float]:
        n = self.model.n_intrinsics
        return dict(zip(self.model.intrinsic_names, self.theta[:n].tolist(), strict=True))

    def intrinsics_std(self) -> dict[str, float]:
        n = self.model.n_intrinsics
        return dict(zip(self.model.intrinsic_names, np.sqrt(np.diag(self.cov)[:n]).tolist(), strict=True))

    def projection_matrix(self) -> Array:
        """P = K [R | t] of the undistorted camera."""
        return self.camera.K @ self.X_CW[:3, :]

    def undistort(self, uv: Array) -> Array:
        """Pixels of the ideal pinhole camera with the same K (each model its own inverse)."""
        if self.model.kind == "division":
            return division_undistort(uv, (self.camera.cx, self.camera.cy), float(self.theta[4]))
        return self.camera.undistort_pixels(uv)


def make_result(method: str, model: Model, theta: Array, lattice: Lattice,
                inliers: NDArray[np.bool_] | None = None, **extra: object) -> IntrinsicsResult:
    """Residuals and covariance at an estimate. For the linear methods the covariance is the bound of
    an efficient estimator in the method's own model at its estimate (a lower bound for that method)."""
    if inliers is None:
        inliers = np.ones(len(lattice.X_W), dtype=bool)
    residuals = lattice.uv - project(model, theta, lattice.X_W)
    r = residuals[inliers]
    dof = max(2 * int(inliers.sum()) - theta.size, 1)
    sigma = float(np.sqrt(np.sum(r * r) / dof))
    J = jacobian(model, theta, lattice.X_W[inliers])
    try:
        cov = bound(fisher_information(J, max(sigma, 1e-12)))
    except np.linalg.LinAlgError:
        cov = np.full((theta.size, theta.size), np.inf)
    camera = camera_of(model, theta, lattice.width, lattice.height)
    return IntrinsicsResult(method, model, theta, camera, pose_of(model, theta), residuals, inliers,
                            sigma, cov, dict(extra))

"""Nonlinear calibration, the source's "Nonlinear" column (000_95bdf1f8cc59db75.txt, Table III; Tsai /
Weng et al. style): a linear start, then Levenberg–Marquardt-type minimisation of reprojection error with
a robust loss, k-σ rejection and a final L2 pass (docs/facts/calibration-notes.md, "Nonlinear"). The
robust fit's linear start is computed from the points a least-median-of-squares projection explains
(calib/lmeds.py), so outliers cannot move it out of the right minimum's basin."""

from __future__ import annotations

import numpy as np
import scipy.optimize
import scipy.stats
from numpy.typing import NDArray

from vservo.calib.dlt import calibrate_dlt
from vservo.calib.eigen import calibrate_eigen, division_as_opencv
from vservo.calib.lattice import Lattice
from vservo.calib.lmeds import lmeds_inliers
from vservo.calib.projection import Model, jacobian, pack, project
from vservo.calib.result import IntrinsicsResult, make_result
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError

Array = NDArray[np.float64]

DEFAULT_MODEL = Model("opencv", ("k1", "k2", "p1", "p2"))


def robust_start(lattice: Lattice, model: Model) -> Array:
    """The linear start from the least-median-of-squares inliers (from every point when those alone are
    degenerate)."""
    subset = lattice.subset(lmeds_inliers(lattice))
    try:
        return linear_start(subset, model)
    except InputError:
        return linear_start(lattice, model)


def linear_start(lattice: Lattice, model: Model) -> Array:
    """Initial parameters from the eigen method (no guess needed), its division model refitted as
    OpenCV's radial terms."""
    try:
        lin = calibrate_eigen(lattice, tol_px=0.01)  # a start, not the answer: 0.01 px is plenty
    except InputError:  # no real eigenvalue (e.g. a tiny lattice): start distortion-free from the DLT
        lin = calibrate_dlt(lattice)
        return pack(model, lin.camera, lin.X_CW)
    k = division_as_opencv(lin.camera, float(lin.division_lambda))
    c = lin.camera
    cam = PinholeCamera(c.fx, c.fy, c.cx, c.cy, c.width, c.height, k)
    return pack(model, cam, lin.X_CW)


def _fit(model: Model, theta0: Array, X_W: Array, uv: Array, loss: str, f_scale: float) -> Array:
    def fun(th: Array) -> Array:
        return (project(model, th, X_W) - uv).ravel()

    sol = scipy.optimize.least_squares(
        fun, theta0, jac=lambda th: jacobian(model, th, X_W), method="trf", loss=loss, f_scale=f_scale,
        x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=200,
    )
    return sol.x


def robust_sigma(residuals: Array) -> float:
    """Per-coordinate σ from the median absolute deviation (1.4826 MAD)."""
    return float(1.4826 * np.median(np.abs(residuals - np.median(residuals, axis=0))))


def calibrate_nonlinear(lattice: Lattice, model: Model = DEFAULT_MODEL, robust: bool = True,
                        f_scale_px: float = 1.0, reject_p: float = 1e-3,
                        theta0: Array | None = None) -> IntrinsicsResult:
    """Robust-loss fit (Cauchy, scale f_scale_px), rejection of points whose squared residual over σ̂²
    exceeds the χ²(2) quantile 1 − reject_p, then a final L2 fit on the inliers."""
    if model.kind != "opencv":
        raise InputError("the nonlinear method uses OpenCV's distortion model")
    X, uv = lattice.X_W, lattice.uv
    if theta0 is not None:
        theta = np.asarray(theta0, float)
    else:
        theta = robust_start(lattice, model) if robust else linear_start(lattice, model)
    inliers = np.ones(len(X), dtype=bool)
    if robust:
        theta = _fit(model, theta, X, uv, "cauchy", f_scale_px)
        limit = scipy.stats.chi2.ppf(1 - reject_p, 2)
        for _ in range(3):
            r = uv - project(model, theta, X)
            s = robust_sigma(r[inliers])
            new = np.sum(r**2, axis=1) <= limit * max(s, 1e-12) ** 2
            if new.sum() < max(model.n_intrinsics + 6, len(X) // 2):
                raise InputError("more than half of the lattice points are outliers")
            changed = not np.array_equal(new, inliers)
            inliers = new
            theta = _fit(model, theta, X[inliers], uv[inliers], "linear", 1.0)
            if not changed:
                break
    else:
        theta = _fit(model, theta, X, uv, "linear", 1.0)
    return make_result("nonlinear", model, theta, lattice, inliers)

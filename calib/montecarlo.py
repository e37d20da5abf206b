"""Monte-Carlo efficiency with gross outliers: our robust method against OpenCV's calibrateCamera, both
against the Cramér–Rao bound of each trial's true inliers (docs/facts/calibration-notes.md: "With 2 %
gross outliers cv2 falls to about 10× the bound while a robust loss stays at 1.03×")."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from vservo.calib.crb import crb
from vservo.calib.dlt import calibrate_dlt
from vservo.calib.lattice import Lattice, observe
from vservo.calib.nonlinear import DEFAULT_MODEL, calibrate_nonlinear
from vservo.calib.projection import pack
from vservo.servo.camera import PinholeCamera

Array = NDArray[np.float64]


def calibrate_cv2(lattice: Lattice) -> Array:
    """(fx, fy, cx, cy, k1, k2, p1, p2) from cv2.calibrateCamera on a non-planar lattice: it needs an
    initial intrinsic matrix there (CALIB_USE_INTRINSIC_GUESS, seeded by the DLT); k3 held at zero."""
    K0 = calibrate_dlt(lattice).camera.K
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K3
    _, K, d, _, _ = cv2.calibrateCamera([lattice.X_W.astype(np.float32)],
                                        [lattice.uv.reshape(-1, 1, 2).astype(np.float32)],
                                        (lattice.width, lattice.height), K0, np.zeros(5), flags=flags)
    return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *d.ravel()[:4]])


def outlier_efficiency(camera: PinholeCamera, X_CW: Array, X_W: Array, sigma_px: float,
                       outlier_fraction: float, trials: int, rng: np.random.Generator) -> tuple[Array, Array]:
    """Per-parameter RMS error over the bound's √(mean diagonal), for (ours, cv2), over `trials`."""
    n = DEFAULT_MODEL.n_intrinsics
    theta = pack(DEFAULT_MODEL, camera, X_CW)[:n]
    ours, theirs, bounds = [], [], []
    for _ in range(trials):
        uv, inliers = observe(camera, X_CW, X_W, sigma_px, rng, outlier_fraction=outlier_fraction)
        lat = Lattice(X_W, uv, camera.width, camera.height)
        ours.append(calibrate_nonlinear(lat).theta[:n] - theta)
        theirs.append(calibrate_cv2(lat) - theta)
        full = pack(DEFAULT_MODEL, camera, X_CW)
        bounds.append(np.diag(crb(DEFAULT_MODEL, full, X_W[inliers], sigma_px))[:n])
    sd = np.sqrt(np.mean(bounds, axis=0))
    return np.sqrt(np.mean(np.square(ours), axis=0)) / sd, np.sqrt(np.mean(np.square(theirs), axis=0)) / sd

"""From data to a calibration with its quality figures: what `vservo calib intrinsics` runs."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from vservo.calib.calibration_file import now_iso
from vservo.calib.dlt import calibrate_dlt
from vservo.calib.eigen import calibrate_eigen, division_as_opencv
from vservo.calib.lattice import Lattice
from vservo.calib.nonlinear import calibrate_nonlinear
from vservo.calib.projection import OPENCV_TERMS
from vservo.calib.quality import (
    chi2_label,
    chi2_test,
    cross_validation,
    median_depth,
    quality_score,
    uncertainty_map,
)
from vservo.calib.result import IntrinsicsResult
from vservo.servo.camera import PinholeCamera
from vservo.servo.se3 import transform_points

Array = NDArray[np.float64]

METHODS: dict[str, Callable[[Lattice], IntrinsicsResult]] = {
    "linear": calibrate_dlt, "eigen": calibrate_eigen, "nonlinear": calibrate_nonlinear,
}


def opencv_camera(result: IntrinsicsResult) -> tuple[PinholeCamera, Array]:
    """The daemon's camera (OpenCV distortion) and the standard deviations of its 5 dist terms. The
    eigen method's division model is refitted as OpenCV terms, its σ_λ propagated by dk/dλ."""
    c = result.camera
    sd = np.sqrt(np.diag(result.cov))
    if result.model.kind == "division":
        lam, s_lam = float(result.theta[4]), float(sd[4])
        k = np.array(division_as_opencv(c, lam))
        h = 1e-3 * abs(lam) if lam else 1e-12
        dk = (np.array(division_as_opencv(c, lam + h)) - np.array(division_as_opencv(c, lam - h))) / (2 * h)
        return PinholeCamera(c.fx, c.fy, c.cx, c.cy, c.width, c.height, tuple(k.tolist())), np.abs(dk) * s_lam
    dist_sd = np.zeros(5)
    for j, term in enumerate(result.model.dist_terms):
        dist_sd[OPENCV_TERMS.index(term)] = sd[4 + j]
    return c, dist_sd


def object_space_error_m(result: IntrinsicsResult, lattice: Lattice) -> float:
    """Mean distance (m) of the lattice points from the rays their pixels back-project to: a 3-D error
    measure in the spirit of the source's δD (000_95bdf1f8cc59db75.txt, Table III)."""
    c = result.camera
    xy = (result.undistort(lattice.uv) - [c.cx, c.cy]) / [c.fx, c.fy]
    d = np.hstack([xy, np.ones((len(xy), 1))])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p = transform_points(result.X_CW, lattice.X_W)
    perp = p - np.sum(p * d, axis=1, keepdims=True) * d
    return float(np.mean(np.linalg.norm(perp[result.inliers], axis=1)))


def assess(result: IntrinsicsResult, lattice: Lattice, sigma_px: float, cv: bool = True) -> tuple[dict, dict]:
    """(quality dict, objects for the report)."""
    chi2 = chi2_test(result.residuals[result.inliers], sigma_px, result.n_params)
    umap = uncertainty_map(result, median_depth(result, lattice.X_W))
    quality: dict = {"chi2": chi2.to_dict(), "uncertainty": umap.summary(), "sigma_px_assumed": sigma_px}
    cvr = None
    if cv and len(lattice.X_W) >= 2 * (result.n_params + 6):
        cvr = cross_validation(lattice, METHODS[result.method])
        quality["cross_validation"] = cvr.summary()
    quality["object_space_error_m"] = object_space_error_m(result, lattice)
    quality["score"] = quality_score(quality)
    return quality, {"umap": umap, "cv": cvr}


def summary(result: IntrinsicsResult, lattice: Lattice, quality: dict) -> dict:
    """What `--json` prints: fx, fy, cx, cy, dist and their standard deviations, and the quality."""
    cam, dist_sd = opencv_camera(result)
    sd = result.intrinsics_std()
    out = {
        "method": result.method, "date": now_iso(), "width": cam.width, "height": cam.height,
        "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "dist": list(cam.dist),
        "std": {"fx": sd["fx"], "fy": sd["fy"], "cx": sd["cx"], "cy": sd["cy"], "dist": dist_sd.tolist()},
        "rms_px": result.rms_px, "sigma_px": result.sigma_px, "n_points": len(lattice.X_W),
        "n_inliers": int(result.inliers.sum()), "names": list(result.model.names),
        "covariance": result.cov.tolist(), "quality": quality,
    }
    if result.division_lambda is not None:
        out["division_lambda"] = result.division_lambda
        out["std"]["division_lambda"] = float(np.sqrt(result.cov[4, 4]))
    return out


COMPARE_ROWS = [
    ("fx (px)", lambda s: f"{s['fx']:.2f} ± {s['std']['fx']:.2f}"),
    ("fy (px)", lambda s: f"{s['fy']:.2f} ± {s['std']['fy']:.2f}"),
    ("cx (px)", lambda s: f"{s['cx']:.2f} ± {s['std']['cx']:.2f}"),
    ("cy (px)", lambda s: f"{s['cy']:.2f} ± {s['std']['cy']:.2f}"),
    ("k1", lambda s: f"{s['dist'][0]:.4f}"),
    ("k2", lambda s: f"{s['dist'][1]:.4f}"),
    ("RMS per point (px)", lambda s: f"{s['rms_px']:.3f}"),
    ("χ² test", lambda s: chi2_label(s["quality"]["chi2"], short=True)),
    ("cross-validation ratio", lambda s: f"{s['quality'].get('cross_validation', {}).get('ratio', np.nan):.2f}"),  # noqa: E501
    ("median uncertainty (px)", lambda s: f"{s['quality']['uncertainty']['median_px']:.4f}"),
    ("object-space error (µm)", lambda s: f"{1e6 * s['quality']['object_space_error_m']:.1f}"),
]


def compare_table(summaries: dict[str, dict]) -> str:
    """Table-III-style comparison: one column per method, one row per measure."""
    names = list(summaries)
    cells = [[label] + [fmt(summaries[n]) for n in names] for label, fmt in COMPARE_ROWS]
    head = ["", *[n.capitalize() for n in names]]
    widths = [max(len(r[i]) for r in [head, *cells]) for i in range(len(head))]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))]
    lines += ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in cells]
    return "\n".join(lines)

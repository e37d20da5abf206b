"""A CMM-style lattice of known 3-D points and its images: the synthetic generator the tests use and
the plain CSV format `vservo calib intrinsics --lattice` reads (columns X,Y,Z,u,v in metres and pixels).

Protocol from docs/facts/calibration-notes.md ("Protocol to reproduce Table III"): 9×9×5 positions
over 320×320×200 mm seen from about 620 mm with f ≈ 1400 px at 1280×1024.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from vservo.drivers.yaml_file import read_text
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError
from vservo.servo.se3 import inv, make_pose, transform_points

Array = NDArray[np.float64]


@dataclass
class Lattice:
    """Known world points X_W (N, 3) in metres and their detected pixels uv (N, 2)."""

    X_W: Array
    uv: Array
    width: int
    height: int

    def subset(self, mask: NDArray[np.bool_]) -> Lattice:
        return Lattice(self.X_W[mask], self.uv[mask], self.width, self.height)


def grid_points(counts: tuple[int, int, int] = (9, 9, 5),
                extent_m: tuple[float, float, float] = (0.32, 0.32, 0.20)) -> Array:
    """Lattice positions (N, 3) centred on the world origin."""
    axes = [np.linspace(-e / 2, e / 2, n) for n, e in zip(counts, extent_m, strict=True)]
    g = np.meshgrid(*axes, indexing="ij")
    return np.stack([a.ravel() for a in g], axis=1)


_UP = np.array([0.0, -1.0, 0.0])


def look_at(eye: Array, target: Array, up: Array = _UP) -> Array:
    """X_WC of a camera at `eye` whose optical axis (+z) points at `target`, image y along −up."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(-np.asarray(up, float), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_pose(np.stack([x, y, z], axis=1), eye)


def table3_camera(principal_offset_px: tuple[float, float] = (12.0, -10.0)) -> PinholeCamera:
    """The protocol's camera: f ≈ 1400 px, 1280×1024, k1 = −0.17, k2 = 0.07, principal point off centre."""
    return PinholeCamera(1400.0, 1402.0, 639.5 + principal_offset_px[0], 511.5 + principal_offset_px[1],
                         1280, 1024, (-0.17, 0.07, 0.0, 0.0, 0.0))


def observe(camera: PinholeCamera, X_CW: Array, X_W: Array, sigma_px: float = 0.0,
            rng: np.random.Generator | None = None, outlier_fraction: float = 0.0,
            outlier_px: tuple[float, float] = (5.0, 30.0)) -> tuple[Array, NDArray[np.bool_]]:
    """Pixels of X_W with i.i.d. Gaussian noise σ per coordinate and a fraction of gross outliers
    displaced by a uniform distance in `outlier_px` in a random direction. Returns (uv, inlier mask)."""
    uv = camera.project(transform_points(X_CW, X_W))
    inlier = np.ones(len(uv), dtype=bool)
    if rng is None:
        return uv, inlier
    uv = uv + sigma_px * rng.standard_normal(uv.shape)
    n_out = round(outlier_fraction * len(uv))
    if n_out:
        idx = rng.choice(len(uv), n_out, replace=False)
        ang = rng.uniform(0, 2 * np.pi, n_out)
        dist = rng.uniform(*outlier_px, n_out)
        uv[idx] += dist[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        inlier[idx] = False
    return uv, inlier


def smooth_error_field(X_W: Array, rms_m: float, rng: np.random.Generator,
                       wavelength_m: float = 0.4) -> Array:
    """A smooth position-error field e(X) (N, 3) with RMS norm `rms_m` over the points: what an arm's
    uncalibrated geometry adds to the positions it reports (a few random plane waves per axis)."""
    k = rng.standard_normal((3, 3, 3)) * (2 * np.pi / wavelength_m)  # 3 waves × 3 axes × wave vector
    phase = rng.uniform(0, 2 * np.pi, (3, 3))
    e = np.stack([np.sum(np.sin(X_W @ k[:, a].T + phase[:, a]), axis=1) for a in range(3)], axis=1)
    return e * rms_m / np.sqrt(np.mean(np.sum(e * e, axis=1)))


def default_view(distance_m: float = 0.62, yaw_rad: float = 0.0) -> Array:
    """X_CW of a camera `distance_m` from the lattice centre, turned by `yaw_rad` about the world y
    axis, looking at the centre."""
    eye = distance_m * np.array([np.sin(yaw_rad), 0.0, -np.cos(yaw_rad)])
    return inv(look_at(eye, np.zeros(3)))


MAX_FILE_BYTES = 16 * 1024 * 1024
MIN_POINTS = 12  # 24 equations: at least twice the unknowns of the smallest model (the DLT's 11)
MAX_POINTS = 100_000
MAX_POSITION_M = 100.0  # lattice positions are metres around the lattice origin
MIN_EXTENT_M = 1e-3
MIN_PIXEL_SPAN_PX = 1.0


def read_csv(path: str | Path, width: int, height: int) -> Lattice:
    """A lattice file with a header row naming X,Y,Z,u,v (any order, extra columns ignored; UTF-8, a BOM
    allowed). Every row must have as many values as the header; InputError names the file and the line."""
    path = Path(path)
    text = read_text(path, "lattice file", max_bytes=MAX_FILE_BYTES)
    reader = csv.reader(text.splitlines())
    try:
        rows = [(n, r) for n, r in enumerate(reader, start=1) if any(v.strip() for v in r)]
    except csv.Error as exc:  # e.g. a field over the csv module's limit of 131072 characters
        raise InputError(f"{path}: line {reader.line_num}: not a lattice row ({exc})") from None
    need = ("X", "Y", "Z", "u", "v")
    header = [v.strip() for v in rows[0][1]] if rows else []
    if any(k not in header for k in need):
        raise InputError(f"{path}: lattice file needs a header with columns {','.join(need)}")
    if len(rows) - 1 > MAX_POINTS:
        raise InputError(f"{path}: {len(rows) - 1} lattice points; at most {MAX_POINTS} are read")
    cols = [header.index(k) for k in need]
    data = np.empty((len(rows) - 1, 5))
    for i, (n, row) in enumerate(rows[1:]):
        if len(row) != len(header):
            raise InputError(f"{path}: line {n}: {len(row)} values, the header names {len(header)}")
        try:
            data[i] = [float(row[c]) for c in cols]
        except ValueError:
            raise InputError(f"{path}: line {n}: a value is not a number") from None
        if not np.all(np.isfinite(data[i])):
            raise InputError(f"{path}: line {n}: a value is not finite")
    lattice = Lattice(data[:, :3], data[:, 3:], width, height)
    check_lattice(lattice, str(path))
    return lattice


def check_lattice(lattice: Lattice, source: str) -> None:
    """Refuses lattices no method can calibrate from (InputError naming `source`): too few points,
    positions that are not metres near the origin, all points at one place or on one plane (a single view
    of a planar target does not determine the intrinsics), all pixels at one place, pixels far outside
    the image."""
    X, uv, n = lattice.X_W, lattice.uv, len(lattice.X_W)
    if n < MIN_POINTS:
        raise InputError(f"{source}: {n} lattice points; a calibration needs at least {MIN_POINTS}")
    far = float(np.max(np.abs(X)))
    if far > MAX_POSITION_M:
        raise InputError(f"{source}: a lattice position of {far:.3g} m; positions are metres, at most "
                         f"{MAX_POSITION_M:g} m from the origin")
    s = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    extent = float(np.ptp(X, axis=0).max())
    if extent < MIN_EXTENT_M:
        raise InputError(f"{source}: the lattice spans {extent:.3g} m (all points at one place?); "
                         f"it must span at least {MIN_EXTENT_M * 1e3:g} mm")
    if s[2] < 1e-6 * s[0]:
        raise InputError(f"{source}: lattice points are coplanar (or collinear): a calibration from one "
                         "view needs a 3-D lattice")
    span = float(np.ptp(uv, axis=0).max())
    if span < MIN_PIXEL_SPAN_PX:
        raise InputError(f"{source}: the lattice's pixels span {span:.3g} px (all points imaged at one "
                         f"place?); they must span at least {MIN_PIXEL_SPAN_PX:g} px")
    w, h = lattice.width, lattice.height
    outside = (uv[:, 0] < -w) | (uv[:, 0] > 2 * w) | (uv[:, 1] < -h) | (uv[:, 1] > 2 * h)
    if np.any(outside):
        u, v = uv[np.argmax(outside)]
        raise InputError(f"{source}: pixel ({u:.4g}, {v:.4g}) is far outside the {w}x{h} image "
                         "(wrong --image-size, or columns u,v not in pixels?)")


def write_csv(path: str | Path, X_W: Array, uv: Array) -> None:
    with Path(path).open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["X", "Y", "Z", "u", "v"])
        for p, q in zip(X_W, uv, strict=True):
            w.writerow([repr(float(v)) for v in (*p, *q)])


MAX_IMAGE_SIDE_PX = 20_000  # larger than any area camera sensor


def parse_image_size(text: str) -> tuple[int, int]:
    """'1280x1024' -> (1280, 1024), each side 1..MAX_IMAGE_SIDE_PX."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"image size '{text}' is not WxH (e.g. 1280x1024)") from None
    if not (0 < w <= MAX_IMAGE_SIDE_PX and 0 < h <= MAX_IMAGE_SIDE_PX):
        raise InputError(f"image size '{text}': each side must be 1..{MAX_IMAGE_SIDE_PX} px (no camera "
                         "sensor is larger)")
    return w, h

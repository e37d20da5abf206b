"""AprilTag detection with OpenCV's ArUco module, and the tag pose by IPPE.

Corners come out in our convention (drivers/tag_conventions.py): OpenCV's pixel-centre convention and
corner order. `corner_refine`:
- `"edges"` (default): cv2's CORNER_REFINE_SUBPIX, then each corner re-made as the intersection of lines
  fitted to the four outer border edges (`refine_corners_on_edges`): 0.007 px mean RMS on rendered tags
  at 640x480 where cornerSubPix alone gives 0.18 px (bench/bench_render_detect.py), for about 1 ms more;
- `"subpix"`: cornerSubPix only (1.5 ms at 640x480, docs/facts/sim-vision-notes.md);
- `"apriltag"`: cv2's AprilTag refinement (12 ms), which reports +0.5 px, corrected in tag_conventions.
The pose X_CT comes from `cv2.solvePnPGeneric` with `SOLVEPNP_IPPE_SQUARE`; both solutions of the
planar ambiguity are kept, best (lowest reprojection error) first, because fronto-parallel views flip
between them (sim-vision-notes.md).
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from vservo.drivers.interfaces import Detection, Detections, Frame
from vservo.drivers.tag_conventions import (
    MARKER_DICTIONARIES,
    OPENCV_APRILTAG_REFINE,
    OPENCV_SUBPIX,
    CornerConvention,
    marker_cells,
    marker_dictionary,
    to_opencv_corners,
)
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import ConfigError, InputError
from vservo.servo.se3 import make_pose
from vservo.servo.target import tag_corners_T

Array = NDArray[np.float64]

__all__ = ["ArucoTagDetector"]

FAMILIES = MARKER_DICTIONARIES  # AprilTag families and OpenCV ArUco dictionaries (tag_conventions)
_REFINE: dict[str, tuple[int, CornerConvention]] = {
    "edges": (cv2.aruco.CORNER_REFINE_SUBPIX, OPENCV_SUBPIX),  # then refine_corners_on_edges
    "subpix": (cv2.aruco.CORNER_REFINE_SUBPIX, OPENCV_SUBPIX),
    "apriltag": (cv2.aruco.CORNER_REFINE_APRILTAG, OPENCV_APRILTAG_REFINE),
    "contour": (cv2.aruco.CORNER_REFINE_CONTOUR, OPENCV_SUBPIX),
    "none": (cv2.aruco.CORNER_REFINE_NONE, OPENCV_SUBPIX),
}
EDGE_MAX_SHIFT_PX = 2.0  # an edge fit moving a corner further than this is distrusted
REFIT_BAND_FRACTION = 0.2  # an edge fit moving a corner by more than this part of its band is made again


def _band_px(length: float, cells: int) -> float:
    """Half-width (px) of the band sampled across a side of `length` px: ≤ 3 px and ≤ 0.35 cell
    (`cells` across the marker, 36h11: 8), so neither the data cells nor the quiet zone's far side enter."""
    return min(3.0, 0.35 * length / cells)


def to_gray(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Grayscale of an RGB (HxWx3) or mono (HxW) image."""
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    raise InputError(f"detector: expected a mono or RGB image, got shape {image.shape}")


def _bilinear(image: NDArray[np.float32], x: Array, y: Array) -> Array:
    """Bilinear samples of `image` at pixel-centre coordinates (x, y), clamped to the image. In numpy:
    cv2.remap's thread pool costs more than it saves on a few thousand samples on a busy machine."""
    h, w = image.shape
    x = np.clip(x, 0.0, w - 1.0)
    y = np.clip(y, 0.0, h - 1.0)
    x0 = np.minimum(x.astype(np.intp), w - 2)
    y0 = np.minimum(y.astype(np.intp), h - 2)
    fx, fy = x - x0, y - y0
    top = image[y0, x0] * (1 - fx) + image[y0, x0 + 1] * fx
    bottom = image[y0 + 1, x0] * (1 - fx) + image[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


def _edge_line(gray: NDArray[np.float32], a: Array, b: Array, outward: Array,
               cells: int = 8) -> tuple[Array, Array] | None:
    """Point and direction of the black border's outer edge from corner a to corner b: the gradient
    centroid across the edge at samples along the middle 70 % of the side, fitted by total least squares.
    Stays within 0.35 cell of the edge, so neither the data cells nor the far side of the quiet zone
    enter the profiles."""
    length = float(np.linalg.norm(b - a))
    d = (b - a) / length
    n = outward
    reach = _band_px(length, cells)
    s = np.arange(-reach, reach + 1e-9, 0.25)
    t = np.linspace(0.15, 0.85, max(8, int(0.7 * length)))
    base = a + (t * length)[:, None] * d
    pts = base[:, None, :] + s[None, :, None] * n
    profiles = _bilinear(gray, pts[..., 0], pts[..., 1])
    rise = np.clip(np.diff(profiles, axis=1), 0.0, None)  # dark inside to light outside
    weight = rise.sum(axis=1)
    good = (profiles.max(axis=1) - profiles.min(axis=1) > 20.0) & (weight > 0)
    if np.count_nonzero(good) < 4:
        return None
    offset = (rise[good] * (s[:-1] + s[1:]) / 2).sum(axis=1) / weight[good]
    return base[good] + offset[:, None] * n, d


def _fit_on_edges(roi: NDArray[np.float32], local: Array, camera: PinholeCamera, lo: Array,
                  cells: int) -> Array | None:
    """One fit: the four sides' lines sampled along the segments between the `local` (ROI) corners,
    intersected; image pixels, or None when an edge is not found."""
    centre = local.mean(axis=0)
    lines = []
    for k in range(4):
        a, b = local[k], local[(k + 1) % 4]
        n = np.array([b[1] - a[1], a[0] - b[0]]) / np.linalg.norm(b - a)
        if np.dot(n, (a + b) / 2 - centre) < 0:
            n = -n
        found = _edge_line(roi, a, b, n, cells)
        if found is None:
            return None
        points = found[0] + lo
        if camera.has_distortion:
            points = camera.undistort_pixels(points)
        mean = points.mean(axis=0)
        direction = np.linalg.svd(points - mean, full_matrices=False)[2][0]  # not the N×N U
        lines.append((mean, direction))
    refined = np.empty((4, 2))
    for i in range(4):  # corner i joins side i−1 (from corner i−1) and side i (to corner i+1)
        (m1, d1), (m2, d2) = lines[i - 1], lines[i]
        t = np.linalg.solve(np.stack([d1, -d2], axis=1), m2 - m1)
        refined[i] = m1 + t[0] * d1
    if camera.has_distortion:
        refined = camera.normalized_to_pixels(camera.pixels_to_normalized(refined, undistort=False))
    return refined


def refine_corners_on_edges(gray: NDArray[np.uint8], corners: Array, camera: PinholeCamera,
                            cells: int = 8) -> Array:
    """Corners as intersections of lines fitted to the four outer border edges (what AprilTag's own
    edge refinement does). Lines are fitted in undistorted pixels, corners distorted back. cornerSubPix
    alone is biased about 0.17 px towards the tag centre on a step corner; this fit is within 0.01 px on
    rendered tags. Falls back to the given corners when an edge is not found.

    A fit that moved a corner by more than REFIT_BAND_FRACTION of the sampling band is made again from
    its own corners: each side is sampled in a band of ±0.35 cell around the segment between the corners
    it starts from, so a starting corner off by a good part of the band (cornerSubPix puts one 1.5 px off
    on some small tilted tags, where the band is ±1.8 px) leaves the edge near the band's end and biases
    that side's line (0.22 px at that corner; the second fit 0.10 px, a third changes nothing). On 60
    random views at 0.2–1 m that happened 3 times; below the threshold a second fit moves a corner by
    0.024 px at most."""
    lo = np.floor(corners.min(axis=0) - 5).astype(int).clip(0)
    hi = np.ceil(corners.max(axis=0) + 6).astype(int)
    roi = gray[lo[1] : hi[1], lo[0] : hi[0]].astype(np.float32)
    refined = _fit_on_edges(roi, corners - lo, camera, lo, cells)
    if refined is None:
        return corners
    band = _band_px(float(np.min(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1))), cells)
    if np.max(np.linalg.norm(refined - corners, axis=1)) > REFIT_BAND_FRACTION * band:
        again = _fit_on_edges(roi, refined - lo, camera, lo, cells)
        refined = refined if again is None else again
    if np.max(np.linalg.norm(refined - corners, axis=1)) > EDGE_MAX_SHIFT_PX:
        return corners
    return refined


def _solve(corners: Array, tag_size_m: float, camera: PinholeCamera, flags: int) -> list[tuple[float, Array]]:
    """(reprojection error, X_CT) of every finite solution of one OpenCV PnP method."""
    try:
        n, rvecs, tvecs, errors = cv2.solvePnPGeneric(
            tag_corners_T(tag_size_m), corners.reshape(4, 1, 2), camera.K, np.asarray(camera.dist, float),
            flags=flags,
        )
    except cv2.error:
        return []
    found = []
    for i in range(int(n)):
        # OpenCV's error is the RMS over the 8 coordinates; ours is the RMS corner distance: × √2
        error = float(errors[i].ravel()[0]) * np.sqrt(2.0)
        rvec, tvec = np.asarray(rvecs[i], float).ravel(), np.asarray(tvecs[i], float).ravel()
        if np.isfinite(error) and np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec)):
            found.append((error, make_pose(cv2.Rodrigues(rvec)[0], tvec)))
    return found


def tag_poses_CT(
    corners: Array, tag_size_m: float, camera: PinholeCamera
) -> tuple[list[Array], list[float]]:
    """Both IPPE solutions X_CT for our-convention corners, best first, with their reprojection errors
    (RMS corner distance, px). Only finite solutions count: IPPE_SQUARE returns NaN poses and errors
    for some fronto-parallel tags centred on the principal point (about 1 rendered view in 30 between
    0.25 and 0.45 m, issue 9 item 2); SQPNP (one solution) stands in then. Empty when neither gives a
    finite pose: the detection has no pose (ArucoTagDetector drops it)."""
    corners = np.asarray(corners, dtype=float)
    if not np.all(np.isfinite(corners)):
        return [], []
    found = _solve(corners, tag_size_m, camera, cv2.SOLVEPNP_IPPE_SQUARE)
    if not found:
        found = _solve(corners, tag_size_m, camera, cv2.SOLVEPNP_SQPNP)
    found.sort(key=lambda item: item[0])
    return [X for _, X in found], [e for e, _ in found]


class ArucoTagDetector:
    """`Detector` for markers of one AprilTag family or OpenCV ArUco dictionary (`FAMILIES`), of one
    known size `tag_size_m` (outer edge of the black border), or of the size `tag_sizes_m` gives for an
    id (a board of several sizes). `corner_refine` is one of "edges" (default), "subpix", "apriltag",
    "contour", "none" (module docstring); `compute_pose=False` skips IPPE.

    `subpix_window` is the half-size (px) of the cornerSubPix search window: 4 gave the lowest corner
    error on 25 random rendered views (0.21 px mean RMS; 0.24 with 2, 0.21 with 5 to 10). What is left
    is a bias of cornerSubPix on a step corner: about 0.17 px towards the tag centre on a frontal view
    (the rendered edges themselves sit within 0.01 px of the projected ones)."""

    def __init__(
        self,
        family: str = "36h11",
        tag_size_m: float = 0.1,
        corner_refine: str = "edges",
        subpix_window: int = 4,
        compute_pose: bool = True,
        tag_sizes_m: dict[int, float] | None = None,
    ) -> None:
        if family not in FAMILIES:
            raise ConfigError(f"detector: unknown tag family {family!r} (known: {', '.join(FAMILIES)})")
        if corner_refine not in _REFINE:
            known = ", ".join(_REFINE)
            raise ConfigError(f"detector: unknown corner_refine {corner_refine!r} (known: {known})")
        if not tag_size_m > 0:
            raise ConfigError(f"detector: tag_size_m must be positive, got {tag_size_m}")
        method, self._convention = _REFINE[corner_refine]
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = method
        params.cornerRefinementWinSize = int(subpix_window)
        params.cornerRefinementMaxIterations = 50
        params.cornerRefinementMinAccuracy = 0.01
        # OpenCV 5's default (0.125) lets the outline of the white quiet zone (tag on a darker
        # background) shadow the tag itself; when that outline then touches the image border both are
        # lost. 0.05 (OpenCV 4's value) missed none of 360 close views where 0.125 missed 21.
        params.minMarkerDistanceRate = 0.05
        self._detector = cv2.aruco.ArucoDetector(marker_dictionary(family), params)
        self.family = family
        self.cells = marker_cells(family)
        self.tag_size_m = float(tag_size_m)
        self.tag_sizes_m = {int(k): float(v) for k, v in (tag_sizes_m or {}).items()}
        self.compute_pose = compute_pose
        self.fit_edges = corner_refine == "edges"

    def detect(self, frame: Frame) -> Detections:
        gray = to_gray(frame.image)
        corners_list, ids, _ = self._detector.detectMarkers(gray)
        tags: list[Detection] = []
        for raw, tag_id in zip(corners_list, [] if ids is None else ids.ravel(), strict=True):
            corners = to_opencv_corners(raw, self._convention)
            if self.fit_edges:
                corners = refine_corners_on_edges(gray, corners, frame.camera, self.cells)
            poses, errors = ([], [])
            if self.compute_pose:
                size = self.tag_sizes_m.get(int(tag_id), self.tag_size_m)
                poses, errors = tag_poses_CT(corners, size, frame.camera)
                if not poses:  # no finite pose from any solver: a rejected detection
                    continue
            tags.append(Detection(int(tag_id), corners, poses, errors))
        return Detections(frame.seq, frame.t_capture, tags)

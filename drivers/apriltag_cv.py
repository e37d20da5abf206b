"""AprilTag detection with OpenCV's ArUco module, and the tag pose by IPPE.

Corners come out in our convention (drivers/tag_conventions.py): OpenCV's pixel-centre convention and
corner order. `corner_refine`:
- `"edges"` (default): cv2's CORNER_REFINE_SUBPIX, then each corner re-made as the intersection of lines
  fitted to the four outer border edges (`refine_corners_on_edges`): far more precise than cornerSubPix
  alone on rendered tags, for little more time (bench/bench_render_detect.py prints both);
- `"subpix"`: cornerSubPix only (docs/facts/sim-vision-notes.md);
- `"apriltag"`: cv2's AprilTag refinement (slower), which reports +0.5 px, corrected in tag_conventions.
The pose X_CT comes from `cv2.solvePnPGeneric` with `SOLVEPNP_IPPE_SQUARE`; both solutions of the
planar ambiguity are kept, best (lowest reprojection error) first, because fronto-parallel views flip
between them (sim-vision-notes.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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
_BAND = 2  # adjacent columns (rows) summed into one edge profile: halves the clipped noise's share


def to_gray(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Grayscale of an RGB (HxWx3) or mono (HxW) image."""
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    raise InputError(f"detector: expected a mono or RGB image, got shape {image.shape}")


def _edge_points(gray: NDArray[np.uint8], corners: Array, camera: PinholeCamera,
                 cells: int) -> tuple[Array, NDArray[np.intp]] | None:
    """Points on the black border's four outer edges (pixels, (N, 2)) and the side of each (N,): side k
    runs from corner k to corner k+1. An edge within 45° of horizontal is crossed by pixel columns, any
    other by pixel rows; along the side but its last 5 % (at least 4 px) at either corner, the edge's
    crossing of each band of `_BAND` columns (rows) is the centroid of the rises (dark inside to light
    outside) of their summed pixel values. On a pixel-area sampled (or symmetrically blurred) straight
    edge that centroid is exactly the crossing at the band's centre (summation by parts: Σ rise·midpoint
    = step · mean position of the edge across the band), so no interpolation is needed. On 60 random
    rendered views at 1280x800: 0.0027 px mean corner RMS, where bilinear profiles along the normal of
    the middle 70 % gave 0.0048 (the middle 70 % here: 0.0041; the lines' slopes are what the longer
    reach pins down), in a third of the time. Profiles take the pixels within 0.35 cell + 1 px of the
    side across it (what bilinear profiles of 0.35 cell touch), at most 2.5 px: neither the data cells
    nor the far side of the quiet zone enter them, and sensor noise in their flat tails stays small
    (2.5 rather than 3 px: 0.016 px instead of 0.020 at σ = 8 grey levels). None when a side has fewer
    than 4 such points."""
    sides = _side_steps(corners, camera, cells)
    counts = [len(s.steps) for s in sides]
    if min(counts) < 4:
        return None
    side = np.repeat(np.arange(4), counts)
    i = np.concatenate([s.steps for s in sides])  # band centres along each side
    q_line = np.concatenate([s.guide for s in sides])  # the side's q (across it) at each band centre
    sign, reach, across_rows = (np.array(v)[side] for v in zip(*[(s.sign, s.reach, s.across_rows)
                                                                    for s in sides], strict=True))
    k_max = int(np.ceil(reach.max())) + 1
    offsets = np.arange(-k_max, k_max + 1)
    q0 = np.rint(q_line)
    # pixel (row, col) of offset 0 in the band's first column (row), and the index steps across and along
    first = i - (_BAND - 1) / 2
    row0, col0 = np.where(across_rows, q0, first), np.where(across_rows, first, q0)
    pad = k_max + _BAND
    y0, x0 = int(row0.min()) - pad, int(col0.min()) - pad
    y1, x1 = int(row0.max()) + pad + 1, int(col0.max()) + pad + 1
    patch = _patch(gray, y0, x0, y1, x1)
    width = x1 - x0
    across_step = np.where(across_rows, width, 1)
    index = ((row0 - y0) * width + (col0 - x0)).astype(np.intp)
    index = index[:, None] + across_step[:, None] * offsets  # (N, S) in the band's first column (row)
    along_step = (width + 1 - across_step)[:, None]
    profiles = patch.take(index).astype(np.float32)
    for b in range(1, _BAND):  # a loop: numpy's reduce over a short last axis costs 10x more
        profiles += patch.take(index + b * along_step)
    profiles /= _BAND
    inside = np.abs(q0[:, None] + offsets - q_line[:, None]) <= reach[:, None]  # (N, S): within reach
    rise = np.diff(profiles, axis=1) * sign[:, None]  # dark inside to light outside
    rise = np.where(inside[:, 1:] & inside[:, :-1] & (rise > 0), rise, 0.0)
    weight = rise.sum(axis=1)
    contrast = np.where(inside, profiles, -1.0).max(axis=1) - np.where(inside, profiles, 256.0).min(axis=1)
    good = (contrast > 20.0) & (weight > 0)
    if np.any(np.bincount(side[good], minlength=4) < 4):
        return None
    crossing = q0[good] + (rise[good] @ ((offsets[:-1] + offsets[1:]) / 2)) / weight[good]
    along = i[good]
    rows_first = across_rows[good]
    points = np.stack([np.where(rows_first, along, crossing), np.where(rows_first, crossing, along)], axis=1)
    return points, side[good]


@dataclass(frozen=True)
class _SideSteps:
    steps: Array  # band centres along the side (x for a side within 45° of horizontal, else y)
    guide: Array  # the side's other coordinate at each
    sign: float  # +1 when the outward normal points to increasing q
    reach: float  # profile half-length in q (px)
    across_rows: bool  # stepped along x with profiles along y


def _side_steps(corners: Array, camera: PinholeCamera, cells: int) -> list[_SideSteps]:
    """Where `_edge_points` crosses each of the four sides."""
    pts = corners.tolist()
    cx, cy = (sum(p[0] for p in pts) / 4, sum(p[1] for p in pts) / 4)
    ideal = camera.undistort_pixels(corners) if camera.has_distortion else None
    out = []
    for k in range(4):
        (ax, ay), (bx, by) = pts[k], pts[(k + 1) % 4]
        dx, dy = bx - ax, by - ay
        length = math.hypot(dx, dy)
        if not length > 8.0:  # a side this short has no band clear of its corners
            return [_SideSteps(np.empty(0), np.empty(0), 1.0, 1.0, True)] * 4
        across_rows = abs(dx) >= abs(dy)  # mostly horizontal: stepped along x, profiles along y (rows)
        a_p, a_q, d_p, d_q = (ax, ay, dx, dy) if across_rows else (ay, ax, dy, dx)
        n_q = -d_p / length if across_rows else d_p / length  # the unit normal (dy, −dx)/|d|, q component
        if dy * ((ax + bx) / 2 - cx) - dx * ((ay + by) / 2 - cy) < 0:  # outward: away from the centre
            n_q = -n_q
        end = max(0.05, 4.0 / length)  # clear of the corners by 5 % of the side, at least 4 px
        lo, hi = sorted((a_p + end * d_p, a_p + (1.0 - end) * d_p))
        steps = np.arange(math.ceil(lo), math.floor(hi) + 2.0 - _BAND, _BAND) + (_BAND - 1) / 2
        if ideal is None:
            guide = a_q + (steps - a_p) * (d_q / d_p)
        else:  # the distorted image of the straight side
            curve = _side_image(ideal[k], ideal[(k + 1) % 4], camera)
            if not across_rows:
                curve = curve[:, ::-1]
            order = np.argsort(curve[:, 0])
            guide = np.interp(steps, curve[order, 0], curve[order, 1])
        reach = min(2.5, 0.35 * length / cells + 1.0) / abs(n_q)  # across the edge, over q
        out.append(_SideSteps(steps, guide, 1.0 if n_q > 0 else -1.0, reach, across_rows))
    return out


def _patch(gray: NDArray[np.uint8], y0: int, x0: int, y1: int, x1: int) -> NDArray[np.uint8]:
    """gray[y0:y1, x0:x1] as a contiguous array, the image's edge pixels repeated where it reaches out."""
    h, w = gray.shape
    inner = gray[max(y0, 0) : min(y1, h), max(x0, 0) : min(x1, w)]
    if y0 >= 0 and x0 >= 0 and y1 <= h and x1 <= w:
        return np.ascontiguousarray(inner)
    return np.pad(inner, ((max(-y0, 0), max(y1 - h, 0)), (max(-x0, 0), max(x1 - w, 0))), mode="edge")


def _side_image(a: Array, b: Array, camera: PinholeCamera) -> Array:
    """Pixels along the image of the straight side from undistorted pixels a to b: the chord itself
    without distortion, else 9 points of the distorted curve (a 360 px side near the image corner bows
    2 px from its chord at k1 = −0.15, nearly the profiles' reach)."""
    if not camera.has_distortion:
        return np.stack([a, b])
    t = np.linspace(0.0, 1.0, 9)[:, None]
    return camera.normalized_to_pixels(camera.pixels_to_normalized(a + t * (b - a), undistort=False))


def _fit_lines(points: Array, side: NDArray[np.intp]) -> tuple[Array, Array]:
    """Total least squares line (mean point, unit direction) of each side's points: (4, 2) and (4, 2)."""
    n = np.bincount(side, minlength=4).astype(float)
    mean = np.stack([np.bincount(side, points[:, j], 4) for j in (0, 1)], axis=1) / n[:, None]
    r = points - mean[side]
    sxx, syy, sxy = (np.bincount(side, v, 4) for v in (r[:, 0] ** 2, r[:, 1] ** 2, r[:, 0] * r[:, 1]))
    angle = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # the scatter matrix's major axis
    return mean, np.stack([np.cos(angle), np.sin(angle)], axis=1)


def refine_corners_on_edges(gray: NDArray[np.uint8], corners: Array, camera: PinholeCamera,
                            cells: int = 8) -> Array:
    """Corners as intersections of lines fitted to the four outer border edges (what AprilTag's own
    edge refinement does). Lines are fitted in undistorted pixels, corners distorted back. cornerSubPix
    alone is biased about 0.17 px towards the tag centre on a step corner; this fit is within 0.01 px on
    rendered tags. Falls back to the given corners when an edge is not found."""
    corners = np.asarray(corners, dtype=float)
    found = _edge_points(gray, corners, camera, cells) if np.all(np.isfinite(corners)) else None
    if found is None:
        return corners
    points, side = found
    if camera.has_distortion:
        points = camera.undistort_pixels(points)
    mean, direction = (a.tolist() for a in _fit_lines(points, side))
    refined = []
    for k in range(4):  # corner k joins side k−1 (from corner k−1) and side k: m1 + t d1 = m2 + s d2
        (m1x, m1y), (d1x, d1y), (m2x, m2y), (d2x, d2y) = mean[k - 1], direction[k - 1], mean[k], direction[k]
        cross = d1x * d2y - d1y * d2x
        if cross == 0.0:  # parallel sides: no corner
            return corners
        t = ((m2x - m1x) * d2y - (m2y - m1y) * d2x) / cross
        refined.append((m1x + t * d1x, m1y + t * d1y))
    out = np.array(refined)
    if camera.has_distortion:
        out = camera.normalized_to_pixels(camera.pixels_to_normalized(out, undistort=False))
    shift = np.hypot(*(out - corners).T)
    if not np.all(np.isfinite(shift)) or np.max(shift) > EDGE_MAX_SHIFT_PX:
        return corners
    return out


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
    for some fronto-parallel tags centred on the principal point (some views between 0.25 and 0.45 m);
    SQPNP (one solution) stands in then. Empty when neither gives a
    finite pose: the detection has no pose (ArucoTagDetector drops it)."""
    corners = np.asarray(corners, dtype=float)
    if not np.all(np.isfinite(corners)):
        return [], []
    found = _solve(corners, tag_size_m, camera, cv2.SOLVEPNP_IPPE_SQUARE)
    if not found:
        found = _solve(corners, tag_size_m, camera, cv2.SOLVEPNP_SQPNP)
    found.sort(key=lambda item: item[0])
    return [X for _, X in found], [e for e, _ in found]


def finish_detection(gray: NDArray[np.uint8] | None, tag_id: int, corners: Array, camera: PinholeCamera,
                     cells: int, tag_size_m: float | None) -> Detection | None:
    """A found marker as a Detection: its corners (our convention) refined on its edges when `gray` is
    given, and both IPPE poses when its size is; None when no solver gives a finite pose (a rejected
    detection). One place for every detector that finds corners (this one, the OAK's node)."""
    if gray is not None:
        corners = refine_corners_on_edges(gray, corners, camera, cells)
    if tag_size_m is None:
        return Detection(tag_id, corners, [], [])
    poses, errors = tag_poses_CT(corners, tag_size_m, camera)
    return Detection(tag_id, corners, poses, errors) if poses else None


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
        self._refine = (method, int(subpix_window))
        self._dictionary = marker_dictionary(family)
        self._detector = cv2.aruco.ArucoDetector(self._dictionary, self._parameters())
        self.family = family
        self.cells = marker_cells(family)
        self.tag_size_m = float(tag_size_m)
        self.tag_sizes_m = {int(k): float(v) for k, v in (tag_sizes_m or {}).items()}
        self.compute_pose = compute_pose
        self.fit_edges = corner_refine == "edges"

    def _parameters(self) -> cv2.aruco.DetectorParameters:
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod, params.cornerRefinementWinSize = self._refine
        params.cornerRefinementMaxIterations = 50
        params.cornerRefinementMinAccuracy = 0.01
        # OpenCV 5's default (0.125) lets the outline of the white quiet zone (tag on a darker
        # background) shadow the tag itself; when that outline then touches the image border both are
        # lost. 0.05 (OpenCV 4's value) missed none of 360 close views where 0.125 missed 21.
        params.minMarkerDistanceRate = 0.05
        return params

    def detect(self, frame: Frame) -> Detections:
        return self._detect(frame, self._detector)

    def detect_sized(self, frame: Frame, side_px: float) -> Detections:
        """`detect` in a frame (a search window) whose tags' sides are about `side_px` long: one adaptive
        threshold pass instead of the full search's three, with the largest of its window sizes (3, 13,
        23 px) within 4 cells of the tag, and contours shorter than half or longer than twice the expected
        perimeter skipped. That pass's corners are the full search's: on 240 rendered views (cells of 4
        to 36 px) 23 px gave the same cv2 corners for 197 of the 202 with cells over 6 px, 13 px for all
        38 under 6 px. On the ROI benchmark's windows at 1280x800: 0.4 ms in cv2 instead of 1.3."""
        params = self._parameters()
        sizes = range(params.adaptiveThreshWinSizeMin, params.adaptiveThreshWinSizeMax + 1,
                      params.adaptiveThreshWinSizeStep)
        size = max((s for s in sizes if s <= 4.0 * side_px / self.cells), default=sizes[0])
        params.adaptiveThreshWinSizeMin = params.adaptiveThreshWinSizeMax = size
        longest = float(max(frame.image.shape[:2]))  # the rates are relative to the image's longer side
        params.minMarkerPerimeterRate = 0.5 * 4.0 * side_px / longest
        params.maxMarkerPerimeterRate = max(2.0 * 4.0 * side_px / longest, params.minMarkerPerimeterRate)
        return self._detect(frame, cv2.aruco.ArucoDetector(self._dictionary, params))

    def _detect(self, frame: Frame, detector: cv2.aruco.ArucoDetector) -> Detections:
        gray = to_gray(frame.image)
        corners_list, ids, _ = detector.detectMarkers(gray)
        tags: list[Detection] = []
        for raw, tag_id in zip(corners_list, [] if ids is None else ids.ravel(), strict=True):
            size = self.tag_sizes_m.get(int(tag_id), self.tag_size_m) if self.compute_pose else None
            tag = finish_detection(gray if self.fit_edges else None, int(tag_id),
                                   to_opencv_corners(raw, self._convention), frame.camera, self.cells, size)
            if tag is not None:
                tags.append(tag)
        return Detections(frame.seq, frame.t_capture, tags)

"""AprilTag detection with OpenCV's ArUco module, and the tag pose by IPPE.

Corners come out in our convention (drivers/tag_conventions.py): OpenCV's pixel-centre convention and
corner order. With `corner_refine="subpix"` (the default: 1.5 ms at 640x480, 0.14 px RMS on rendered
tags, docs/facts/sim-vision-notes.md) OpenCV needs no correction; `"apriltag"` refinement reports
+0.5 px and is corrected in tag_conventions. The pose X_CT comes from `cv2.solvePnPGeneric` with
`SOLVEPNP_IPPE_SQUARE`; both solutions of the planar ambiguity are kept, best (lowest reprojection
error) first, because fronto-parallel views flip between them (sim-vision-notes.md).
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from drivers.interfaces import Detection, Detections, Frame
from drivers.tag_conventions import (
    OPENCV_APRILTAG_REFINE,
    OPENCV_SUBPIX,
    CornerConvention,
    tag_corners_T,
    to_opencv_corners,
)
from servo.camera import PinholeCamera
from servo.errors import ConfigError
from servo.se3 import make_pose

Array = NDArray[np.float64]

__all__ = ["ArucoTagDetector", "tag_corners_T"]

FAMILIES = {
    "36h11": cv2.aruco.DICT_APRILTAG_36h11,
    "36h10": cv2.aruco.DICT_APRILTAG_36h10,
    "25h9": cv2.aruco.DICT_APRILTAG_25h9,
    "16h5": cv2.aruco.DICT_APRILTAG_16h5,
}
_REFINE: dict[str, tuple[int, CornerConvention]] = {
    "subpix": (cv2.aruco.CORNER_REFINE_SUBPIX, OPENCV_SUBPIX),
    "apriltag": (cv2.aruco.CORNER_REFINE_APRILTAG, OPENCV_APRILTAG_REFINE),
    "contour": (cv2.aruco.CORNER_REFINE_CONTOUR, OPENCV_SUBPIX),
    "none": (cv2.aruco.CORNER_REFINE_NONE, OPENCV_SUBPIX),
}


def to_gray(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Grayscale of an RGB (HxWx3) or mono (HxW) image."""
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    raise ConfigError(f"detector: expected a mono or RGB image, got shape {image.shape}")


def tag_poses_CT(
    corners: Array, tag_size_m: float, camera: PinholeCamera
) -> tuple[list[Array], list[float]]:
    """Both IPPE solutions X_CT for our-convention corners, best first, with their reprojection errors
    (RMS corner distance, px)."""
    n, rvecs, tvecs, errors = cv2.solvePnPGeneric(
        tag_corners_T(tag_size_m), corners.reshape(4, 1, 2), camera.K, np.asarray(camera.dist, float),
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    # OpenCV's error is the RMS over the 8 coordinates; ours is the RMS corner distance: × √2
    found = [
        (float(errors[i].ravel()[0]) * np.sqrt(2.0), make_pose(cv2.Rodrigues(rvecs[i])[0], tvecs[i].ravel()))
        for i in range(int(n))
    ]
    found.sort(key=lambda item: item[0])
    return [X for _, X in found], [e for e, _ in found]


class ArucoTagDetector:
    """`Detector` for AprilTags (or any cv2 AprilTag dictionary) of one known size.

    `subpix_window` is the half-size (px) of the cornerSubPix search window: 4 gave the lowest corner
    error on 25 random rendered views (0.21 px mean RMS; 0.24 with 2, 0.21 with 5 to 10). What is left
    is a bias of cornerSubPix on a step corner: about 0.17 px towards the tag centre on a frontal view
    (the rendered edges themselves sit within 0.01 px of the projected ones)."""

    def __init__(
        self,
        family: str = "36h11",
        tag_size_m: float = 0.1,
        corner_refine: str = "subpix",
        subpix_window: int = 4,
        compute_pose: bool = True,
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
        self._detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(FAMILIES[family]), params)
        self.family = family
        self.tag_size_m = float(tag_size_m)
        self.compute_pose = compute_pose

    def detect(self, frame: Frame) -> Detections:
        corners_list, ids, _ = self._detector.detectMarkers(to_gray(frame.image))
        tags: list[Detection] = []
        for raw, tag_id in zip(corners_list, [] if ids is None else ids.ravel(), strict=True):
            corners = to_opencv_corners(raw, self._convention)
            poses, errors = ([], [])
            if self.compute_pose:
                poses, errors = tag_poses_CT(corners, self.tag_size_m, frame.camera)
            tags.append(Detection(int(tag_id), corners, poses, errors))
        return Detections(frame.seq, frame.t_capture, tags)

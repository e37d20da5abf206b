"""The one place where detectors' corner conventions are turned into ours (docs/architecture.md).

Ours (drivers/interfaces.py `Detection`): OpenCV's pixel-centre convention (pixel (0, 0) is the centre of
the top-left pixel) and OpenCV's corner order: top-left, top-right, bottom-right, bottom-left of the
marker as drawn by `cv2.aruco.generateImageMarker`. The tag frame T and the corners' coordinates in it
are the pure core's (servo/target.py `tag_corners_T`).

Other detectors, measured in docs/facts/sim-vision-notes.md ("Conventions that must be normalised"):
- cv2 `CORNER_REFINE_APRILTAG`, pupil_apriltags and depthai's AprilTag node report corners +0.5 px
  from the pixel-centre convention (cv2 `CORNER_REFINE_SUBPIX` does not);
- AprilTag-library detectors see an OpenCV-drawn tag rotated 180° in-plane: pupil `corners[i]` is
  OpenCV corner `[1, 0, 3, 2][i]`; depthai `topLeft, topRight, bottomRight, bottomLeft` are OpenCV
  corners 2, 3, 0, 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.servo.errors import InputError

Array = NDArray[np.float64]


# Tag families by their AprilTag names, as OpenCV's predefined dictionaries (drawer and detector agree).
APRILTAG_DICTIONARIES = {
    "36h11": cv2.aruco.DICT_APRILTAG_36h11,
    "36h10": cv2.aruco.DICT_APRILTAG_36h10,
    "25h9": cv2.aruco.DICT_APRILTAG_25h9,
    "16h5": cv2.aruco.DICT_APRILTAG_16h5,
}
# OpenCV's ArUco dictionaries: aruco_<n>x<n>_<count>, the MIP 36h12 set and the original ArUco one.
ARUCO_DICTIONARIES = {
    **{f"aruco_{n}x{n}_{count}": getattr(cv2.aruco, f"DICT_{n}X{n}_{count}")
       for n in (4, 5, 6, 7) for count in (50, 100, 250, 1000)},
    "aruco_mip_36h12": cv2.aruco.DICT_ARUCO_MIP_36h12,
    "aruco_original": cv2.aruco.DICT_ARUCO_ORIGINAL,
}
MARKER_DICTIONARIES = {**APRILTAG_DICTIONARIES, **ARUCO_DICTIONARIES}


def marker_dictionary(family: str) -> cv2.aruco.Dictionary:
    """OpenCV's dictionary of an AprilTag family or ArUco dictionary name; InputError when unknown."""
    if family not in MARKER_DICTIONARIES:
        raise InputError(f"unknown tag family {family!r} (known: {', '.join(MARKER_DICTIONARIES)})")
    return cv2.aruco.getPredefinedDictionary(MARKER_DICTIONARIES[family])


def marker_cells(family: str) -> int:
    """Cells across a marker of `family`: its data bits plus the one-cell black border on each side."""
    return int(marker_dictionary(family).markerSize) + 2


def dictionary_size(family: str) -> int:
    """How many ids `family` has (ids 0 … size − 1)."""
    return int(marker_dictionary(family).bytesList.shape[0])


def marker_image(family: str, tag_id: int, cell_px: int, quiet_px: int = 0) -> NDArray[np.uint8]:
    """The marker as drawn by `cv2.aruco.generateImageMarker` (what our corner order refers to), `cell_px`
    pixels per cell, one-cell border, inside a white quiet zone `quiet_px` wide: the one drawing of a
    marker (simulator textures, printable boards, calibration targets). Its top-left black corner is our
    corner 0, at pixel edge (quiet_px, quiet_px); the marker's outer edge is cells × cell_px wide."""
    if not 0 <= tag_id < dictionary_size(family):
        raise InputError(f"tag id {tag_id} is not in {family} (ids 0..{dictionary_size(family) - 1})")
    side = marker_cells(family) * int(cell_px)
    marker = cv2.aruco.generateImageMarker(marker_dictionary(family), int(tag_id), side, borderBits=1)
    q = int(quiet_px)
    return cv2.copyMakeBorder(marker, q, q, q, q, cv2.BORDER_CONSTANT, value=255)


@dataclass(frozen=True)
class CornerConvention:
    """How a detector reports corners: `theirs_of_ours[i]` is the index in its list of our corner i;
    `pixel_offset` is what it adds to pixel-centre coordinates."""

    name: str
    theirs_of_ours: tuple[int, int, int, int]
    pixel_offset: float


OPENCV_SUBPIX = CornerConvention("opencv-subpix", (0, 1, 2, 3), 0.0)
OPENCV_APRILTAG_REFINE = CornerConvention("opencv-apriltag-refine", (0, 1, 2, 3), 0.5)
# pupil corners[i] = ours[[1, 0, 3, 2][i]]; the permutation is its own inverse
PUPIL_APRILTAGS = CornerConvention("pupil-apriltags", (1, 0, 3, 2), 0.5)
# depthai (topLeft, topRight, bottomRight, bottomLeft) = ours (2, 3, 0, 1): ours[0] is their [2], …
DEPTHAI_APRILTAG = CornerConvention("depthai-apriltag", (2, 3, 0, 1), 0.5)


def to_opencv_corners(corners: ArrayLike, convention: CornerConvention) -> Array:
    """A detector's (4, 2) corners in our order and pixel convention."""
    corners = np.asarray(corners, dtype=float).reshape(-1, 2)
    if corners.shape != (4, 2):
        raise InputError(f"a tag has 4 corners, the {convention.name} detector gave {corners.shape[0]}")
    return corners[list(convention.theirs_of_ours)] - convention.pixel_offset

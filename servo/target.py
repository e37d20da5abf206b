"""Target geometry: the fiducial tag the camera servos on, in its own frame T.

The tag frame T has its origin at the tag centre, x right, y up, z out of the tag towards the viewer
(OpenCV's ArUco convention). Its corners, in our corner order (top-left, top-right, bottom-right,
bottom-left of the marker as drawn by `cv2.aruco.generateImageMarker`), are at (−s/2, s/2, 0),
(s/2, s/2, 0), (s/2, −s/2, 0), (−s/2, −s/2, 0): the order `cv2.SOLVEPNP_IPPE_SQUARE` requires.
How each detector's corner order and pixel offset map onto this order is drivers/tag_conventions.py.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def tag_corners_T(tag_size_m: float) -> Array:
    """(4, 3) corners of a tag of side `tag_size_m` (outer edge of the black border) in its frame T,
    in our corner order."""
    h = float(tag_size_m) / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])

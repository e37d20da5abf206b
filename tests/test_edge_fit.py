"""The detector's edge fit (drivers/apriltag_cv.refine_corners_on_edges) against a closed form: a dark
square drawn by exact pixel-area coverage (16x16 supersampling), whose corners the fit must recover from
starts scattered like cornerSubPix's."""

from __future__ import annotations

import numpy as np

from vservo.drivers.apriltag_cv import refine_corners_on_edges
from vservo.servo.camera import PinholeCamera

CAMERA = PinholeCamera(100.0, 100.0, 47.5, 47.5, 96, 96)


def _square_image(corners: np.ndarray, ss: int = 16, dark: int = 50, light: int = 210) -> np.ndarray:
    """uint8 image, pixel centres at integers: each pixel the area-weighted mean of dark inside the convex
    quadrilateral `corners` and light outside."""
    h, w = CAMERA.height, CAMERA.width
    X, Y = np.meshgrid((np.arange(w * ss) + 0.5) / ss - 0.5, (np.arange(h * ss) + 0.5) / ss - 0.5)
    inside = np.ones(X.shape, dtype=bool)
    centre = corners.mean(axis=0)
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        n = np.array([b[1] - a[1], a[0] - b[0]])
        inside &= ((X - a[0]) * n[0] + (Y - a[1]) * n[1]) * np.sign(n @ (centre - a)) > 0
    cover = inside.reshape(h, ss, w, ss).mean(axis=(1, 3))
    return np.rint(light + (dark - light) * cover).astype(np.uint8)


def _turned_square(deg: float, half: float, centre: tuple[float, float]) -> np.ndarray:
    th = np.deg2rad(deg)
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    return np.array([[-half, -half], [half, -half], [half, half], [-half, half]]) @ R.T + np.array(centre)


def test_corners_of_an_area_sampled_square_are_recovered_to_a_few_thousandths_of_a_pixel() -> None:
    rng = np.random.default_rng(0)
    # at 0° the sides sit on the supersampling grid (x.25, x.75), so the image is exact there too
    for deg in (0.0, 20.0, 44.0, 63.0):  # sides crossed by columns, rows, and near the 45° switch
        truth = _turned_square(deg, 30.0, (48.25, 47.75))
        image = _square_image(truth)
        start = truth + rng.normal(0.0, 0.3, truth.shape)
        refined = refine_corners_on_edges(image, start, CAMERA)
        assert np.max(np.linalg.norm(refined - truth, axis=1)) < 0.005, deg


def test_the_given_corners_come_back_when_no_edge_can_be_fitted() -> None:
    truth = _turned_square(10.0, 30.0, (48.25, 47.75))
    image = _square_image(truth)
    for corners in (np.full((4, 2), np.nan),  # no corners
                    truth - 50.0,  # mostly off the image: sides without contrast
                    _turned_square(0.0, 3.0, (48.0, 48.0))):  # sides too short for a band clear of corners
        np.testing.assert_array_equal(refine_corners_on_edges(image, corners, CAMERA), corners)

"""Depth and pose for the laws (servo/estimation.py): IPPE solution choice, per-corner depth from a depth
image, ray–plane depth and pose refinement on image points."""

from __future__ import annotations

import numpy as np
import pytest

from vservo.servo.errors import InputError
from vservo.servo.estimation import (
    PoseSelector,
    depths_from_image,
    depths_from_model,
    depths_on_plane,
    refine_pose,
)
from vservo.servo.se3 import exp_so3, make_pose, pose_distance, transform_points

pytestmark = pytest.mark.numerics  # results decided by rounding: .ci/run reruns them

TAG = np.array([[-0.05, 0.05, 0], [0.05, 0.05, 0], [0.05, -0.05, 0], [-0.05, -0.05, 0]])


def _mirror_pair(tilt_deg: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The two IPPE-like solutions of a near-frontal tag: tilts of ±α about the tag's x axis."""
    jitter = rng.normal(0, 0.2, 3)
    A = make_pose(exp_so3(np.deg2rad(np.array([tilt_deg, 0, 0]) + jitter)), [0.0, 0.0, 0.6])
    B = make_pose(exp_so3(np.deg2rad(np.array([-tilt_deg, 0, 0]) + jitter)), [0.0, 0.0, 0.6])
    return A, B


def test_pose_selector_is_consistent_over_time() -> None:
    rng = np.random.default_rng(1)
    sel = PoseSelector(ambiguity_ratio=4.0)
    A, B = _mirror_pair(3.0, rng)
    first = sel.choose([A, B], [0.10, 0.12])
    assert first is not None and np.allclose(first, A)
    for _ in range(10):  # the detector now ranks B first, by a small margin: keep A's branch
        A, B = _mirror_pair(3.0, rng)
        chosen = sel.choose([B, A], [0.10, 0.12])
        assert pose_distance(chosen, A)[1] < 1e-9
    A, B = _mirror_pair(3.0, rng)
    assert np.allclose(sel.choose([B, A], [0.05, 0.9]), B)  # the image clearly says B: switch
    sel.reset()
    assert np.allclose(sel.choose([A, B], [0.3, 0.2]), B)
    with pytest.raises(InputError):
        sel.choose([])


def test_depths_from_image_median_and_holes() -> None:
    h, w = 48, 64
    v, u = np.mgrid[0:h, 0:w]
    D = (0.5 + 0.001 * u + 0.002 * v).astype(np.float32)  # a tilted plane
    D[10:15, 10:15] = np.nan
    D[30, 40] = 0.0
    Z = depths_from_image(D, np.array([[20.2, 20.4], [40.0, 30.0], [12.0, 12.0], [63.0, 47.0]]), window=2)
    assert Z[0] == pytest.approx(0.5 + 0.02 + 0.04, abs=1e-6)
    assert Z[1] == pytest.approx(0.5 + 0.04 + 0.06, abs=2e-3)  # the hole at the centre is skipped
    assert np.isnan(Z[2])
    assert Z[3] == pytest.approx(0.5 + 0.001 * 62 + 0.002 * 46, abs=2e-3)  # clipped window at the corner


def test_depths_on_plane_match_the_model() -> None:
    X_CT = make_pose(exp_so3([0.3, -0.2, 0.5]), [0.02, -0.03, 0.5])
    p = transform_points(X_CT, TAG)
    np.testing.assert_allclose(depths_on_plane(p[:, :2] / p[:, 2:], X_CT), depths_from_model(X_CT, TAG))
    edge_on = make_pose(exp_so3([np.pi / 2, 0, 0]), [0.0, 0.0, 0.5])
    with pytest.raises(InputError, match="parallel"):
        depths_on_plane(np.array([[0.0, 0.0]]), edge_on)


def test_refine_pose_recovers_the_truth() -> None:
    X_true = make_pose(exp_so3([0.2, -0.3, 0.4]), [0.03, -0.01, 0.45])
    p = transform_points(X_true, TAG)
    start = X_true @ make_pose(exp_so3([0.05, 0.03, -0.04]), [0.01, -0.01, 0.02])
    X = refine_pose(start, TAG, p[:, :2] / p[:, 2:])
    dt, dr = pose_distance(X, X_true)
    assert dt < 1e-8 and dr < 1e-8

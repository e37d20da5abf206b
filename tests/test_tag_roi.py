"""ROI tracking in the detector (issue 12, item 3) on MuJoCo-rendered frames against the ground truth:
the window gives the full-frame edge fit's corners, and the full frame is searched when the tag jumps out
of the window or was lost."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from vservo.drivers.apriltag_cv import ArucoTagDetector
from vservo.drivers.tag_roi import RoiTagDetector
from vservo.servo.se3 import exp_so3, make_pose, transform_points
from vservo.servo.target import tag_corners_T
from vservo.servo.ur5e import fk

pytestmark = pytest.mark.sim
TAG = 0.1


@pytest.fixture(scope="module")
def render():
    from vservo.sim_backends import ur5e_mjcf
    from vservo.sim_backends.sim_camera import SimCamera

    q = ur5e_mjcf.Q_VIEW.copy()
    cam = SimCamera(lambda: q, width=640, height=480, tag_size_m=TAG, rate_hz=1e6)
    X_BC = fk(q) @ cam.X_EC
    seq = iter(range(10**6))

    def shot(X_CT):
        cam.set_tag_pose(X_BC @ X_CT)
        k = next(seq)
        frame = replace(cam.read(timeout=5.0), t_capture=k / 120.0, seq=k)
        return frame, cam.camera.project(transform_points(X_CT, tag_corners_T(TAG)))

    yield shot
    cam.close()


def _pose(k: int, dx: float = 0.0):
    R = np.diag([1.0, -1.0, -1.0]) @ exp_so3([0.2 + 0.004 * k, -0.1, 0.3 + 0.01 * k])
    return make_pose(R, [0.01 + 0.0008 * k + dx, -0.01, 0.4 - 0.002 * k])


def _rms(a, b) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def test_window_gives_the_full_frame_edge_fit_corners(render):
    shots = [render(_pose(k)) for k in range(12)]
    full, roi = ArucoTagDetector(tag_size_m=TAG), RoiTagDetector(ArucoTagDetector(tag_size_m=TAG), tag_id=0)
    for frame, truth in shots:
        a, b = full.detect(frame).find(0), roi.detect(frame).find(0)
        assert a is not None and b is not None
        assert np.max(np.abs(a.corners - b.corners)) < 1e-3
        assert _rms(b.corners, truth) < 0.02
        for X_a, X_b in zip(a.poses_CT, b.poses_CT, strict=True):  # the crop's camera gives the same pose
            np.testing.assert_allclose(X_b, X_a, atol=1e-6)
    assert roi.stats.window == len(shots) - 1 and roi.stats.full_no_track == 1


def test_commanded_twist_moves_the_window_with_the_tag(render):
    """A fast sideways jump the corners' own velocity cannot predict is found in the window when the
    camera twist that caused it is noted (u̇ = L_px V_C)."""
    roi = RoiTagDetector(ArucoTagDetector(tag_size_m=TAG), tag_id=0)
    X0 = _pose(0)
    roi.detect(render(X0)[0])
    dt = 1 / 120.0
    v = np.array([-0.5, 0.0, 0.0, 0.0, 0.0, 0.0])  # camera moves −x at 0.5 m/s: the tag moves +x in C
    roi.note_twist(v)
    X1 = make_pose(X0[:3, :3], X0[:3, 3] + np.array([0.5 * dt * 16, 0.0, 0.0]))  # 16 frames
    roi._last_t -= 15 * dt  # the frame arrives 16 periods later (15 dropped)
    frame, truth = render(X1)
    tag = roi.detect(frame).find(0)
    assert tag is not None and _rms(tag.corners, truth) < 0.02
    assert roi.stats.window == 1 and roi.stats.full_window_failed == 0


def test_full_frame_when_the_tag_jumps_out_of_the_window_or_is_lost(render):
    roi = RoiTagDetector(ArucoTagDetector(tag_size_m=TAG), tag_id=0)
    roi.detect(render(_pose(0))[0])
    frame, truth = render(_pose(1, dx=0.12))  # 12 cm sideways in one frame: far outside the window
    tag = roi.detect(frame).find(0)
    assert tag is not None and _rms(tag.corners, truth) < 0.02
    assert roi.stats.full_window_failed == 1 and roi.stats.window == 0
    hidden = make_pose(np.eye(3), [0.0, 0.0, -1.0])  # behind the camera: not in the image
    assert roi.detect(render(hidden)[0]).find(0) is None
    frame, truth = render(_pose(2))
    assert _rms(roi.detect(frame).find(0).corners, truth) < 0.02
    assert roi.stats.full_no_track == 2  # the first frame and the one after the loss


def test_a_window_searched_for_a_tag_of_known_size_gives_the_full_searchs_corners(render):
    """ArucoTagDetector.detect_sized (one threshold pass, perimeter bounds from the expected side) on the
    window around tags from 0.2 to 1.3 m (sides 30–200 px): the full search's corners to 1e-3 px; a side
    given three times too long or too short finds nothing (the bounds are the given size's)."""
    det = ArucoTagDetector(tag_size_m=TAG)
    rng = np.random.default_rng(4)
    for z in np.linspace(0.2, 1.3, 23):
        tilt = exp_so3(rng.uniform(-0.35, 0.35, 3))
        R = np.diag([1.0, -1.0, -1.0]) @ tilt @ exp_so3([0.0, 0.0, rng.uniform(-3.0, 3.0)])
        frame, truth = render(make_pose(R, [*rng.uniform(-0.03, 0.03, 2), z]))
        full = det.detect(frame).find(0)
        assert full is not None
        side = float(np.mean(np.linalg.norm(truth - np.roll(truth, 1, axis=0), axis=1)))
        x0, y0 = np.maximum(np.floor(truth.min(axis=0) - max(24.0, 0.25 * side)).astype(int), 0)
        x1, y1 = np.ceil(truth.max(axis=0) + max(24.0, 0.25 * side)).astype(int)
        cam = frame.camera
        cam = replace(cam, cx=cam.cx - x0, cy=cam.cy - y0, width=x1 - x0, height=y1 - y0)
        window = replace(frame, image=frame.image[y0:y1, x0:x1], camera=cam)
        tag = det.detect_sized(window, side).find(0)
        assert tag is not None, z
        np.testing.assert_allclose(tag.corners + np.array([x0, y0]), full.corners, atol=1e-3, err_msg=z)
        assert det.detect_sized(window, 3.0 * side).tags == []
        assert det.detect_sized(window, side / 3.0).tags == []

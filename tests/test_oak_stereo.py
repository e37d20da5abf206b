"""OAK stereo, host side (no device here): the rectified rig from a calibration, the left/right ImgFrames
of one exposure as one Frame, and depthai's AprilTag node (a host-only pipeline) detecting the tag in
both views of a rectified pair, corners matched by id and order, triangulating to f b / d."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

dai = pytest.importorskip("depthai")

from tests.test_oak_driver import CAM, drawn_tag_frames  # noqa: E402
from vservo.drivers.oak import (  # noqa: E402
    HostAprilTagDetector,
    stereo_frame_from_imgframes,
    stereo_rig_from_calibration,
)
from vservo.servo.errors import HardwareError  # noqa: E402
from vservo.servo.stereo import rectified_baseline, triangulate  # noqa: E402

B_CM = 7.5  # the OAK-D's baseline


def _calibration(baseline_cm: float = B_CM):
    calib = dai.CalibrationHandler()
    K_left = [[790.0, 0.0, 650.0], [0.0, 791.0, 395.0], [0.0, 0.0, 1.0]]
    K_right = [[801.5, 0.0, 641.25], [0.0, 802.0, 399.75], [0.0, 0.0, 1.0]]
    calib.setCameraIntrinsics(dai.CameraBoardSocket.CAM_B, K_left, 1280, 800)
    calib.setCameraIntrinsics(dai.CameraBoardSocket.CAM_C, K_right, 1280, 800)
    R = cv2.Rodrigues(np.array([0.002, -0.004, 0.001]))[0]  # the raw pair is slightly verged
    calib.setCameraExtrinsics(dai.CameraBoardSocket.CAM_B, dai.CameraBoardSocket.CAM_C, R.tolist(),
                              [-baseline_cm, 0.03, -0.02])
    return calib


def test_rectified_rig_from_the_device_calibration(tmp_path) -> None:
    """Both rectified views get the right camera's intrinsics at the requested size; X_RL is the shift by
    the calibrated baseline, so the disparity law accepts the pair (a parallel rig)."""
    path = tmp_path / "calib.json"
    _calibration().eepromToJsonFile(str(path))
    cam, X_RL = stereo_rig_from_calibration(dai.CalibrationHandler(str(path)), 640, 400)
    np.testing.assert_allclose([cam.fx, cam.fy, cam.cx, cam.cy], [400.75, 401.0, 320.625, 199.875], rtol=1e-6)
    assert (cam.width, cam.height) == (640, 400) and not cam.has_distortion
    b = np.linalg.norm([B_CM, 0.03, -0.02]) / 100
    np.testing.assert_allclose(X_RL, np.array([[1, 0, 0, -b], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
                               rtol=1e-6)
    assert rectified_baseline(X_RL, cam, cam) == pytest.approx(b, rel=1e-6)
    with pytest.raises(HardwareError, match="no usable stereo calibration"):
        stereo_rig_from_calibration(dai.CalibrationHandler(), 640, 400)


def _imgframe(gray: np.ndarray, seq: int):
    img = dai.ImgFrame()
    img.setCvFrame(np.ascontiguousarray(gray), dai.ImgFrame.Type.GRAY8)
    img.setSequenceNum(seq)
    return img


def test_host_apriltag_node_in_both_views_triangulates_the_drawn_disparity() -> None:
    """A rectified pair drawn with a disparity of d = 24 px (the right view is the left one shifted
    left): the tag found in both by the host AprilTag node, corners matched by order, triangulate to
    Z = f b / d for every corner."""
    d = 24
    left = cv2.cvtColor(drawn_tag_frames(1)[0].image, cv2.COLOR_RGB2GRAY)
    right = np.full_like(left, 200)
    right[:, :-d] = left[:, d:]
    X_RL = np.eye(4)
    X_RL[0, 3] = -B_CM / 100
    frame = stereo_frame_from_imgframes(_imgframe(left, 7), _imgframe(right, 7), CAM, X_RL)
    assert frame.seq == frame.right.seq == 7 and frame.right.camera == CAM
    host = HostAprilTagDetector(quad_decimate=1)
    try:
        tl, tr = host.detect(frame).find(5), host.detect(frame.right).find(5)
    finally:
        host.close()
    assert tl is not None and tr is not None
    np.testing.assert_allclose(tl.corners - tr.corners, [[d, 0]] * 4, atol=0.05)  # matched by order
    P, _ = triangulate(tl.corners, frame.camera, tr.corners, frame.right.camera, frame.X_RL)
    np.testing.assert_allclose(P[:, 2], CAM.fx * B_CM / 100 / d, rtol=3e-3)


def test_a_pair_of_two_exposures_is_refused() -> None:
    gray = np.zeros((4, 6), np.uint8)
    with pytest.raises(HardwareError, match="not one exposure"):
        stereo_frame_from_imgframes(_imgframe(gray, 3), _imgframe(gray, 4), CAM, np.eye(4))

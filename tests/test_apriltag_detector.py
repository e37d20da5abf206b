"""The ArUco/IPPE tag detector on rendered frames, judged against the ground truth the renderer used:
corners against PinholeCamera.project(tag_corners_T) at the true X_CT, poses against X_CT. That the
corners match in order proves the renderer, the detector and tag_corners_T share one tag frame."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vservo.drivers.apriltag_cv import ArucoTagDetector
from vservo.drivers.interfaces import Frame
from vservo.drivers.tag_conventions import (
    DEPTHAI_APRILTAG,
    OPENCV_APRILTAG_REFINE,
    PUPIL_APRILTAGS,
    to_opencv_corners,
)
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import ConfigError, InputError
from vservo.servo.se3 import exp_so3, make_pose, pose_distance, transform_points
from vservo.servo.target import tag_corners_T
from vservo.servo.ur5e import fk
from vservo.sim_backends import ur5e_mjcf
from vservo.sim_backends.sim_camera import SettableJoints, SimCamera

pytestmark = pytest.mark.sim

TAG_SIZE = 0.1
R_FACING = np.diag([1.0, -1.0, -1.0])  # tag facing the camera, upright


def _X_CT(theta_u_deg: tuple[float, float, float], p_CT: tuple[float, float, float]) -> np.ndarray:
    return make_pose(R_FACING @ exp_so3(np.deg2rad(theta_u_deg)), p_CT)


VIEWS = {
    "frontal": _X_CT((0, 0, 0), (0.0, 0.0, 0.35)),
    "tilted-30-about-x": _X_CT((30, 0, 0), (0.02, 0.01, 0.4)),
    "tilted-30-about-y": _X_CT((0, -30, 0), (-0.02, 0.03, 0.4)),
    "rotated-70": _X_CT((0, 0, 70), (-0.03, 0.02, 0.3)),
    "near-rotated-150": _X_CT((-15, 10, 150), (0.0, 0.0, 0.2)),
    "far-off-centre": _X_CT((10, 15, -40), (0.08, -0.06, 0.6)),
}


@pytest.fixture(scope="module")
def joints() -> SettableJoints:
    return SettableJoints(ur5e_mjcf.Q_VIEW)


@pytest.fixture(scope="module")
def cam(joints: SettableJoints):
    camera = SimCamera(joints, tag_size_m=TAG_SIZE, rate_hz=1000.0)
    yield camera
    camera.close()


@pytest.fixture(scope="module")
def detector() -> ArucoTagDetector:
    return ArucoTagDetector("36h11", tag_size_m=TAG_SIZE)


def _show(cam: SimCamera, joints: SettableJoints, X_CT: np.ndarray):
    """Places the tag at X_CT from the camera at the current joints; returns a frame and true corners."""
    cam.set_tag_pose_from_camera(X_CT, joints.q)
    frame = cam.read(timeout=1.0)
    truth = cam.camera.project(transform_points(cam.true_X_CT(joints.q), tag_corners_T(TAG_SIZE)))
    return frame, truth


def _rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


@pytest.mark.parametrize("view", list(VIEWS), ids=list(VIEWS))
def test_corners_and_ippe_pose_match_the_truth(
    cam: SimCamera, joints: SettableJoints, detector: ArucoTagDetector, view: str
) -> None:
    # the Detector contract, by behaviour (not by isinstance on a runtime-checkable Protocol, which only
    # sees that a method named detect exists): Detections of this frame, with its seq and capture time
    frame, truth = _show(cam, joints, VIEWS[view])
    detections = detector.detect(frame)
    assert (detections.frame_seq, detections.t_capture) == (frame.seq, frame.t_capture)
    assert [d.tag_id for d in detections.tags] == [0]
    tag = detections.find(0)
    assert _rms(tag.corners, truth) < 0.1  # edge-line fit (the default)
    assert len(tag.poses_CT) == 2 and tag.reprojection_errors_px == sorted(tag.reprojection_errors_px)
    dp, dtheta = pose_distance(cam.true_X_CT(joints.q), tag.poses_CT[0])
    assert dp < 1e-3 and np.rad2deg(dtheta) < 0.5
    # the best solution explains the corners it came from
    reprojected = cam.camera.project(transform_points(tag.poses_CT[0], tag_corners_T(TAG_SIZE)))
    assert _rms(reprojected, tag.corners) == pytest.approx(tag.reprojection_errors_px[0], abs=1e-6)


@pytest.mark.parametrize("view", list(VIEWS), ids=list(VIEWS))
def test_subpix_only_corners_are_within_a_third_of_a_pixel(
    cam: SimCamera, joints: SettableJoints, view: str
) -> None:
    frame, truth = _show(cam, joints, VIEWS[view])
    tag = ArucoTagDetector(tag_size_m=TAG_SIZE, corner_refine="subpix").detect(frame).find(0)
    assert _rms(tag.corners, truth) < 0.3
    dp, dtheta = pose_distance(cam.true_X_CT(joints.q), tag.poses_CT[0])
    assert dp < 5e-3 and np.rad2deg(dtheta) < 2.0


def _through_lens(frame: Frame, lens: PinholeCamera) -> Frame:
    """A rendered (ideal pinhole) frame resampled into a distorted one: each distorted pixel takes the
    ideal image at its undistorted position."""
    v, u = np.mgrid[0 : lens.height, 0 : lens.width].astype(float)
    source = lens.undistort_pixels(np.stack([u.ravel(), v.ravel()], axis=1)).astype(np.float32)
    warped = cv2.remap(frame.image, source[:, 0].reshape(u.shape), source[:, 1].reshape(u.shape),
                       cv2.INTER_LINEAR)
    return Frame(warped, frame.t_capture, frame.seq, lens)


def test_lens_distortion_is_handled_in_the_edge_fit_and_the_pose(
    cam: SimCamera, joints: SettableJoints, detector: ArucoTagDetector
) -> None:
    """Resample a rendered (ideal pinhole) frame into a distorted one: each distorted pixel takes the
    ideal image at its undistorted position. Corners must then match the distorted projection."""
    ideal = cam.camera
    lens = PinholeCamera(ideal.fx, ideal.fy, ideal.cx, ideal.cy, ideal.width, ideal.height,
                         (-0.15, 0.08, 0.001, -0.0008, 0.0))
    frame, _ = _show(cam, joints, _X_CT((20, -10, 35), (0.1, 0.06, 0.35)))  # off-centre: strong distortion
    distorted = _through_lens(frame, lens)
    truth = lens.project(transform_points(cam.true_X_CT(joints.q), tag_corners_T(TAG_SIZE)))
    assert _rms(truth, ideal.project(transform_points(cam.true_X_CT(joints.q), tag_corners_T(TAG_SIZE)))) > 3
    tag = detector.detect(distorted).find(0)
    assert _rms(tag.corners, truth) < 0.1
    dp, dtheta = pose_distance(cam.true_X_CT(joints.q), tag.poses_CT[0])
    assert dp < 1e-3 and np.rad2deg(dtheta) < 0.5


def test_a_side_bowed_by_distortion_is_fitted_along_its_curved_image(
    joints: SettableJoints, detector: ArucoTagDetector
) -> None:
    """A 0.1 m tag 0.21 m from a 1280x800 camera, tilted 32°: sides of 290–360 px, which k1 = −0.15 bows
    up to 2 px away from their chords, nearly the edge profiles' reach. The edge fit samples each side
    along its distorted image: corners within 0.05 px (along the chords: 0.40 px off)."""
    big = SimCamera(joints, width=1280, height=800, tag_size_m=TAG_SIZE, rate_hz=1000.0)
    try:
        spin = exp_so3([0.0, 0.0, np.deg2rad(41.17)])
        tilt = exp_so3(np.deg2rad([-32.16, 16.24, 0.0]))
        X_CT = make_pose(R_FACING @ tilt @ spin, [-0.0189, 0.0088, 0.208])
        frame, _ = _show(big, joints, X_CT)
    finally:
        big.close()
    ideal = big.camera
    lens = PinholeCamera(ideal.fx, ideal.fy, ideal.cx, ideal.cy, ideal.width, ideal.height,
                         (-0.15, 0.08, 0.001, -0.0008, 0.0))
    truth = lens.project(transform_points(X_CT, tag_corners_T(TAG_SIZE)))
    tag = detector.detect(_through_lens(frame, lens)).find(0)
    assert tag is not None
    assert np.max(np.linalg.norm(tag.corners - truth, axis=1)) < 0.05


def test_arm_motion_moves_the_view_as_fk_predicts(cam: SimCamera, joints: SettableJoints, detector) -> None:
    """Tag fixed in the base, arm moved: MuJoCo's rendered view agrees with servo.ur5e.fk."""
    cam.set_tag_pose(fk(ur5e_mjcf.Q_VIEW) @ cam.X_EC @ VIEWS["frontal"])
    try:
        for dq in ([0.05, 0, 0, 0, 0, 0], [0, 0.04, -0.06, 0.1, 0, 0], [0, 0, 0, 0, 0.1, 0.5]):
            joints.q = ur5e_mjcf.Q_VIEW + np.asarray(dq)
            frame = cam.read(timeout=1.0)
            truth = cam.camera.project(transform_points(cam.true_X_CT(joints.q), tag_corners_T(TAG_SIZE)))
            assert _rms(detector.detect(frame).find(0).corners, truth) < 0.3
    finally:
        joints.q = ur5e_mjcf.Q_VIEW.copy()


def test_no_tag_in_view_gives_no_detection(cam: SimCamera, joints: SettableJoints, detector) -> None:
    frame, truth = _show(cam, joints, _X_CT((0, 0, 0), (0.5, 0.0, 0.35)))  # well left of the image
    assert not np.any(cam.camera.in_image(truth))
    assert detector.detect(frame).tags == []


def test_noisy_frames_still_give_the_tag(joints: SettableJoints, detector) -> None:
    noisy = SimCamera(joints, tag_size_m=TAG_SIZE, rate_hz=1000.0, noise_std=8.0, seed=1)
    try:
        frame, truth = _show(noisy, joints, VIEWS["tilted-30-about-x"])
        assert frame.image.std() > 0
        tag = detector.detect(frame).find(0)
        assert tag is not None and _rms(tag.corners, truth) < 0.15
    finally:
        noisy.close()


def test_apriltag_refinement_is_half_a_pixel_off_and_corrected(
    cam: SimCamera, joints: SettableJoints
) -> None:
    """sim-vision-notes.md: CORNER_REFINE_APRILTAG reports +0.5 px; tag_conventions removes it."""
    frame, truth = _show(cam, joints, VIEWS["tilted-30-about-x"])
    tag = ArucoTagDetector(tag_size_m=TAG_SIZE, corner_refine="apriltag").detect(frame).find(0)
    assert _rms(tag.corners, truth) < 0.3
    raw = tag.corners + OPENCV_APRILTAG_REFINE.pixel_offset
    assert _rms(raw, truth) > 0.5


def test_apriltag_library_corner_orders_map_to_ours() -> None:
    ours = np.array([[10.0, 20.0], [30.0, 20.0], [30.0, 40.0], [10.0, 40.0]])  # TL, TR, BR, BL as drawn
    # sim-vision-notes.md: pupil corners[i] = OpenCV corner [1, 0, 3, 2][i] (+0.5 px) …
    pupil = ours[[1, 0, 3, 2]] + 0.5
    np.testing.assert_allclose(to_opencv_corners(pupil, PUPIL_APRILTAGS), ours)
    # … and depthai's (topLeft, topRight, bottomRight, bottomLeft) are OpenCV corners 2, 3, 0, 1
    depthai = ours[[2, 3, 0, 1]] + 0.5
    np.testing.assert_allclose(to_opencv_corners(depthai, DEPTHAI_APRILTAG), ours)
    with pytest.raises(InputError, match="4 corners"):
        to_opencv_corners(ours[:3], DEPTHAI_APRILTAG)


def _depthai_host_apriltag(gray: np.ndarray, monkeypatch: pytest.MonkeyPatch) -> list[tuple[int, np.ndarray]]:
    """(id, corners as depthai lists them: topLeft, topRight, bottomRight, bottomLeft) from depthai's
    AprilTag node run on the host (no device needed, sim-vision-notes.md)."""
    monkeypatch.setenv("DEPTHAI_LEVEL", "off")
    dai = pytest.importorskip("depthai")
    pipeline = dai.Pipeline(False)
    node = pipeline.create(dai.node.AprilTag)
    node.setRunOnHost(True)
    node.initialConfig.setFamily(dai.AprilTagConfig.Family.TAG_36H11)
    node.initialConfig.quadDecimate = 1
    images, results = node.inputImage.createInputQueue(), node.out.createOutputQueue()
    pipeline.start()
    try:
        image = dai.ImgFrame()
        image.setCvFrame(gray, dai.ImgFrame.Type.GRAY8)
        images.send(image)
        tags = results.get().aprilTags
        return [
            (t.id, np.array([[c.x, c.y] for c in (t.topLeft, t.topRight, t.bottomRight, t.bottomLeft)]))
            for t in tags
        ]
    finally:
        pipeline.stop()
        pipeline.wait()


def test_depthai_corner_convention_on_a_rendered_tag(
    cam: SimCamera, joints: SettableJoints, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An independent detector (the AprilTag library inside depthai) on our rendered tag: after
    tag_conventions.DEPTHAI_APRILTAG its corners are ours, in our order and pixel convention."""
    frame, truth = _show(cam, joints, VIEWS["rotated-70"])
    found = _depthai_host_apriltag(cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY), monkeypatch)
    assert [tag_id for tag_id, _ in found] == [0]
    corners = to_opencv_corners(found[0][1], DEPTHAI_APRILTAG)
    assert _rms(corners, truth) < 0.1
    assert _rms(found[0][1], truth) > 10  # their raw order is not ours


def test_unknown_family_or_refinement_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="tag family"):
        ArucoTagDetector("41h12", tag_size_m=TAG_SIZE)
    with pytest.raises(ConfigError, match="corner_refine"):
        ArucoTagDetector(tag_size_m=TAG_SIZE, corner_refine="magic")


# camera distances (m) at which IPPE_SQUARE returned NaN poses and errors for the rendered corners of a
# frontal tag centred on the principal point (a scan of 0.250–0.399 m in 1 mm steps; 0.312 with the
# bilinear edge fit before, these with the pixel-band fit)
FRONTAL_CENTRED_NAN_Z = (0.262, 0.314, 0.316, 0.317, 0.333)


def test_a_frontal_tag_centred_on_the_principal_point_gets_a_finite_pose(
    cam: SimCamera, joints: SettableJoints, detector: ArucoTagDetector
) -> None:
    """Issue 9 item 2: IPPE_SQUARE's NaN pose (and NaN error, which passed the outlier check) is not a
    pose: the detector falls back to SQPNP, and the pose it returns matches the truth."""
    hit = 0
    for z in FRONTAL_CENTRED_NAN_Z:
        frame, truth = _show(cam, joints, _X_CT((0, 0, 0), (0.0, 0.0, z)))
        tag = detector.detect(frame).find(0)
        assert tag is not None
        _, _, _, raw_errors = cv2.solvePnPGeneric(
            tag_corners_T(TAG_SIZE), tag.corners.reshape(4, 1, 2), frame.camera.K,
            np.asarray(frame.camera.dist, float), flags=cv2.SOLVEPNP_IPPE_SQUARE)
        hit += not np.all(np.isfinite(raw_errors))
        assert tag.poses_CT and all(np.all(np.isfinite(X)) for X in tag.poses_CT)
        assert all(np.isfinite(e) and e < 0.1 for e in tag.reprojection_errors_px)
        dp, dtheta = pose_distance(cam.true_X_CT(joints.q), tag.poses_CT[0])
        assert dp < 1e-3 and np.rad2deg(dtheta) < 0.5
        assert _rms(tag.corners, truth) < 0.1
    assert hit, "IPPE no longer returns NaN at these distances: rescan FRONTAL_CENTRED_NAN_Z"


def test_edge_fit_lands_on_the_edges_when_cornersubpix_starts_far_off(
    cam: SimCamera, joints: SettableJoints, detector: ArucoTagDetector
) -> None:
    """A small tilted tag (1 m, 41 px wide, ±1.8 px sampling band per side) where cornerSubPix puts a
    corner 1.5 px off: one edge fit from those corners leaves that corner 0.22 px off (the view of the
    right camera that failed tests/test_stereo_sim.py); fitting again from the fitted corners (the
    first moved a corner by more than a fifth of the band), within 0.12 px."""
    frame, truth = _show(cam, joints, _X_CT((7.536, -16.639, 8.868), (-0.026563, -0.047163, 1.0)))
    subpix = ArucoTagDetector(tag_size_m=TAG_SIZE, corner_refine="subpix").detect(frame).find(0)
    assert np.max(np.linalg.norm(subpix.corners - truth, axis=1)) > 1.0
    tag = detector.detect(frame).find(0)
    assert np.max(np.linalg.norm(tag.corners - truth, axis=1)) < 0.12

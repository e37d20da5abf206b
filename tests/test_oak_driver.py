"""OAK driver: the no-device path fails fast and clearly; the host-side half (AprilTag node on replayed
frames, calibration JSON, ImgFrame conversion) against OpenCV and closed forms."""

from __future__ import annotations

import datetime
import time
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

dai = pytest.importorskip("depthai")

from vservo.drivers.apriltag_cv import ArucoTagDetector  # noqa: E402
from vservo.drivers.interfaces import Frame  # noqa: E402
from vservo.drivers.oak import (  # noqa: E402
    HostAprilTagDetector,
    OakCamera,
    OakSettings,
    camera_from_calibration,
    detections_from_apriltags,
    frame_from_imgframe,
    load_calibration,
    open_oak_camera,
)
from vservo.drivers.recording import Recorder, read_recording  # noqa: E402
from vservo.drivers.recording import channels as ch  # noqa: E402
from vservo.drivers.recording.replay import ReplayCamera  # noqa: E402
from vservo.servo.camera import PinholeCamera  # noqa: E402
from vservo.servo.errors import ConfigError, HardwareError  # noqa: E402

FIXTURES = Path(__file__).resolve().parent / "fixtures"
CAM = PinholeCamera(500.0, 500.0, 319.5, 239.5, 640, 480)


def no_device() -> bool:
    return not dai.Device.getAllAvailableDevices()


@pytest.mark.skipif(not no_device(), reason="an OAK device is attached")
@pytest.mark.parametrize("how", ["settings", "config"])
def test_no_device_fails_within_2_s_with_one_clear_line(how):
    t0 = time.monotonic()
    with pytest.raises(HardwareError) as info:
        if how == "settings":
            OakCamera(OakSettings(640, 480, 30.0))
        else:
            open_oak_camera(SimpleNamespace(device="", width=640, height=480, rate_hz=30.0))
    elapsed = time.monotonic() - t0
    assert elapsed < 2.0, f"no-device path took {elapsed:.2f} s"  # required: never the 11.5 s search
    assert info.value.reason == "camera-unavailable"
    assert info.value.message.startswith("OAK camera: no device found")
    assert "\n" not in info.value.message


def drawn_tag_frames(n: int = 4) -> list[Frame]:
    """RGB frames of tag 5 drawn by OpenCV under a perspective, slightly blurred."""
    marker = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11),
                                           5, 160, borderBits=1)
    marker = cv2.copyMakeBorder(marker, 40, 40, 40, 40, cv2.BORDER_CONSTANT, value=255)
    src = np.float32([[0, 0], [239, 0], [239, 239], [0, 239]])
    frames = []
    for i in range(n):
        dst = np.float32([[180 + 9 * i, 110], [430, 120 + 5 * i], [445 - 4 * i, 370], [170, 355 - 6 * i]])
        H = cv2.getPerspectiveTransform(src, dst)
        gray = cv2.warpPerspective(marker, H, (640, 480), flags=cv2.INTER_CUBIC, borderValue=200)
        gray = cv2.GaussianBlur(gray, (3, 3), 0.6)
        frames.append(Frame(cv2.cvtColor(gray, cv2.COLOR_GRAY2RGB), 1.0 + i / 30, i, CAM))
    return frames


def _drawn_recording(tmp_path: Path) -> tuple[Path, int]:
    path = tmp_path / "frames.mcap"
    with Recorder(path, image_encoding="raw") as rec:
        for f in drawn_tag_frames():
            rec.write(ch.FRAME, f.t_capture, f)
    return path, 5


@pytest.mark.parametrize("source", ["sim-fixture", "drawn"])
def test_host_apriltag_node_on_replayed_frames_agrees_with_cv2(tmp_path, source):
    """The depthai AprilTag node (run on the host) and the OpenCV detector, on frames replayed from a
    recording (the committed simulator run, or perspective-drawn tags), give the same corners to < 0.5 px
    once tag_conventions has put depthai's corners into our order and pixel convention."""
    if source == "sim-fixture":
        path, tag_id = FIXTURES / "sim_ibvs_raw.mcap", 0
    else:
        path, tag_id = _drawn_recording(tmp_path)
    camera = ReplayCamera(read_recording(path))
    ours = ArucoTagDetector(tag_size_m=0.1)
    host = HostAprilTagDetector(quad_decimate=1)
    compared, worst = 0, 0.0
    try:
        while camera.remaining:
            frame = camera.read(0.1)
            if source == "sim-fixture" and frame.seq % 3:
                continue  # every third frame is enough
            a, b = host.detect(frame), ours.detect(frame)
            assert a.frame_seq == frame.seq and a.t_capture == frame.t_capture
            ta, tb = a.find(tag_id), b.find(tag_id)
            assert ta is not None and tb is not None
            worst = max(worst, float(np.max(np.linalg.norm(ta.corners - tb.corners, axis=1))))
            compared += 1
    finally:
        host.close()
    assert compared >= 4
    assert worst < 0.5, worst


def test_without_the_convention_correction_the_corners_disagree():
    """The correction is needed: depthai's raw corner i is not OpenCV's corner i."""
    frame = drawn_tag_frames(1)[0]
    fake = SimpleNamespace(aprilTags=[SimpleNamespace(
        id=5, **{k: SimpleNamespace(x=float(x), y=float(y)) for k, (x, y) in zip(
            ("topLeft", "topRight", "bottomRight", "bottomLeft"),
            [(300.5, 300.5), (200.5, 300.5), (200.5, 200.5), (300.5, 200.5)], strict=True)})])
    d = detections_from_apriltags(fake, frame.seq, frame.t_capture).find(5)
    # their bottomRight (200.5, 200.5) is our corner 0 (top-left as drawn), minus 0.5 px
    np.testing.assert_array_equal(d.corners, [[200, 200], [300, 200], [300, 300], [200, 300]])


def test_calibration_json_round_trip(tmp_path):
    K = [[801.5, 0.0, 641.25], [0.0, 802.0, 399.75], [0.0, 0.0, 1.0]]
    dist = [-0.12, 0.031, 0.0008, -0.0004, 0.002]
    calib = dai.CalibrationHandler()
    calib.setCameraIntrinsics(dai.CameraBoardSocket.CAM_A, K, 1280, 800)
    calib.setDistortionCoefficients(dai.CameraBoardSocket.CAM_A, [*dist] + [0.0] * 9)
    path = tmp_path / "calib.json"
    calib.eepromToJsonFile(str(path))
    cam = camera_from_calibration(load_calibration(str(path)), "CAM_A", 1280, 800)
    # depthai stores float32
    np.testing.assert_allclose(cam.K, K, rtol=1e-7)
    np.testing.assert_allclose(cam.dist, dist, rtol=1e-6)
    assert (cam.width, cam.height) == (1280, 800)
    # half size: depthai scales K by the size ratio
    half = camera_from_calibration(load_calibration(str(path)), "CAM_A", 640, 400)
    np.testing.assert_allclose([half.fx, half.fy, half.cx, half.cy],
                               [801.5 / 2, 802.0 / 2, 641.25 / 2, 399.75 / 2], rtol=1e-6)
    with pytest.raises(ConfigError, match="OAK calibration file not found"):
        load_calibration(str(tmp_path / "none.json"))


def test_rational_distortion_is_refused_not_silently_dropped():
    calib = dai.CalibrationHandler()
    calib.setCameraIntrinsics(dai.CameraBoardSocket.CAM_A, [[800, 0, 640], [0, 800, 400], [0, 0, 1]],
                              1280, 800)
    calib.setDistortionCoefficients(dai.CameraBoardSocket.CAM_A, [-0.1, 0.01, 0, 0, 0, 0.3] + [0.0] * 8)
    with pytest.raises(HardwareError, match=r"k4\.\.τy"):
        camera_from_calibration(calib, "CAM_A", 1280, 800)


def test_imgframe_to_frame_colour_order_time_seq_and_depth():
    bgr = np.zeros((4, 6, 3), np.uint8)
    bgr[..., 0], bgr[..., 1], bgr[..., 2] = 10, 20, 30
    img = dai.ImgFrame()
    img.setCvFrame(bgr, dai.ImgFrame.Type.RGB888i)
    img.setTimestamp(datetime.timedelta(seconds=12.345))
    img.setSequenceNum(41)
    depth = dai.ImgFrame()
    depth.setFrame(np.full((4, 6), 1234, np.uint16))
    depth.setType(dai.ImgFrame.Type.RAW16)
    depth.setWidth(6)
    depth.setHeight(4)
    cam = PinholeCamera(5.0, 5.0, 2.5, 1.5, 6, 4)
    f = frame_from_imgframe(img, depth, camera=cam)
    assert f.image.shape == (4, 6, 3) and f.image[0, 0].tolist() == [30, 20, 10]  # RGB
    assert f.seq == 41 and f.t_capture == pytest.approx(12.345, abs=1e-6) and f.camera == cam
    assert f.depth_m.dtype == np.float32 and float(f.depth_m[2, 3]) == pytest.approx(1.234, rel=1e-6)
    gray = dai.ImgFrame()
    gray.setCvFrame(np.arange(24, dtype=np.uint8).reshape(4, 6), dai.ImgFrame.Type.GRAY8)
    g = frame_from_imgframe(gray, camera=cam)
    assert g.image.shape == (4, 6) and g.image.tolist() == np.arange(24).reshape(4, 6).tolist()


def test_depthai_clock_is_the_host_monotonic_clock():
    """t_capture from getTimestamp is comparable with time.monotonic (both steady_clock)."""
    before = time.monotonic()
    now = dai.Clock.now().total_seconds()
    after = time.monotonic()
    assert before - 1e-3 <= now <= after + 1e-3


OAK_120 = ["camera.driver=oak", "camera.oak_socket=CAM_B", "camera.width=1280", "camera.height=800",
           "camera.rate_hz=120"]


@pytest.mark.parametrize(("overrides", "message"), [
    (["camera.oak_socket=CAM_B"], "camera.oak_socket: 'CAM_B' needs camera.driver: oak"),
    (["camera.tag_detector=oak-device"], "camera.tag_detector: 'oak-device' needs camera.driver: oak"),
    ([*OAK_120[:-1], "camera.rate_hz=130"],
     "camera.rate_hz: 130 fps is over the CAM_B mono camera's 129 fps"),
    ([*OAK_120[:2], "camera.width=640", "camera.height=480"],
     "640x480 is not a mode of the CAM_B mono camera"),
    ([*OAK_120, "camera.stereo=true"], "camera.stereo uses CAM_B and CAM_C as a pair"),
    ([*OAK_120, "camera.tag_detector=oak-device", "target.family=aruco_4x4_50"],
     "the OAK's AprilTag node knows 36h11"),
    ([*OAK_120, "camera.tag_detector=oak-device", "camera.roi_tracking=true"],
     "not with camera.roi_tracking"),
])
def test_oak_camera_keys_are_checked_at_load(overrides: list[str], message: str) -> None:
    """The mono camera's modes and top rates, and the device's AprilTag node, are refused at load with
    one line each, not when the device refuses the pipeline."""
    from vservo.daemon.config import load_config

    sim = Path(__file__).resolve().parents[1] / "config" / "sim.yaml"
    with pytest.raises(ConfigError) as info:
        load_config(sim, overrides)
    assert message in info.value.message and "\n" not in info.value.message
    good = load_config(sim, [*OAK_120, "camera.tag_detector=oak-device"])
    cc = good.camera
    assert (cc.oak_socket, cc.tag_detector, cc.rate_hz) == ("CAM_B", "oak-device", 120)


def test_device_tags_are_refined_on_the_host_like_the_opencv_detector_and_never_paired_with_another_frame():
    """camera.tag_detector: oak-device: the device's AprilTag result (here the same node run on the host,
    decimate 2 as on the device) for the frame read, corners refined by the host's edge fit: they agree
    with the OpenCV detector's edge-fitted corners far better than the node's own, with a pose; a result
    that belongs to another frame gives no tags (a hold), never corners of the wrong image."""
    from vservo.drivers.oak_tags import DeviceTagDetector

    camera = ReplayCamera(read_recording(FIXTURES / "sim_ibvs_raw.mcap"))
    node = HostAprilTagDetector(quad_decimate=2)
    ours = ArucoTagDetector(tag_size_m=0.1)
    result: dict[str, object] = {}
    device = DeviceTagDetector(lambda: result.get("tags"), tag_size_m=0.1)
    raw_err, refined_err, compared = [], [], 0
    try:
        while camera.remaining and compared < 12:
            frame = camera.read(0.1)
            if frame.seq % 4:
                continue
            result["tags"] = node.detect(frame)
            got, ref = device.detect(frame).find(0), ours.detect(frame).find(0)
            raw = result["tags"].find(0)
            assert got is not None and ref is not None and raw is not None
            assert got.poses_CT and np.allclose(got.poses_CT[0][:3, 3], ref.poses_CT[0][:3, 3], atol=1e-3)
            raw_err.append(float(np.max(np.linalg.norm(raw.corners - ref.corners, axis=1))))
            refined_err.append(float(np.max(np.linalg.norm(got.corners - ref.corners, axis=1))))
            compared += 1
        result["tags"] = node.detect(frame)
        other = Frame(image=frame.image, t_capture=frame.t_capture, seq=frame.seq + 1, camera=frame.camera)
        assert device.detect(other).tags == []
        result["tags"] = None  # a group that came without the tag result
        assert device.detect(frame).tags == []
    finally:
        node.close()
    assert compared >= 6
    assert max(refined_err) < 0.02, refined_err
    assert max(refined_err) < 0.5 * max(raw_err), (raw_err, refined_err)

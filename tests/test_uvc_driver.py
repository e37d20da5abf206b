"""UVC driver: open failures, intrinsics from calibration files (ours and OpenCV's, through the one reader
calib/calibration_file.py), and the capture path on a video file written with OpenCV."""

from __future__ import annotations

import json
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import yaml

from vservo.calib.calibration_file import camera_of
from vservo.drivers.uvc import UvcCamera, open_uvc_camera, scale_camera
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import ConfigError, HardwareError, InputError

CAM = PinholeCamera(610.0, 612.0, 318.2, 241.7, 640, 480, (-0.11, 0.07, 0.001, -0.0005, 0.01))


def test_missing_device_index_fails_with_one_line_and_no_opencv_warnings(capfd):
    with pytest.raises(HardwareError, match=r"UVC camera 57: cannot open") as info:
        UvcCamera("57", CAM)
    assert info.value.reason == "camera-unavailable"
    assert "WARN" not in capfd.readouterr().err


def test_missing_device_path(tmp_path):
    with pytest.raises(HardwareError, match="no such device or file"):
        UvcCamera(str(tmp_path / "video9"), CAM)


def test_uvc_needs_a_calibration_file():
    cc = SimpleNamespace(device="0", width=640, height=480, rate_hz=30.0, calibration_file=None)
    with pytest.raises(ConfigError, match=r"camera\.calibration_file: required"):
        open_uvc_camera(cc, camera_of(cc.calibration_file))


@pytest.mark.parametrize("fmt", ["yaml", "json", "nested-yaml", "opencv"])
def test_intrinsics_from_calibration_files(tmp_path, fmt):
    if fmt == "opencv":  # written by OpenCV itself, as calibrateCamera tools do
        path = tmp_path / "calib.yml"
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", CAM.width)
        fs.write("image_height", CAM.height)
        fs.write("camera_matrix", CAM.K)
        fs.write("distortion_coefficients", np.asarray(CAM.dist).reshape(1, 5))
        fs.release()
    elif fmt == "json":
        path = tmp_path / "calib.json"
        path.write_text(json.dumps(CAM.to_dict()))
    else:
        path = tmp_path / "calib.yaml"
        path.write_text(yaml.safe_dump({"camera": CAM.to_dict()} if fmt == "nested-yaml" else CAM.to_dict()))
    assert camera_of(path) == CAM


def test_scaled_intrinsics_agree_with_resizing_the_image():
    """A point projected by the half-size camera lands where the full-size pixel lands after a resize
    by 1/2 in the pixel-centre convention: u' = (u + 0.5)/2 − 0.5."""
    half = scale_camera(CAM, 320, 240, "test")
    p_C = np.array([[0.1, -0.05, 0.8], [-0.2, 0.1, 1.5], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(half.project(p_C), (CAM.project(p_C) + 0.5) / 2 - 0.5, atol=1e-12)
    with pytest.raises(ConfigError, match="another aspect ratio"):
        scale_camera(CAM, 640, 360, "calib.yaml")


def test_bad_calibration_files_name_file_and_key(tmp_path):
    with pytest.raises(InputError, match="calibration file not found"):
        camera_of(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"fx": 1.0, "fy": 1.0, "cx": 0.0, "width": 640, "height": 480}))
    with pytest.raises(InputError, match=r"bad.yaml: camera: cy: missing"):
        camera_of(bad)


COLOURS_RGB = [(200, 30, 30), (30, 200, 30), (30, 30, 200), (220, 220, 40)]


@pytest.fixture
def video(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (160, 120))
    assert writer.isOpened()
    for rgb in COLOURS_RGB:
        writer.write(np.full((120, 160, 3), rgb[::-1], np.uint8))  # OpenCV writes BGR
    writer.release()
    return path


def test_frames_from_a_video_file_are_rgb_in_order_then_a_clear_end(video):
    cam = scale_camera(CAM, 160, 120, "test")
    uvc = UvcCamera(str(video), cam)
    try:
        frames = []
        with pytest.raises(HardwareError, match="stopped delivering frames") as info:
            while True:
                frames.append(uvc.read(5.0))
        assert info.value.reason == "camera-lost"
    finally:
        uvc.close()
    assert frames and all(f.camera == cam and f.image.shape == (120, 160, 3) for f in frames)
    seqs = [f.seq for f in frames]
    assert seqs == sorted(set(seqs))
    times = [f.t_capture for f in frames]
    assert times == sorted(times)
    for f in frames:  # each delivered frame is one of the written colours, in RGB order
        k = f.seq
        np.testing.assert_allclose(f.image.reshape(-1, 3).mean(axis=0), COLOURS_RGB[k], atol=6)
    assert frames[-1].seq == len(COLOURS_RGB) - 1  # the newest frame is never lost


def test_resolution_mismatch_is_refused(video):
    with pytest.raises(HardwareError, match="delivers 160x120, not the configured 640x480"):
        UvcCamera(str(video), CAM)

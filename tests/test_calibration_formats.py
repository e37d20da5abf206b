"""Calibration files other tools read and write (calib/calibration_formats.py, through the one reader
calib/calibration_file.py `load`): round trips in each format, a ROS camera_info file written by hand from
ROS's documented fields, OpenCV files written by cv2.FileStorage itself, one-line errors naming the file
and the key, and such files as a cell config's camera.calibration_file."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest
import yaml

from vservo.calib.calibration_file import load, save_intrinsics
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError


def full_digits_camera(seed: int) -> PinholeCamera:
    """A camera whose every value uses all 17 significant digits (a writer that keeps fewer changes it
    by far more than 1e-12)."""
    r = np.random.default_rng(seed).random(9)
    return PinholeCamera(600 + 50 * r[0], 600 + 50 * r[1], 319.5 + r[2], 239.5 + r[3], 640, 480,
                         tuple(float(v) for v in (r[4:] - 0.5) * [0.4, 0.2, 2e-3, 2e-3, 0.05]))


def camera_values(camera: PinholeCamera) -> np.ndarray:
    return np.array([camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height, *camera.dist])


@pytest.mark.parametrize(("fmt", "name"), [("vservo", "cam.yaml"), ("vservo", "cam.json"),
                                           ("ros", "cam.yaml"), ("opencv", "cam.yml")])
def test_a_calibration_written_then_read_is_the_same_camera(tmp_path, fmt, name):
    """To 1e-12 (4·10⁻¹⁵ relative at fx ≈ 620 px, a few ulps): every writer keeps the digits that read
    back to the same double (repr for YAML and JSON, 17 significant digits for cv2.FileStorage)."""
    for seed in range(5):
        camera = full_digits_camera(seed)
        path = tmp_path / f"{seed}-{name}"
        save_intrinsics(path, camera, {"date": "2025-01-01T00:00:00+00:00", "rms_px": 0.123}, fmt=fmt)
        cal = load(path)
        assert cal.kind == fmt
        np.testing.assert_allclose(camera_values(cal.camera), camera_values(camera), rtol=0, atol=1e-12)


# A camera_info file as ROS's camera_calibration (cameracalibrator.py's ost.yaml) writes it, typed from its
# documented fields (sensor_msgs/CameraInfo, camera_calibration_parsers): flow lists over several lines,
# numbers as "0." and, as yaml-cpp writes them, exponents without a dot (1e-05: a string to YAML 1.1).
ROS_FILE = """\
image_width: 1280
image_height: 800
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [ 901.23456,    0.     , 639.21785,
            0.     ,  902.5    , 398.87654,
            0.     ,    0.     ,   1.     ]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.102345, 0.0876, 1e-05, -0.000231, 0.]
rectification_matrix:
  rows: 3
  cols: 3
  data: [ 1.,  0.,  0.,
          0.,  1.,  0.,
          0.,  0.,  1.]
projection_matrix:
  rows: 3
  cols: 4
  data: [ 895.1,    0.   ,  640.2,    0.   ,
            0.   ,  897.3,  399.1,    0.   ,
            0.   ,    0.   ,    1.   ,    0.   ]
"""
ROS_CAMERA = PinholeCamera(901.23456, 902.5, 639.21785, 398.87654, 1280, 800,
                           (-0.102345, 0.0876, 1e-05, -0.000231, 0.0))


def test_a_ros_camera_info_file_written_by_hand_loads(tmp_path):
    path = tmp_path / "ost.yaml"
    path.write_text(ROS_FILE)
    cal = load(path)
    assert (cal.kind, cal.camera, cal.X_EC, cal.intrinsics) == ("ros", ROS_CAMERA, None,
                                                                {"camera_name": "narrow_stereo"})
    # the 8-term rational model with k4..k6 zero is the same camera; without distortion_model, plumb_bob
    rational = ROS_FILE.replace("plumb_bob", "rational_polynomial").replace(
        "cols: 5\n  data: [-0.102345, 0.0876, 1e-05, -0.000231, 0.]",
        "cols: 8\n  data: [-0.102345, 0.0876, 1e-05, -0.000231, 0., 0., 0., 0.]")
    path.write_text(rational)
    assert load(path).camera == ROS_CAMERA
    path.write_text(ROS_FILE.replace("distortion_model: plumb_bob\n", ""))
    assert load(path).camera == ROS_CAMERA


def test_opencv_files_written_by_cv2_filestorage_load(tmp_path):
    """As OpenCV's calibration sample writes them (with keys vservo does not use), by this OpenCV, and as
    OpenCV 4 writes them (its `%YAML:1.0` directive, exponents on every number)."""
    camera = full_digits_camera(7)
    path = tmp_path / "out_camera_data.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("calibration_time", "Mon 01 Jan 2025")
    fs.write("nr_of_frames", 25)
    fs.write("image_width", camera.width)
    fs.write("image_height", camera.height)
    fs.write("board_width", 9)
    fs.write("camera_matrix", camera.K)
    fs.write("distortion_coefficients", np.asarray(camera.dist).reshape(5, 1))
    fs.write("avg_reprojection_error", 0.21)
    fs.write("extrinsic_parameters", np.zeros((25, 6)))
    fs.release()
    cal = load(path)
    assert (cal.kind, cal.camera, cal.intrinsics) == ("opencv", camera, {"rms_px": 0.21})
    path.write_text("%YAML:1.0\n---\nimage_width: 1280\nimage_height: 800\n"
                    "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
                    "   data: [ 9.0123456000000004e+02, 0., 6.3921785000000000e+02, 0.,\n"
                    "       9.0250000000000000e+02, 3.9887653999999998e+02, 0., 0., 1. ]\n"
                    "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n"
                    "   data: [ -1.0234500000000000e-01, 8.7599999999999997e-02,\n"
                    "       1.0000000000000001e-05, -2.3100000000000001e-04, 0. ]\n")
    assert load(path).camera == ROS_CAMERA


def _ros(**changes: object) -> str:
    d = yaml.safe_load(ROS_FILE)
    for key, value in changes.items():
        if value is None:
            del d[key]
        else:
            d[key] = value
    return yaml.safe_dump(d)


def _opencv(K: object = "K", D: object = "D", width: object = 1280, extra: str = "") -> str:
    fs = cv2.FileStorage("", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
    if width is not None:
        fs.write("image_width", width)
    fs.write("image_height", 800)
    if K is not None:
        fs.write("camera_matrix", ROS_CAMERA.K if isinstance(K, str) else K)
    if D is not None:
        fs.write("distortion_coefficients", np.asarray(ROS_CAMERA.dist) if isinstance(D, str) else D)
    return fs.releaseAndGetString() + extra


@pytest.mark.parametrize(("text", "message"), [
    # the file: camera_matrix {rows, cols, data} used to reach float() as a dict
    (_ros(camera_matrix={"rows": 3, "cols": 3, "data": [900, 0, 640, 0, 900]}),
     "(ROS camera_info): camera_matrix: data: expected a list of rows x cols = 9 numbers"),
    (_ros(camera_matrix=[[900, 0, 640], [0, 900, 400], [0, 0, 1]]),
     "(ROS camera_info): camera_matrix: expected a mapping rows, cols, data"),
    (_ros(camera_matrix={"rows": 3, "cols": 4, "data": [0] * 12}), "camera_matrix: expected 3x3, got 3x4"),
    (_ros(camera_matrix={"rows": 3, "cols": 3, "data": [900, 0, 640, 0, 900, 400, 0, 0, 2]}),
     "camera_matrix: not a camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]"),
    (_ros(camera_matrix={"rows": 3, "cols": 3, "data": [900, 2, 640, 0, 900, 400, 0, 0, 1]}),
     "camera_matrix: skew 2.0 px: vservo's camera model has none"),
    (_ros(camera_matrix={"rows": 3, "cols": 3, "data": [-900, 0, 640, 0, 900, 400, 0, 0, 1]}),
     "camera_matrix: fx: must be > 0"),
    (_ros(camera_matrix={"rows": 3, "cols": 3, "data": [900, 0, "x", 0, 900, 400, 0, 0, 1]}),
     "camera_matrix: data: expected a number, got str"),
    (_ros(camera_matrix={"rows": 3, "cols": 3, "data": [10**400, 0, 640, 0, 900, 400, 0, 0, 1]}),
     "camera_matrix: data: not finite"),
    (_ros(image_width=None), "(ROS camera_info): image_width: missing"),
    (_ros(image_height=0), "(ROS camera_info): image_height: expected an integer in 1..20000, got 0"),
    (_ros(distortion_model="equidistant"), "distortion_model: 'equidistant' is not one of plumb_bob, "
                                           "rational_polynomial"),
    (_ros(distortion_coefficients={"rows": 1, "cols": 4, "data": [0, 0, 0, 0]}),
     "distortion_coefficients: plumb_bob has 5 coefficients, got 4"),
    (_ros(distortion_model="rational_polynomial",
          distortion_coefficients={"rows": 1, "cols": 8, "data": [0, 0, 0, 0, 0, 0.1, 0, 0]}),
     "distortion_coefficients: terms beyond k1, k2, p1, p2, k3 are not zero ([0.1, 0.0, 0.0])"),
    (_ros(distortion_coefficients={"rows": 1, "cols": 5, "data": [0, 0, float("nan"), 0, 0]}),
     "distortion_coefficients: data: not finite"),
    (_ros(projection_matrix={"rows": 3, "cols": 3, "data": [0] * 9}), "projection_matrix: expected 3x4"),
    (_ros(camera_name=5), "camera_name: expected text"),
    (ROS_FILE + "image_width: 640\n", "line 27: duplicate key 'image_width' (first at line 1)"),
    (_opencv(K=None), "(OpenCV FileStorage): camera_matrix: missing"),
    (_opencv(K=np.eye(2)), "(OpenCV FileStorage): camera_matrix: expected 3x3, got 2x2"),
    (_opencv(D=np.zeros(6)), "distortion_coefficients: 6 terms, not one of OpenCV's 4, 5, 8, 12, 14"),
    (_opencv(D=np.array([0, 0, 0, 0, 0, 0, 0, 0.5])), "distortion_coefficients: terms beyond k1"),
    (_opencv(width=None), "(OpenCV FileStorage): image_width: missing"),
    (_opencv(width=12.5), "(OpenCV FileStorage): image_width: expected an integer"),
    (_opencv(width=0), "image_width: expected an integer in 1..20000, got 0"),
    (_opencv(extra="image_height: 600\n"), "(OpenCV FileStorage): image_height: given twice"),
    (_opencv(K=np.full((3, 3), np.inf)), "camera_matrix: not finite"),
    ("%YAML:1.0\n---\ncamera_matrix: [1, 2\n",
     "(OpenCV FileStorage): not valid OpenCV FileStorage YAML: line 3: Missing , between the elements"),
    ("%YAML:1.0\n---\ncamera_matrix: 5\n",
     "(OpenCV FileStorage): camera_matrix: expected an !!opencv-matrix"),
    ("just text\n", "not a calibration file (vservo's, ROS camera_info or OpenCV FileStorage YAML)"),
])
def test_bad_files_of_each_kind_are_one_line_naming_the_file_and_the_key(tmp_path, text, message):
    path = tmp_path / "cam.yaml"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        load(path)
    assert str(info.value).startswith(str(path)) and message in str(info.value), str(info.value)
    assert "\n" not in str(info.value)


def test_opencv_files_are_bounded_before_opencv_reads_them(tmp_path):
    path = tmp_path / "big.yml"
    path.write_text(_opencv(extra="pad: [" + "0, " * 100_000 + "0]\n"))
    with pytest.raises(InputError, match=r"big.yml: calibration file is larger than 256 KB"):
        load(path)


def _cell(tmp_path, calibration_text: str, camera: str = "") -> object:
    (tmp_path / "cam.yaml").write_text(calibration_text)
    path = tmp_path / "cell.yaml"
    path.write_text(f"camera:\n  calibration_file: cam.yaml\n{camera}")
    return path


def test_a_ros_file_as_the_cells_calibration_file(tmp_path, caplog):
    """The issue's failing case: it loads; X_EC comes from the config, and when the config has none the
    default is used with a warning saying so."""
    from vservo.daemon.config import CameraConfig, load_config

    path = _cell(tmp_path, ROS_FILE, "  camera_in_flange: {translation_m: [0, 0.06, 0.03], "
                                     "rotation_uthetadeg: [0, 0, 90]}\n")
    with caplog.at_level(logging.WARNING):
        config = load_config(path)
    assert config.camera.camera_in_flange.translation_m == (0, 0.06, 0.03) and not caplog.records
    path.write_text("camera:\n  calibration_file: cam.yaml\n")
    with caplog.at_level(logging.WARNING):
        config = load_config(path)
    assert config.camera.camera_in_flange == CameraConfig().camera_in_flange
    assert [r.getMessage() for r in caplog.records] == [
        f"{tmp_path / 'cam.yaml'} (ROS camera_info) has no hand-eye transform and the config sets no "
        "camera.camera_in_flange: X_EC is the default (0, 50, 20) mm, rotation [0.0, 0.0, 0.0]°; run `vservo "
        "calib handeye` or set camera.camera_in_flange"]


def test_a_bad_calibration_file_fails_the_config_naming_both_files(tmp_path):
    from vservo.daemon.config import load_config
    from vservo.servo.errors import ConfigError

    path = _cell(tmp_path, _ros(image_width=None))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value) == (f"{path}: camera.calibration_file: {tmp_path / 'cam.yaml'} (ROS camera_info): "
                               "image_width: missing")


def test_the_uvc_camera_gets_the_files_intrinsics_scaled(tmp_path):
    """The cell opens a UVC camera (a video file here) with the intrinsics the one reader gives, at the
    configured size (half the calibrated 1280x800)."""
    from vservo.daemon.app.cell import Cell
    from vservo.daemon.config import load_config
    from vservo.drivers.uvc import scale_camera

    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (640, 400))
    for _ in range(3):
        writer.write(np.full((400, 640, 3), 128, np.uint8))
    writer.release()
    path = _cell(tmp_path, ROS_FILE, f"  driver: uvc\n  device: {video}\n  width: 640\n  height: 400\n")
    cell = Cell(load_config(path))  # not entered: the camera alone, as `vservo check` opens it
    try:
        camera = cell.open_camera()
        frame = camera.read(5.0)
    finally:
        cell.__exit__(None, None, None)
    assert camera.camera == frame.camera == scale_camera(ROS_CAMERA, 640, 400, "test")
    assert camera.camera.fx == pytest.approx(901.23456 / 2, abs=1e-12)

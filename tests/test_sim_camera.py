"""The rendered eye-in-hand camera: its frames, its intrinsics against where edges really land in the
image, its frame convention in MuJoCo, pacing and sensor noise."""

from __future__ import annotations

import ctypes.util
import itertools
import os
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from vservo.sim_backends import ur5e_mjcf

# isort: split

import mujoco

from vservo.drivers.interfaces import Frame
from vservo.servo.errors import HardwareError, InputError
from vservo.servo.se3 import make_pose, transform_points
from vservo.servo.target import tag_corners_T
from vservo.servo.ur5e import fk
from vservo.sim_backends.sim_camera import FramePacer, SettableJoints, SimCamera, add_sensor_noise

pytestmark = pytest.mark.sim

RATE_HZ = 30.0
FOVY_DEG = 60.0
TAG_SIZE = 0.1
R_FACING = np.diag([1.0, -1.0, -1.0])  # tag facing the camera, tag x = camera x, tag y = −camera y


@pytest.fixture(scope="module")
def joints() -> SettableJoints:
    return SettableJoints(ur5e_mjcf.Q_VIEW)


@pytest.fixture(scope="module")
def cam(joints: SettableJoints):
    camera = SimCamera(joints, fovy_deg=FOVY_DEG, tag_size_m=TAG_SIZE, rate_hz=RATE_HZ)
    yield camera
    camera.close()


def test_frame_fields_and_intrinsics(cam: SimCamera, joints: SettableJoints) -> None:
    # the Camera contract, by behaviour: read() gives successive Frames of `camera`, stamped in order
    t_before = time.monotonic()
    frames = [cam.read(timeout=1.0) for _ in range(3)]
    t_after = time.monotonic()
    for frame in frames:
        assert isinstance(frame, Frame)
        assert frame.image.shape == (480, 640, 3) and frame.image.dtype == np.uint8
        assert t_before <= frame.t_capture <= t_after
        assert frame.camera == cam.camera
    assert [f.seq for f in frames] == [frames[0].seq + i for i in range(3)]
    assert all(a.t_capture < b.t_capture for a, b in itertools.pairwise(frames))
    # sim-vision-notes.md: fx = fy = (H/2)/tan(fovy/2), principal point at the centre, pixel-centre convention
    f = 240.0 / np.tan(np.deg2rad(FOVY_DEG) / 2)
    assert (cam.camera.fx, cam.camera.fy, cam.camera.cx, cam.camera.cy) == pytest.approx((f, f, 319.5, 239.5))


def test_mujoco_camera_frame_is_the_opencv_frame_on_the_flange() -> None:
    # a MuJoCo camera looks down its −z with +y up, so its axes are C's times diag(1, −1, −1)
    X_EC = make_pose(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), [0.01, -0.05, 0.04])
    model = ur5e_mjcf.load_model(ur5e_mjcf.Scene(X_EC=X_EC))
    data = mujoco.MjData(model)
    for q in np.random.default_rng(3).uniform(-np.pi, np.pi, (10, 6)):
        ur5e_mjcf.set_joints(model, data, q)
        X_BC = fk(q) @ X_EC
        eye = data.cam(ur5e_mjcf.CAMERA_NAME)
        np.testing.assert_allclose(eye.xpos, X_BC[:3, 3], atol=1e-9)
        np.testing.assert_allclose(eye.xmat.reshape(3, 3), X_BC[:3, :3] @ R_FACING, atol=1e-9)


def _crossing(profile: np.ndarray, start: int) -> float:
    """Sub-pixel position (index units) where `profile` crosses mid-grey between start and start + 1."""
    a, b = float(profile[start]), float(profile[start + 1])
    return start + (a - 127.5) / (a - b)


def _edge(profile: np.ndarray, near: float) -> float:
    """The one mid-grey crossing of `profile` within ±4 px of `near`."""
    lo = int(np.floor(near)) - 4
    window = profile[lo : lo + 10].astype(float) - 127.5
    hits = np.nonzero(np.sign(window[:-1]) != np.sign(window[1:]))[0]
    assert hits.size == 1, f"expected one edge near {near:.2f}, found {hits.size}"
    return _crossing(profile, lo + int(hits[0]))


@pytest.mark.parametrize(
    "p_CT",
    [(0.0, 0.0, 0.35), (-0.12, -0.08, 0.4), (0.1, 0.07, 0.3), (0.03, -0.1, 0.55)],
    ids=["centre", "top-left", "bottom-right", "far-top"],
)
def test_rendered_tag_edges_land_where_the_pinhole_model_projects(
    cam: SimCamera, joints: SettableJoints, p_CT: tuple[float, float, float]
) -> None:
    """A fronto-parallel tag has axis-aligned edges: find the black border's outer edges in the centre
    row and column of the tag and compare them with the projection of tag_corners_T."""
    cam.set_tag_pose_from_camera(make_pose(R_FACING, p_CT), joints.q)
    np.testing.assert_allclose(cam.true_X_CT(joints.q), make_pose(R_FACING, p_CT), atol=1e-12)
    gray = cam.read(timeout=1.0).image[:, :, 1]
    uv = cam.camera.project(transform_points(cam.true_X_CT(joints.q), tag_corners_T(TAG_SIZE)))
    u_left, u_right = uv[0, 0], uv[1, 0]
    v_top, v_bottom = uv[0, 1], uv[3, 1]
    # the top-left corner is up-left in the image: rows run top to bottom, T's y is up
    assert u_left < u_right and v_top < v_bottom
    row = gray[round((v_top + v_bottom) / 2)]
    col = gray[:, round((u_left + u_right) / 2)]
    measured = [_edge(row, u_left), _edge(row, u_right), _edge(col, v_top), _edge(col, v_bottom)]
    np.testing.assert_allclose(measured, [u_left, u_right, v_top, v_bottom], atol=0.2)


def test_frames_can_be_read_from_any_thread(cam: SimCamera) -> None:
    """EGL contexts are per thread; the camera renders in its own worker, so a caller thread may change."""
    first = cam.read(timeout=1.0)
    with ThreadPoolExecutor(max_workers=1) as other_thread:
        second = other_thread.submit(cam.read, 1.0).result()
    assert second.seq == first.seq + 1
    np.testing.assert_array_equal(second.image, first.image)


def test_frames_are_paced_at_rate_hz(cam: SimCamera) -> None:
    frames = [cam.read(timeout=1.0) for _ in range(5)]
    gaps = np.diff([f.t_capture for f in frames])
    assert np.all(gaps >= 1.0 / RATE_HZ - 1e-3)


def test_pacer_never_bursts_after_a_stall_and_honours_the_timeout() -> None:
    pacer = FramePacer(0.05)
    pacer.wait(1.0)
    t0 = time.monotonic()
    pacer.wait(1.0)
    assert time.monotonic() - t0 >= 0.05 - 1e-3
    time.sleep(0.12)  # a stalled consumer, more than two periods late, gets one frame
    pacer.wait(1.0)
    t2 = time.monotonic()
    pacer.wait(1.0)  # and the next one a full period later, not a burst of catch-up frames
    assert time.monotonic() - t2 >= 0.05
    with pytest.raises(HardwareError, match="no frame within"):
        pacer.wait(0.0)


def test_sensor_noise_has_the_requested_spread() -> None:
    grey = np.full((200, 300, 3), 128, np.uint8)
    rng = np.random.default_rng(7)
    noisy = add_sensor_noise(grey, 4.0, rng).astype(float)
    assert noisy.std() == pytest.approx(4.0, rel=0.03)
    assert abs(noisy.mean() - 128.0) < 0.1
    assert add_sensor_noise(grey, 0.0, rng) is grey


def test_bad_joint_state_and_arguments_are_one_line_errors() -> None:
    def broken() -> np.ndarray:
        raise ConnectionError("emulator gone")

    camera = SimCamera(broken, width=64, height=48, rate_hz=1000.0)
    with pytest.raises(HardwareError, match="joint state unavailable: emulator gone"):
        camera.read(timeout=1.0)
    with pytest.raises(HardwareError, match="6 finite angles"):
        camera.render([0.0, np.nan, 0.0, 0.0, 0.0, 0.0])
    camera.close()
    camera.close()
    with pytest.raises(HardwareError, match="after close"):
        camera.render(ur5e_mjcf.Q_VIEW)
    with pytest.raises(HardwareError, match="after close"):
        camera.set_tag_pose(np.eye(4))
    with pytest.raises(InputError, match="fovy"):
        SimCamera(broken, fovy_deg=200.0)


def test_a_missing_render_backend_is_a_one_line_hardware_error() -> None:
    """MUJOCO_GL=osmesa without libosmesa6 (or any failing GL backend) must not end in a traceback."""
    if ctypes.util.find_library("OSMesa"):
        pytest.skip("OSMesa is installed here, so the osmesa backend does not fail")
    script = (
        "from vservo.servo.errors import HardwareError\n"
        "try:\n"
        "    from vservo.sim_backends.sim_camera import SimCamera\n"
        "    SimCamera(lambda: [0.0] * 6, width=32, height=24).read(1.0)\n"
        "except HardwareError as exc:\n"
        "    print(exc.message)\n"
    )
    env = {**os.environ, "MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": ""}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=60)
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1, out.stdout + out.stderr
    assert lines[0].startswith("sim camera: MuJoCo") and "MUJOCO_GL=osmesa" in lines[0]
    assert "libosmesa6" in lines[0]


def _free_running(joints: SettableJoints, rate_hz: float) -> SimCamera:
    return SimCamera(joints, width=160, height=120, fovy_deg=FOVY_DEG, tag_size_m=TAG_SIZE, rate_hz=rate_hz,
                     timing="free-running")


def test_a_free_running_camera_hands_a_slow_reader_the_newest_frame_and_numbers_the_ones_it_missed() -> None:
    """Like a real camera: frames come on the camera's clock while the reader is busy; the reader gets the
    newest (showing the arm as it is now), and the frames in between are gaps in seq, not a queue."""
    joints = SettableJoints(ur5e_mjcf.Q_VIEW)
    camera = _free_running(joints, rate_hz=50.0)
    try:
        for _ in range(3):  # the first frame makes the renderer (0.2-0.8 s): the clock skips those slots
            first = camera.read(timeout=2.0)
        q_moved = np.asarray(ur5e_mjcf.Q_VIEW) + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.3])
        joints.q = q_moved
        time.sleep(0.3)  # busy for about 15 of the camera's periods
        t_read = time.monotonic()
        newest = camera.read(timeout=2.0)
        assert newest.seq >= first.seq + 3  # a queue would hand out first.seq + 1
        assert newest.t_capture > first.t_capture + 0.2
        assert newest.t_capture <= t_read + 2.0
        np.testing.assert_array_equal(newest.image, camera.render(q_moved))
    finally:
        camera.close()


def test_a_free_running_camera_never_hands_out_a_frame_twice_and_keeps_its_clock() -> None:
    """A reader faster than the camera waits for each fresh frame; frame seq is the clock's slot: no
    frame is sampled before its slot opens (one the host made late is late, never early to catch up,
    so two frames can come closer than a period after a late one, as a real sensor's exposures never
    do but a loaded host's renders may)."""
    camera = _free_running(SettableJoints(ur5e_mjcf.Q_VIEW), rate_hz=40.0)
    try:
        camera.read(timeout=2.0)  # makes the renderer
        frames = [camera.read(timeout=2.0) for _ in range(6)]
        slots = [camera._clock.slot_time(f.seq) for f in frames]
    finally:
        camera.close()
    seqs = [f.seq for f in frames]
    assert seqs == sorted(set(seqs)), seqs
    times = [f.t_capture for f in frames]
    assert times == sorted(times)
    assert all(t >= slot for t, slot in zip(times, slots, strict=True)), list(zip(times, slots, strict=True))


def test_a_free_running_camera_reports_a_joint_state_failure_once_and_recovers_then_stops_on_close() -> None:
    calls = {"n": 0}

    def flaky() -> np.ndarray:
        calls["n"] += 1
        if calls["n"] <= 2:
            raise ConnectionError("emulator busy")
        return np.asarray(ur5e_mjcf.Q_VIEW, dtype=float)

    camera = SimCamera(flaky, width=64, height=48, rate_hz=20.0, timing="free-running")
    with pytest.raises(HardwareError, match="joint state unavailable: emulator busy"):
        camera.read(timeout=2.0)
    frame = None
    for _ in range(5):  # the error in the slot may be the second failure; then a frame comes
        try:
            frame = camera.read(timeout=2.0)
            break
        except HardwareError:
            continue
    assert frame is not None and frame.image.shape == (48, 64, 3)
    camera.close()
    assert not any(t.name == "sim-camera-clock" for t in threading.enumerate())
    with pytest.raises(HardwareError, match="after close"):
        camera.read(timeout=0.1)
    with pytest.raises(InputError, match="timing"):
        SimCamera(flaky, timing="sometimes")  # type: ignore[arg-type]

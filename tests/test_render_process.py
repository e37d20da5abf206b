"""sim_backends/render_process.py: the free-running simulated camera in a process of its own, reading the
arm's joint angles from a real emulator. Its frames are the ones SimCamera renders in-process for the same
joint angles; a slow reader gets the newest frame and gaps in seq; a child that dies, a renderer that
cannot start or a closed camera end in one line, and the child never outlives its parent."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from vservo.servo.errors import HardwareError, InputError
from vservo.sim_backends import ur5e_mjcf
from vservo.sim_backends.render_process import RenderProcessCamera
from vservo.sim_backends.sim_camera import SimCamera
from vservo.sim_backends.ur_emulator.link import EmulatorLink

HOST = "127.0.0.92"
KWARGS = {"width": 160, "height": 120, "rate_hz": 60.0, "tag_size_m": 0.1}


@pytest.fixture(scope="module")
def emulator(ur_emulator_factory):
    return ur_emulator_factory(HOST, initial_q=ur5e_mjcf.Q_VIEW)


@pytest.fixture
def camera(emulator):
    cam = RenderProcessCamera(HOST, KWARGS, ur5e_mjcf.Q_VIEW)
    yield cam
    cam.close()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie has exited
        return f.read().split()[2] != "Z"


def test_its_frames_are_what_the_camera_renders_in_process_at_the_emulators_joint_angles(camera):
    q = np.asarray(EmulatorLink(HOST).state()["q"], dtype=float)
    frame = camera.read(timeout=5.0)
    t_read = time.monotonic()
    local = SimCamera(lambda: q, **KWARGS)
    try:
        np.testing.assert_array_equal(frame.image, local.render(q))
        assert frame.camera == local.camera
    finally:
        local.close()
    assert t_read - 1.0 < frame.t_capture < t_read  # the child's monotonic clock is ours


def test_a_stereo_pair_comes_whole_with_its_baseline(emulator):
    kwargs = {**KWARGS, "stereo_baseline_m": 0.075}
    camera = RenderProcessCamera(HOST, kwargs, ur5e_mjcf.Q_VIEW)
    try:
        q = np.asarray(EmulatorLink(HOST).state()["q"], dtype=float)
        frame = camera.read(timeout=5.0)
    finally:
        camera.close()
    local = SimCamera(lambda: q, **kwargs)
    try:
        left, right = local.render_pair(q)
    finally:
        local.close()
    np.testing.assert_array_equal(frame.image, left)
    np.testing.assert_array_equal(frame.right.image, right)
    assert frame.right.seq == frame.seq and frame.right.t_capture == frame.t_capture
    np.testing.assert_array_equal(frame.X_RL, local.X_RL)
    assert not np.array_equal(left, right)


def test_a_camera_without_its_size_or_rate_is_refused_before_any_process_starts():
    with pytest.raises(InputError, match="needs width, height and rate_hz"):
        RenderProcessCamera(HOST, {"width": 160}, ur5e_mjcf.Q_VIEW)


def test_a_slow_reader_gets_the_newest_frame_and_the_missed_ones_are_gaps_in_seq(camera):
    first = camera.read(timeout=5.0)
    time.sleep(0.25)  # 15 periods at 60 Hz
    newest = camera.read(timeout=2.0)
    assert newest.seq >= first.seq + 8  # a queue would hand out first.seq + 1
    # frame k is due at t0 + k/60 s; t_capture follows its joint-angle request (a few ms at most)
    assert newest.t_capture - first.t_capture >= (newest.seq - first.seq) / 60.0 - 0.01
    following = [camera.read(timeout=2.0).seq for _ in range(5)]
    assert following == sorted(set(following)) and following[0] > newest.seq


def test_nobody_reading_costs_no_rendering_and_the_next_read_is_a_fresh_frame(camera):
    first = camera.read(timeout=5.0)
    time.sleep(0.7)  # past IDLE_AFTER_S: the child pauses
    idle_from = camera.published
    time.sleep(0.5)
    assert camera.published == idle_from  # 30 slots at 60 Hz, none rendered
    t_read = time.monotonic()
    fresh = camera.read(timeout=2.0)
    assert fresh.t_capture > t_read  # made for this read, not kept from before the pause
    assert fresh.seq >= first.seq + 60  # the paused slots count as dropped frames
    assert camera.published > idle_from


def test_covered_markers_vanish_from_its_frames_and_come_back(camera):
    shown = camera.read(timeout=5.0).image
    camera.hide_markers([0])
    time.sleep(0.05)
    camera.read(timeout=2.0)  # may have been rendered before the request
    covered = camera.read(timeout=2.0).image
    camera.hide_markers([])
    camera.read(timeout=2.0)
    again = camera.read(timeout=2.0).image
    assert not np.array_equal(shown, covered)
    np.testing.assert_array_equal(shown, again)


def test_a_child_that_dies_is_a_one_line_camera_lost_and_close_is_harmless(emulator):
    camera = RenderProcessCamera(HOST, KWARGS, ur5e_mjcf.Q_VIEW)
    camera.read(timeout=5.0)
    os.kill(camera.child_pid, signal.SIGKILL)
    with pytest.raises(HardwareError) as info:
        for _ in range(100):  # a frame published before the kill may still be handed out
            camera.read(timeout=0.5)
    assert info.value.reason == "camera-lost" and "\n" not in info.value.message
    assert "was killed (signal 9)" in info.value.message
    camera.close()
    camera.close()


def test_close_stops_the_child_and_leaves_no_shared_memory(emulator):
    before = set(os.listdir("/dev/shm"))
    camera = RenderProcessCamera(HOST, KWARGS, ur5e_mjcf.Q_VIEW)
    camera.read(timeout=5.0)
    pid = camera.child_pid
    # the frames' name went as soon as the child had mapped them (names that were there before are
    # another process's: a run killed with SIGKILL cannot unlink its own)
    assert not [name for name in set(os.listdir("/dev/shm")) - before if name.startswith("vservo-frames-")]
    camera.close()
    assert not _alive(pid)
    assert set(os.listdir("/dev/shm")) == before  # the wake-up semaphore too
    with pytest.raises(HardwareError, match="after close"):
        camera.read(timeout=0.5)


def test_a_renderer_that_cannot_start_is_one_line_at_open_without_a_traceback(emulator, monkeypatch, capfd):
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")  # for the spawned child only: ours is loaded
    with pytest.raises(HardwareError) as info:
        RenderProcessCamera(HOST, KWARGS, ur5e_mjcf.Q_VIEW)
    assert "MUJOCO_GL=no-such-backend" in info.value.message and "\n" not in info.value.message
    assert "Traceback" not in capfd.readouterr().err


def test_a_joint_state_it_cannot_get_reaches_the_reader_as_one_line(emulator):
    camera = RenderProcessCamera("127.0.0.93", KWARGS, ur5e_mjcf.Q_VIEW)  # no emulator there
    try:
        with pytest.raises(HardwareError, match=r"sim channel 127\.0\.0\.93:\d+ unreachable") as info:
            camera.read(timeout=5.0)
        assert "\n" not in info.value.message
    finally:
        camera.close()


def test_the_child_stops_when_its_parent_dies(emulator, tmp_path):
    script = textwrap.dedent(f"""
        import os, sys
        from vservo.sim_backends.render_process import RenderProcessCamera
        from vservo.sim_backends import ur5e_mjcf
        if __name__ == "__main__":
            camera = RenderProcessCamera({HOST!r}, {KWARGS!r}, ur5e_mjcf.Q_VIEW)
            camera.read(timeout=5.0)
            print(camera.child_pid, flush=True)
            os._exit(0)  # no close: the child is on its own
    """)
    path = tmp_path / "parent.py"
    path.write_text(script)
    out = subprocess.run([sys.executable, str(path)], capture_output=True, text=True, timeout=120)
    pid = int(out.stdout.strip().splitlines()[-1])
    deadline = time.monotonic() + 10.0
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(pid), "the render process outlived its parent"

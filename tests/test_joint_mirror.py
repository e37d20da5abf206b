"""sim_backends/ur_emulator/joint_mirror.py: the emulated arm's joint angles in shared memory for the
simulated camera. The camera reads the newest whole write, never a torn one, not even from a writer
stopped halfway, refuses angles of an emulator that stopped, and the emulator's mirror follows its arm."""

from __future__ import annotations

import multiprocessing
import os
import time

import numpy as np
import pytest

from vservo.servo.errors import HardwareError
from vservo.sim_backends.ur_emulator.joint_mirror import JointMirror
from vservo.sim_backends.ur_emulator.link import EmulatorJoints, EmulatorLink

HOST = "127.0.0.96"


@pytest.fixture
def mirror():
    m = JointMirror.create("test")
    yield m
    m.close(unlink=True)


def test_a_reader_gets_the_newest_angles_and_refuses_old_ones(mirror):
    reader = JointMirror.attach(mirror.path)
    with pytest.raises(HardwareError):  # nothing written yet
        reader.q()
    mirror.publish(0.002, np.arange(6.0))
    mirror.publish(0.004, np.arange(6.0) + 1)
    np.testing.assert_array_equal(reader.q(), np.arange(6.0) + 1)
    time.sleep(0.06)
    with pytest.raises(HardwareError, match=r"old \(the emulator stopped\)") as info:
        reader.q(max_age_s=0.05)
    assert "\n" not in info.value.message
    reader.close()


def test_a_writer_stopped_halfway_through_a_write_leaves_the_previous_one_readable(mirror):
    mirror.publish(0.002, np.full(6, 1.0))
    # what a writer preempted inside publish #1 leaves behind: its slot marked, half of it written
    mirror._slot_write[1] = -1
    mirror._slots[1, 3:6] = 99.0
    np.testing.assert_array_equal(JointMirror.attach(mirror.path).q(), np.full(6, 1.0))


def _publish_fast(path: str, seconds: float) -> None:
    writer = JointMirror(path, create=False)
    k, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        writer.publish(k * 0.002, np.full(6, float(k)))
        k += 1


def test_a_reader_racing_a_writer_process_never_gets_a_torn_set_of_angles(mirror):
    mirror.publish(0.0, np.zeros(6))
    writer = multiprocessing.get_context("spawn").Process(target=_publish_fast, args=(mirror.path, 2.0))
    writer.start()
    reads = 0
    try:
        while writer.is_alive():
            q = mirror.q(max_age_s=30.0)
            assert np.all(q == q[0]), q
            reads += 1
    finally:
        writer.join(10)
    assert reads > 1000


def test_the_emulators_mirror_follows_its_arm_and_its_restart_and_a_gone_emulator_is_one_line(
        ur_emulator_factory):
    emu = ur_emulator_factory(HOST)
    link = EmulatorLink(HOST)
    path = link.request(cmd="mirror")["path"]
    q_set = np.radians([10.0, -80.0, 70.0, -100.0, -90.0, 5.0])
    link.set_q(q_set)
    joints = EmulatorJoints(HOST)
    deadline = time.monotonic() + 2.0
    while not np.allclose(joints(), q_set) and time.monotonic() < deadline:
        time.sleep(0.005)
    np.testing.assert_allclose(joints(), q_set)
    np.testing.assert_allclose(joints(), link.state()["q"])
    emu.stop()
    assert not os.path.exists(path)
    time.sleep(0.6)  # the old mirror is stale now
    with pytest.raises(HardwareError, match="unreachable") as info:
        joints()
    assert "\n" not in info.value.message
    q_again = np.radians([0.0, -90.0, 90.0, -90.0, -90.0, 0.0])
    ur_emulator_factory(HOST, initial_q=q_again)  # the same host, a new emulator and mirror
    np.testing.assert_allclose(joints(), q_again)


def test_a_new_mirror_removes_the_files_of_killed_emulators_and_keeps_the_living_ones(mirror):
    folder = os.path.dirname(mirror.path)
    dead = os.path.join(folder, "vservo-emulator-127.0.0.250-999999999.joints")  # no such process
    open(dead, "w").close()
    second = JointMirror.create("test-2")
    try:
        assert not os.path.exists(dead)
        assert os.path.exists(mirror.path)  # this process is alive
    finally:
        second.close(unlink=True)

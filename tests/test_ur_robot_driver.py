"""drivers.ur_robot.URRobot with the real ur-rtde clients against the emulator (127.0.0.5)."""

from __future__ import annotations

import time

import dashboard_client
import numpy as np
import pytest

from vservo.drivers.ur_robot import URRobot
from vservo.servo import ur5e
from vservo.servo.errors import HardwareError, InputError
from vservo.servo.se3 import pose_distance
from vservo.sim_backends.ur_emulator.emulator import DEFAULT_Q
from vservo.sim_backends.ur_emulator.link import wait_until

pytestmark = pytest.mark.sim

HOST, UNREACHABLE = "127.0.0.5", "127.0.0.9"
UNLOCK_DELAY = 0.3


@pytest.fixture(scope="module")
def emu(ur_emulator_factory):
    return ur_emulator_factory(HOST, unlock_delay=UNLOCK_DELAY)


@pytest.fixture(scope="module")
def robot(emu):
    r = URRobot(HOST, watchdog_hz=10.0)
    r.connect()
    yield r
    r.close()


@pytest.fixture
def ready(robot, emu):
    """The module's robot with its control script running and the watchdog freshly armed (an idle
    gap between tests trips the 10 Hz watchdog), standing at DEFAULT_Q."""
    emu.link.set_q(DEFAULT_Q)
    if not (robot.state().program_running and robot.kick_watchdog()):
        robot.restart_control_script()
    return robot


def test_an_unconnected_robot_refuses_every_call_and_closes_quietly():
    """The Robot contract before connect, by behaviour (an isinstance check on the runtime-checkable
    Protocol only sees that the method names exist): no state, no command, no stop, no kick reaches a
    controller that was never connected; each says so; close() never raises."""
    robot = URRobot(HOST)
    calls = (robot.state, lambda: robot.command_twist(np.full(6, 0.01), 0.5), lambda: robot.stop(2.0),
             robot.kick_watchdog)
    for call in calls:
        with pytest.raises(HardwareError, match="not connected"):
            call()
    robot.close()
    robot.close()


def test_connect_arms_the_watchdog_and_state_matches_the_arm(ready, emu):
    assert emu.link.state()["watchdog_hz"] == 10.0
    s = ready.state()
    np.testing.assert_allclose(s.q, DEFAULT_Q, atol=1e-12)
    dp, dr = pose_distance(s.X_BE, ur5e.fk(s.q))  # pose from the wire equals the kinematics of q
    assert dp < 1e-9 and dr < 1e-9
    assert s.safety_mode == 1 and s.robot_mode == 7 and s.program_running and not s.stopped_by_safety
    assert wait_until(lambda: ready.state().timestamp > s.timestamp)  # controller clock advances


def test_command_twist_moves_and_stop_halts(ready, emu):
    V = np.array([0.0, 0.04, -0.02, 0.0, 0.0, 0.1])
    assert ready.command_twist(V, 1.0)
    t0 = ready.state().timestamp
    while ready.state().timestamp < t0 + 0.2:  # past the ramp; keep the watchdog fed
        assert ready.kick_watchdog()
        time.sleep(0.01)
    np.testing.assert_allclose(ready.state().V_B, V, atol=1e-4)
    assert ready.stop(2.0)  # blocks until standstill
    assert wait_until(lambda: np.linalg.norm(ready.state().V_B) == 0.0, 0.1)
    assert ready.state().program_running


def test_bad_twist_is_an_input_error(ready):
    with pytest.raises(InputError):
        ready.command_twist(np.array([np.nan, 0, 0, 0, 0, 0]), 1.0)
    with pytest.raises(InputError):
        ready.command_twist(np.zeros(6), 500.0)


def test_protective_stop_refuses_quietly_then_recovers(ready, emu, capfd):
    emu.link.inject("protective-stop")
    assert wait_until(lambda: ready.state().protective_stopped)
    s = ready.state()
    assert s.safety_mode == 3 and not s.program_running and s.stopped_by_safety
    capfd.readouterr()
    assert not ready.command_twist(np.zeros(6), 1.0)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # the client's "script is not running" went to its log, not to us
    with pytest.raises(HardwareError):
        ready.restart_control_script(timeout=0.3)  # the stop is still active
    time.sleep(UNLOCK_DELAY)
    d = dashboard_client.DashboardClient(HOST)
    d.connect()
    d.unlockProtectiveStop()
    d.disconnect()
    ready.restart_control_script()
    assert emu.link.state()["watchdog_hz"] == 10.0  # re-armed after the upload
    assert ready.command_twist(np.zeros(6), 1.0)


def test_watchdog_stops_an_unfed_twist(ready, emu):
    assert ready.command_twist(np.array([0.02, 0, 0, 0, 0, 0]), 1.0)
    assert wait_until(lambda: not ready.state().program_running, 1.0)
    assert "watchdog" in emu.link.state()["stop_reason"]
    assert wait_until(lambda: np.linalg.norm(ready.state().V_B) == 0.0, 0.5)
    assert not ready.stop(1.0)  # refused: no program
    ready.restart_control_script()


def test_unreachable_host_is_a_hardware_error_in_bounded_time():
    t0 = time.monotonic()
    with pytest.raises(HardwareError, match=f"robot at {UNREACHABLE} unreachable"):
        URRobot(UNREACHABLE, connect_timeout=2.0).connect()
    assert time.monotonic() - t0 < 10.0  # the contract: never hang


def test_refused_and_stale_emulator_are_hardware_errors(emu):
    emu.link.inject("refuse-connections", on=True)
    try:
        with pytest.raises(HardwareError, match="unreachable"):
            URRobot(HOST, connect_timeout=1.0).connect()
    finally:
        emu.link.inject("refuse-connections", on=False)
    emu.link.inject("freeze-stream", mode="stale")
    try:
        with pytest.raises(HardwareError, match="not advancing"):
            URRobot(HOST, connect_timeout=1.0).connect()
    finally:
        emu.link.inject("unfreeze-stream")


def test_connect_to_a_stopped_arm_says_why(emu):
    emu.link.inject("protective-stop")
    with pytest.raises(HardwareError, match="protective-stopped"):
        URRobot(HOST).connect()
    time.sleep(UNLOCK_DELAY)
    d = dashboard_client.DashboardClient(HOST)
    d.connect()
    d.unlockProtectiveStop()
    d.disconnect()
    emu.link.inject("e-stop")
    with pytest.raises(HardwareError, match="emergency-stopped"):
        URRobot(HOST).connect()
    emu.link.inject("clear-e-stop")
    with pytest.raises(HardwareError, match="power on"):
        URRobot(HOST).connect()
    d.connect()
    d.powerOn()
    d.brakeRelease()
    d.disconnect()


def test_close_stops_the_script_and_never_raises(emu):
    r = URRobot(HOST)
    assert not r.control_connected()
    r.connect()
    assert r.control_connected()  # what the supervised link's child checks before every command
    r.close()
    assert not r.control_connected()
    assert not emu.link.state()["program_running"]
    r.close()  # twice is fine
    with pytest.raises(HardwareError, match="not connected"):
        r.state()

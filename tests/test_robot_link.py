"""The supervised robot link (issue 4, item 4) against the UR controller emulator: the ur-rtde control
client lives in a child process; the parent's calls time out; any lost link is a fault; the child stops
the arm and exits when its parent dies; the stop path through the dashboard is independent of RTDE; a
separate receive interface confirms standstill. What the arm did is read from the emulator."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from vservo.daemon.command_channel import CommandChannel
from vservo.drivers.robot_link.proxy import SupervisedRobot
from vservo.servo.errors import HardwareError
from vservo.sim_backends.ur_emulator.link import wait_until

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.68"
V_SLOW = np.array([0.03, 0.0, 0.0, 0.0, 0.0, 0.0])
pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def emu(ur_emulator_factory):
    return ur_emulator_factory(HOST, unlock_delay=0.0)


@pytest.fixture
def link(emu):
    """A fresh arm at rest with a running program, and a connected supervised link with its keep-alive."""
    emu.link.inject("unfreeze-stream")
    robot = SupervisedRobot(HOST)
    robot.connect()
    channel = CommandChannel(robot, command_timeout_s=0.3, stop_decel=2.0)
    channel.start()
    yield robot, channel, emu.link
    channel.close()
    robot.close()
    emu.link.inject("unfreeze-stream")


def moving(link) -> bool:
    return link.state()["tcp_speed"] > 0.01


def at_rest(link) -> bool:
    return float(np.max(np.abs(link.state()["qd"]))) == 0.0


def test_commands_go_through_the_child_and_standstill_is_confirmed_independently(link):
    robot, channel, emu = link
    assert robot.child_pid is not None and robot.child_pid != os.getpid()
    assert channel.send(V_SLOW, 0.5)
    assert wait_until(lambda: moving(emu), 2.0)
    assert not robot.confirm_standstill(timeout=0.1)
    # the emulator's TCP speed is what the parent's state (read through the child) reports
    assert np.linalg.norm(robot.state().V_B[:3]) == pytest.approx(emu.state()["tcp_speed"], abs=0.01)
    assert channel.stop("test")
    assert at_rest(emu)
    assert robot.confirm_standstill(timeout=1.0)
    # braked first: the blocking speedStop never outlasted the RTDE watchdog
    assert emu.state()["program_running"]


def test_a_call_blocked_on_a_frozen_stream_times_out_and_stops_through_the_dashboard(link):
    robot, channel, emu = link
    assert channel.send(V_SLOW, 0.5)
    assert wait_until(lambda: moving(emu), 2.0)
    emu.inject("freeze-stream", mode="stale")
    t0 = time.monotonic()
    # speedStop waits for the controller to report done, which a frozen stream never does
    with pytest.raises(HardwareError) as err:
        channel.stop("test: frozen stream")
    assert err.value.reason == "robot-link-stuck"
    assert time.monotonic() - t0 < channel.brake_s + robot.stop_timeout_s + 0.5
    emu.inject("unfreeze-stream")
    assert wait_until(lambda: at_rest(emu), 1.0)
    # no kick while the call hangs: the RTDE watchdog ends the program first, else the dashboard stop does
    assert emu.state()["stop_reason"] in ("dashboard stop", "RTDE watchdog: input_int_register_0 not updated "
                                          "within 0.1 s")
    assert not emu.state()["program_running"]
    assert wait_until(lambda: not robot._proc.is_alive(), 1.0)  # the stuck child was killed
    with pytest.raises(HardwareError):  # latched: nothing more goes through this link
        robot.state()


def test_dropped_sockets_are_a_fault_not_a_silent_reconnect(link):
    robot, _, emu = link
    emu.inject("drop-sockets")
    with pytest.raises(HardwareError) as err:
        for _ in range(200):
            robot.command_twist(V_SLOW, 0.5)
            time.sleep(0.01)
    assert wait_until(lambda: at_rest(emu), 1.0)
    assert err.value.reason == "robot-link-lost"
    assert robot.faulted == "robot-link-lost"


PARENT = textwrap.dedent("""
    import sys, time
    import numpy as np
    from vservo.drivers.robot_link.proxy import SupervisedRobot

    if __name__ == "__main__":
        robot = SupervisedRobot(sys.argv[1], watchdog_hz=1.0)  # the controller waits 1 s: the child must act
        robot.connect()
        robot.command_twist(np.array([0.03, 0, 0, 0, 0, 0]), 0.5)
        print(robot.child_pid, flush=True)
        while True:
            robot.kick_watchdog()
            time.sleep(0.05)
""")


def test_kill_9_of_the_parent_makes_the_child_stop_the_arm_and_exit(emu, tmp_path):
    emu.link.inject("unfreeze-stream")
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    parent = subprocess.Popen([sys.executable, str(script), HOST], cwd=REPO, env=env, stdout=subprocess.PIPE,
                              text=True)
    try:
        child_pid = int(parent.stdout.readline())
        assert wait_until(lambda: moving(emu.link), 5.0)
        t0 = time.monotonic()
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=5)
        assert wait_until(lambda: at_rest(emu.link), 0.8)  # well before the 1 s RTDE watchdog
        assert time.monotonic() - t0 < 0.8
        assert emu.link.state()["stop_reason"] == "dashboard stop"

        def child_gone() -> bool:
            try:
                os.kill(child_pid, 0)
            except ProcessLookupError:
                return True
            return False

        assert wait_until(child_gone, 3.0)
    finally:
        if parent.poll() is None:
            parent.kill()


def _hold_the_gil(seconds: float) -> None:
    """A pause of this interpreter as a full garbage collection makes one (issue 9 item 1): the main
    thread keeps the GIL for `seconds`, so no other thread of this process (the keep-alive) runs."""
    saved = sys.getswitchinterval()
    sys.setswitchinterval(10.0)
    try:
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            pass
    finally:
        sys.setswitchinterval(saved)


def test_a_pause_of_the_parent_interpreter_does_not_starve_the_rtde_watchdog(link):
    """The child feeds the controller's watchdog itself: a 250 ms GIL pause of the parent (over the
    100 ms watchdog period, under the 500 ms heartbeat deadline) leaves the program running; the twist
    latched before the pause is braked from the child once the parent is silent for its 100 ms."""
    _, channel, emu = link
    assert channel.send(V_SLOW, 0.5)
    assert wait_until(lambda: moving(emu), 2.0)
    _hold_the_gil(0.25)
    state = emu.state()
    assert state["program_running"], f"the RTDE watchdog stopped the program: {state['stop_reason']}"
    assert wait_until(lambda: at_rest(emu), 1.0)  # braked, not latched
    assert emu.state()["program_running"]
    assert channel.send(V_SLOW, 0.5)  # the link is still usable
    assert wait_until(lambda: moving(emu), 2.0)


def test_a_parent_silent_past_the_heartbeat_deadline_lets_the_watchdog_end_the_program(emu):
    """A parent that hangs (alive, silent) must not keep the program enabled through its child: past the
    heartbeat deadline the child stops feeding and the controller's watchdog ends the program."""
    emu.link.inject("unfreeze-stream")
    robot = SupervisedRobot(HOST, heartbeat_deadline_s=0.3)
    robot.connect()
    try:
        robot.command_twist(V_SLOW, 0.5)
        assert wait_until(lambda: moving(emu.link), 2.0)
        assert wait_until(lambda: not emu.link.state()["program_running"], 2.0)
        assert "watchdog" in emu.link.state()["stop_reason"]
        assert wait_until(lambda: at_rest(emu.link), 1.0)
    finally:
        robot.close()
        emu.link.inject("unfreeze-stream")


def test_a_frozen_stream_is_braked_by_the_link_child_and_motion_refused_until_a_restart(emu):
    """The child watches the controller's timestamp itself (every 10 ms, not at the parent's next tick):
    frozen for the loop's limit, the arm is braked with the program still running (neither the heartbeat
    brake, 5 s here, nor the RTDE watchdog did it), twists are refused as "robot-state-stale", and only a
    control-script restart on a stream that advances again lifts that."""
    emu.link.inject("unfreeze-stream")
    robot = SupervisedRobot(HOST, brake_after_s=5.0, heartbeat_deadline_s=10.0)
    robot.connect()
    try:
        robot.command_twist(V_SLOW, 0.5)
        assert wait_until(lambda: moving(emu.link), 2.0)
        emu.link.inject("freeze-stream", mode="stale")
        assert wait_until(lambda: at_rest(emu.link), 1.0)
        state = emu.link.state()
        assert state["program_running"], state["stop_reason"]
        with pytest.raises(HardwareError) as err:
            robot.command_twist(V_SLOW, 0.5)
        assert err.value.reason == "robot-state-stale"
        with pytest.raises(HardwareError) as err:  # still frozen: no restart lifts the latch
            robot.restart_control_script()
        assert err.value.reason == "robot-state-stale"
        emu.link.inject("unfreeze-stream")
        robot.restart_control_script()
        robot.command_twist(V_SLOW, 0.5)
        assert wait_until(lambda: moving(emu.link), 2.0)
    finally:
        emu.link.inject("unfreeze-stream")
        robot.close()

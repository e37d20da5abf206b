"""The supervised robot link (issue 4, item 4) against the UR controller emulator: the ur-rtde control
client lives in a child process; the parent's calls time out; any lost link is a fault; the child stops
the arm and exits when its parent dies; the stop path through the dashboard is independent of RTDE; a
separate receive interface confirms standstill. What the arm did is read from the emulator."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from vservo.daemon.command_channel import CommandChannel
from vservo.drivers.feed_record import FeedRecord
from vservo.drivers.robot_link.child import LINK_NICE, LinkParams, _Child
from vservo.drivers.robot_link.proxy import SupervisedRobot
from vservo.servo.errors import HardwareError
from vservo.servo.safety.watchdogs import RobotStateFreshness
from vservo.sim_backends.ur_emulator.__main__ import EMULATOR_NICE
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


def test_a_command_timeout_brakes_the_arm_and_leaves_the_program_running(link):
    """No fresh twist for the command timeout: the keep-alive brakes to rest and confirms with speedStop
    (blocking: the child's feed waits meanwhile), and the controller's program stays up, ready for the
    next run's twist."""
    _, channel, emu = link
    assert channel.send(V_SLOW, 0.5)
    assert wait_until(lambda: moving(emu), 2.0)
    assert wait_until(lambda: channel.timeouts == 1, 2.0)  # nothing more sent: stale after 0.3 s
    assert wait_until(lambda: at_rest(emu), 1.0)
    time.sleep(0.5)  # the confirming speedStop and five watchdog periods of the child's feed after it
    state = emu.state()
    assert state["program_running"], state["stop_reason"]
    assert channel.send(V_SLOW, 0.5)
    assert wait_until(lambda: moving(emu), 2.0)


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
    err_path = tmp_path / "stderr.txt"
    with open(err_path, "w") as err:  # the child inherits it
        parent = subprocess.Popen([sys.executable, str(script), HOST], cwd=REPO, env=env,
                                  stdout=subprocess.PIPE, stderr=err, text=True)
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
        # its own one line, as a log line (time, level, logger), naming the parent's death: the SIGTERM
        # that death sent it is not the cause
        lines = [ln for ln in err_path.read_text().splitlines() if "parent gone" in ln]
        assert len(lines) == 1, err_path.read_text()
        assert re.fullmatch(rf"\d{{4}}-\d\d-\d\d [\d:,]+ ERROR vservo\.robot_link\.child: parent gone "
                            rf"\(parent process {parent.pid} exited\): arm stopped through the dashboard, "
                            "exiting", lines[0]), lines[0]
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


LOGGING_PARENT = textwrap.dedent("""
    import logging, sys, time
    import numpy as np
    from vservo.drivers.robot_link.proxy import SupervisedRobot

    if __name__ == "__main__":
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
        robot = SupervisedRobot(sys.argv[1])
        robot.connect()
        robot.command_twist(np.array([0.03, 0, 0, 0, 0, 0]), 0.5)
        time.sleep(0.25)  # no request for 250 ms: the child brakes after its 100 ms
        robot.close()
""")


def test_the_child_logs_as_its_parent_does_and_an_orderly_close_is_no_fault(emu, tmp_path):
    """The child's lines are log lines in its parent's format and level (a spawned interpreter has no
    logging of its own); closing the link (a converged run, a service stopping) disconnects the control
    client under the child's watchdog feed, which is no lost link."""
    emu.link.inject("unfreeze-stream")
    script = tmp_path / "parent.py"
    script.write_text(LOGGING_PARENT)
    err_path = tmp_path / "stderr.txt"
    with open(err_path, "w") as err:
        proc = subprocess.run([sys.executable, str(script), HOST], cwd=REPO, stderr=err, timeout=60,
                              env=dict(os.environ, PYTHONPATH=str(REPO)))
    text = err_path.read_text()
    assert proc.returncode == 0, text
    braking = [ln for ln in text.splitlines() if "parent silent for" in ln]
    assert len(braking) == 1, text
    assert re.fullmatch(r"\d{4}-\d\d-\d\d [\d:,]+ ERROR vservo\.robot_link\.child: parent silent for \d+ ms: "
                        r"braking", braking[0]), braking[0]
    assert "watchdog feed stopped" not in text and "control link lost" not in text, text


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


class _ClosingRobot:
    """What the child's watchdog feed touches of its URRobot; `close()` as URRobot's drops the client."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self.open = True
        self.feeds = FeedRecord()

    def control_connected(self) -> bool:
        return self.open

    def controller_timestamp(self) -> float:
        return time.monotonic()

    def kick_watchdog(self) -> bool:
        self.feeds.fed()
        return True


def test_a_feed_that_waits_on_an_orderly_close_logs_no_fault(caplog):
    """The child's feed can be waiting for the robot's lock while the parent's close runs under it (a
    loaded host stretches that window): once the lock is free the control client is gone, which is the
    close, not a lost link."""
    child = _Child.__new__(_Child)  # the feed's own state, no ur-rtde client
    child.params = LinkParams("127.0.0.1")
    child.robot = _ClosingRobot()
    child._closing = threading.Event()
    child.heartbeat = None
    child.kick_ok = True
    child._late_logged = 0.0
    child.freshness = RobotStateFreshness(1.0)
    child.stale = None
    feed = threading.Thread(target=child.feed_watchdog)
    with child.robot._lock:  # the close holds the lock ...
        feed.start()
        time.sleep(0.05)  # ... while the feed wakes and waits for it
        child._closing.set()
        child.robot.open = False
    feed.join(timeout=2.0)
    assert not feed.is_alive()
    assert not [r for r in caplog.records if "watchdog feed stopped" in r.getMessage()], caplog.text


def _nice_of_every_thread(pid: int) -> set[int]:
    """The nice value (field 19 of /proc/PID/task/TID/stat) of each thread of a process."""
    values = set()
    for stat in Path(f"/proc/{pid}/task").glob("*/stat"):
        fields = stat.read_text().rsplit(")", 1)[1].split()
        values.add(int(fields[16]))  # fields after "(comm)" start at field 3: nice is field 19
    return values


def _may_raise_priority() -> bool:
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_NICE)
    return os.geteuid() == 0 or soft == resource.RLIM_INFINITY or 20 - soft <= LINK_NICE


@pytest.mark.skipif(not _may_raise_priority(), reason="may not lower nice (not root, no RLIMIT_NICE)")
def test_the_link_child_and_the_emulator_run_ahead_of_other_work(link, emu):
    """The feed of the RTDE watchdog must not wait behind a busy host's other work: every thread of the
    link child (the ur-rtde client's too) and of the emulator, a controller of its own, runs at nice -10."""
    robot, _, _ = link
    assert _nice_of_every_thread(robot.child_pid) == {LINK_NICE}
    assert _nice_of_every_thread(emu.proc.pid) == {EMULATOR_NICE}

"""The UR controller emulator against the real ur-rtde 1.6.5 clients, plus the controller model alone.

Closed forms used: constant twist → displacement v·Δt and rotation exp(ωΔt); speedl's ramp loses
|v|²/(2a) of travel; stopl(a) from speed v brakes over v²/(2a). Times are controller timestamps.
"""

from __future__ import annotations

import hashlib
import signal
import socket
import struct
import subprocess
import sys
import threading
import time

import dashboard_client
import numpy as np
import pytest
import rtde_control
import rtde_receive

from vservo.servo import ur5e
from vservo.servo.errors import HardwareError
from vservo.servo.se3 import exp_so3, log_so3
from vservo.sim_backends.ur_emulator.controller import RUNTIME_PLAYING, Controller
from vservo.sim_backends.ur_emulator.emulator import DEFAULT_Q
from vservo.sim_backends.ur_emulator.link import EmulatorLink, EmulatorProcess, wait_until
from vservo.sim_backends.ur_emulator.motion import PROGRAM_STOP_DECEL, dls_joint_velocity
from vservo.sim_backends.ur_emulator.profiles import PROFILES

pytestmark = pytest.mark.sim

HOST, HOST_SIDE, HOST_CB3, HOST_SPARE = "127.0.0.2", "127.0.0.3", "127.0.0.4", "127.0.0.6"
UNLOCK_DELAY = 0.5
# sha256 of the control script ur-rtde 1.6.5 uploads (version-dependent lines differ per profile).
# A ur-rtde upgrade changes these: re-check the mirrored handshake in controller.py, then re-pin.
PINNED_SCRIPT_SHA256 = {
    "e-series": "596761a93dfb175355b265245f9b94f8807528bf7ff85a654a61448f82ae8bf8",
    "cb3": "03eab57fade59ca03c8df5453c7aa11165f65a89edd68df6111951ba43318b10",
}


def sample(rx: rtde_receive.RTDEReceiveInterface) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """(timestamp, TCP pose, q, TCP speed) all from one data package."""
    while True:
        t = rx.getTimestamp()
        pose, q, v = (
            np.array(rx.getActualTCPPose()),
            np.array(rx.getActualQ()),
            np.array(rx.getActualTCPSpeed()),
        )
        if rx.getTimestamp() == t:
            return t, pose, q, v


def wait_controller_time(rx: rtde_receive.RTDEReceiveInterface, t: float) -> None:
    assert wait_until(lambda: rx.getTimestamp() >= t, timeout=5.0), "controller time stopped advancing"


def raw_rtde_timestamps(host: str, frequency: float, n: int) -> list[float]:
    """`timestamp` of n consecutive data packages, from a bare RTDE session (V, O, S, then U...)."""

    def message(kind: str, body: bytes = b"") -> bytes:
        return struct.pack(">HB", 3 + len(body), ord(kind)) + body

    def read(s: socket.socket) -> tuple[str, bytes]:
        header = b""
        while len(header) < 3:
            header += s.recv(3 - len(header))
        size, kind = struct.unpack(">HB", header)
        body = b""
        while len(body) < size - 3:
            body += s.recv(size - 3 - len(body))
        return chr(kind), body

    with socket.create_connection((host, 30004), timeout=2.0) as s:
        s.sendall(message("V", struct.pack(">H", 2)))
        assert read(s) == ("V", b"\x01")
        s.sendall(message("O", struct.pack(">d", frequency) + b"timestamp,"))
        assert read(s)[1][1:] == b"DOUBLE"
        s.sendall(message("S"))
        assert read(s) == ("S", b"\x01")
        stamps = []
        while len(stamps) < n:
            kind, body = read(s)
            if kind == "U":
                stamps.append(struct.unpack(">d", body[1:9])[0])
        return stamps


def rotation(pose: np.ndarray) -> np.ndarray:
    return exp_so3(pose[3:])


# ------------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def emu(ur_emulator_factory):
    return ur_emulator_factory(HOST, unlock_delay=UNLOCK_DELAY)


@pytest.fixture(scope="module")
def rx(emu):
    r = rtde_receive.RTDEReceiveInterface(HOST)
    yield r
    r.disconnect()


@pytest.fixture(scope="module")
def ctrl(emu, rx):
    c = rtde_control.RTDEControlInterface(HOST)
    yield c
    c.stopScript()
    c.disconnect()


@pytest.fixture(scope="module")
def dash(emu):
    d = dashboard_client.DashboardClient(HOST)
    d.connect()
    yield d
    d.disconnect()


@pytest.fixture
def robot(emu, rx, ctrl, dash):
    """The control interface on a ready robot: no safety stop, script running, no watchdog, at DEFAULT_Q."""
    link = emu.link
    st = link.state()
    if st["protective_stop"]:
        time.sleep(UNLOCK_DELAY)
        dash.unlockProtectiveStop()
    if st["watchdog_hz"] is not None:
        ctrl.stopScript()
    if not ctrl.isProgramRunning():
        # a refused command clears input_int_register_0; without that the new script would execute the
        # stale real-time command left there (as the real rtde_control script does)
        assert not ctrl.speedStop(10.0)
        link.set_q(DEFAULT_Q)
        assert ctrl.reuploadScript()
        assert wait_until(ctrl.isProgramRunning)
    assert ctrl.speedStop(10.0)
    link.set_q(DEFAULT_Q)
    wait_controller_time(rx, link.state()["t"] + 0.004)
    return ctrl


# ------------------------------------------------------------------------------------------ motion
def test_speedl_translates_tcp_by_v_times_t(robot, rx):
    v, a = np.array([0.05, -0.02, 0.03, 0.0, 0.0, 0.0]), 0.5
    speed = float(np.linalg.norm(v[:3]))
    t0, p0, _, _ = sample(rx)
    assert robot.speedL(v.tolist(), a, 0.0)
    wait_controller_time(rx, t0 + speed / a + 0.1)  # past the ramp
    t1, p1, _, v1 = sample(rx)
    wait_controller_time(rx, t1 + 0.25)
    t2, p2, _, _ = sample(rx)
    assert robot.speedStop(10.0)

    np.testing.assert_allclose(v1, v, atol=1e-4)  # actual TCP speed = commanded twist
    np.testing.assert_allclose(p2[:3] - p1[:3], v[:3] * (t2 - t1), atol=2e-4)
    # whole run: v·T minus the ramp's lost travel |v|²/(2a), plus up to 20 ms command latency
    d = p2[:3] - p0[:3]
    u = v[:3] / speed
    deficit = speed * (t2 - t0) - float(d @ u)
    ramp_loss = speed**2 / (2 * a)
    assert ramp_loss - 2e-4 <= deficit <= ramp_loss + speed * 0.02
    assert np.linalg.norm(np.cross(d, u)) < 2e-4  # straight line
    assert np.linalg.norm(log_so3(rotation(p2) @ rotation(p0).T)) < 1e-4  # orientation held


def test_speedl_rotates_about_the_tcp(robot, rx):
    w, a = np.array([0.0, 0.1, 0.2]), 1.0
    assert robot.speedL([0.0, 0.0, 0.0, *w], a, 0.0)
    t1, p1, _, _ = sample(rx)
    wait_controller_time(rx, t1 + 0.3)  # |ω|/a = 0.22 s ramp
    t1, p1, _, _ = sample(rx)
    wait_controller_time(rx, t1 + 0.3)
    t2, p2, _, _ = sample(rx)
    assert robot.speedStop(10.0)
    np.testing.assert_allclose(p2[:3], p1[:3], atol=1e-4)  # the twist's reference point is the TCP
    np.testing.assert_allclose(log_so3(rotation(p2) @ rotation(p1).T), w * (t2 - t1), atol=1e-4)


def test_speedj_moves_joints_by_qd_times_t(robot, rx):
    qd = np.array([0.1, 0.0, 0.0, 0.0, 0.0, -0.2])
    assert robot.speedJ(qd.tolist(), 1.0, 0.0)
    t0, _, _, _ = sample(rx)
    wait_controller_time(rx, t0 + 0.3)  # ramp 0.2 s
    t1, _, q1, _ = sample(rx)
    wait_controller_time(rx, t1 + 0.2)
    t2, _, q2, _ = sample(rx)
    assert robot.speedStop(10.0)
    np.testing.assert_allclose(q2 - q1, qd * (t2 - t1), atol=1e-9)


def test_speedstop_brakes_over_v_squared_over_2a(robot, rx):
    v, decel = 0.1, 0.5
    assert robot.speedL([v, 0, 0, 0, 0, 0], 1.0, 0.0)
    t0, _, _, _ = sample(rx)
    wait_controller_time(rx, t0 + 0.2)
    assert sample(rx)[3][0] == pytest.approx(v, abs=1e-4)
    result: list[bool] = []
    stopper = threading.Thread(
        target=lambda: result.append(robot.speedStop(decel))
    )  # blocks until standstill
    stopper.start()
    braking = []  # (position, speed) seen while decelerating
    while stopper.is_alive():
        _, p, _, vel = sample(rx)
        if 0.01 < vel[0] < 0.99 * v:
            braking.append((p[0], vel[0]))
    stopper.join()
    assert result == [True]
    wait_controller_time(rx, rx.getTimestamp() + 0.004)
    _, p_end, _, v_end = sample(rx)
    assert np.linalg.norm(v_end) == 0.0
    assert braking, "no package seen during the deceleration"
    for x, speed in braking:  # constant deceleration: from speed s the arm still travels s²/(2a)
        assert p_end[0] - x == pytest.approx(speed**2 / (2 * decel), abs=2e-4)


# ------------------------------------------------------------------------------------------ watchdog
def test_watchdog_stops_the_program_100ms_after_the_last_update(robot, rx, emu):
    assert robot.setWatchdog(10.0)
    assert emu.link.state()["watchdog_hz"] == 10.0
    t_before = rx.getTimestamp()
    assert robot.speedL([0.05, 0, 0, 0, 0, 0], 1.0, 0.0)  # the last update of input_int_register_0
    t_after = rx.getTimestamp()  # the update landed in [t_before, t_after + one package]
    assert wait_until(lambda: rx.getRuntimeState() != RUNTIME_PLAYING)
    assert wait_until(lambda: np.linalg.norm(rx.getActualTCPSpeed()) == 0.0)
    t_stop = emu.link.state()["stop_t"]  # the controller's own record of the stop
    assert "watchdog" in emu.link.state()["stop_reason"]
    # 1/f after the update; 20 ms slack for the emulator's reader thread to see the package on a busy host
    assert t_stop - t_before >= 0.1, (t_before, t_stop)
    assert t_stop - t_after <= 0.1 + 0.02, (t_after, t_stop)
    assert np.linalg.norm(emu.link.state()["qd"]) == 0.0  # standstill, the twist not latched
    assert wait_until(lambda: not robot.isProgramRunning())
    assert emu.link.state()["watchdog_hz"] is None  # UR removes watchdogs when the program stops
    assert not robot.speedL([0.05, 0, 0, 0, 0, 0], 1.0, 0.0)


def test_watchdog_fed_by_kicks_keeps_the_arm_moving(robot, rx, emu):
    hz = 2.0  # a long period keeps the test meaningful on a loaded host; it runs for 1.6 periods
    assert robot.setWatchdog(hz)
    assert robot.speedL([0.05, 0, 0, 0, 0, 0], 1.0, 0.0)
    assert wait_until(lambda: rx.getActualTCPSpeed()[0] > 0.0)  # a kick sooner could overwrite the speedL
    t0 = rx.getTimestamp()
    while rx.getTimestamp() < t0 + 0.8:
        assert robot.kickWatchdog()
        time.sleep(0.01)
    assert robot.isProgramRunning()
    assert emu.link.state()["watchdog_hz"] == hz
    assert rx.getActualTCPSpeed()[0] == pytest.approx(0.05, abs=1e-4)
    assert robot.speedStop(10.0)
    robot.stopScript()


# ------------------------------------------------------------------------------------------ safety
def test_protective_stop_refuses_commands_until_unlock_and_reupload(robot, rx, emu, dash):
    v = [0.05, 0, 0, 0, 0, 0]
    n_scripts = len(emu.link.state()["scripts_sha256"])
    assert robot.speedL(v, 1.0, 0.0)
    emu.link.inject("protective-stop")
    assert wait_until(rx.isProtectiveStopped)
    assert rx.getSafetyMode() == 3
    assert rx.getSafetyStatusBits() & (1 << 2)
    assert wait_until(lambda: np.linalg.norm(rx.getActualTCPSpeed()) == 0.0)
    assert wait_until(lambda: not robot.isProgramRunning())  # the control interface reads its own stream
    assert not robot.speedL(v, 1.0, 0.0)
    with pytest.raises(RuntimeError, match="Cannot unlock protective stop"):
        dash.unlockProtectiveStop()  # within the unlock delay
    time.sleep(UNLOCK_DELAY)
    dash.unlockProtectiveStop()
    assert wait_until(lambda: rx.getSafetyMode() == 1)
    assert robot.reuploadScript()
    assert wait_until(robot.isProgramRunning)
    assert robot.speedL(v, 1.0, 0.0)
    assert wait_until(lambda: rx.getActualTCPSpeed()[0] > 0.01)
    assert robot.speedStop(10.0)
    scripts = emu.link.state()["scripts_sha256"]
    assert len(scripts) == n_scripts + 1 and len(set(scripts)) == 1


def test_trigger_protective_stop_command(robot, rx, emu):
    robot.triggerProtectiveStop()  # id 31
    assert wait_until(rx.isProtectiveStopped)
    assert "triggerProtectiveStop" in emu.link.state()["stop_reason"]


def test_joint_speed_over_limit_is_a_protective_stop(robot, rx, emu):
    assert robot.speedJ([3.5, 0, 0, 0, 0, 0], 10.0, 0.0)  # over the 180 °/s limit once ramped up
    fastest = 0.0
    deadline = time.monotonic() + 2.0
    while not rx.isProtectiveStopped() and time.monotonic() < deadline:
        fastest = max(fastest, float(np.max(np.abs(rx.getActualQd()))))
    assert rx.isProtectiveStopped()
    assert fastest <= ur5e.QD_MAX[0] + 1e-9
    assert "speed" in emu.link.state()["stop_reason"]


@pytest.mark.parametrize("joint", [0, 2])  # the elbow is limited to ±π, the others to ±2π
def test_joint_position_limit_is_a_protective_stop(robot, rx, emu, joint):
    q = DEFAULT_Q.copy()
    q[joint] = ur5e.Q_MAX[joint] - 0.02
    emu.link.set_q(q)
    qd = np.zeros(6)
    qd[joint] = 0.5
    assert robot.speedJ(qd.tolist(), 5.0, 0.0)
    assert wait_until(rx.isProtectiveStopped)
    assert "position" in emu.link.state()["stop_reason"]
    final = np.array(emu.link.state()["q"])[joint]
    assert ur5e.Q_MAX[joint] - 0.005 <= final <= ur5e.Q_MAX[joint]


# ------------------------------------------------------------------------------------------ script identity
def test_uploaded_script_hash_is_pinned(robot, emu):
    st = emu.link.state()
    text = emu.link.script_text()
    assert st["script_sha256"] == PINNED_SCRIPT_SHA256["e-series"]
    assert hashlib.sha256(text.encode()).hexdigest() == st["script_sha256"]  # hash checked independently
    assert text.startswith("def rtde_control():\n") and text.endswith("\nend\n")
    assert "# int register offset\n0" in text  # lower register range injected


# ------------------------------------------------------------------------------------------ CB3 profile
def test_cb3_profile_streams_at_125hz(ur_emulator_factory):
    emu = ur_emulator_factory(HOST_CB3, profile="cb3")
    r = rtde_receive.RTDEReceiveInterface(HOST_CB3)
    c = rtde_control.RTDEControlInterface(HOST_CB3)
    try:
        stamps = []
        t_end = r.getTimestamp() + 0.3
        while (t := r.getTimestamp()) < t_end:
            if not stamps or t != stamps[-1]:
                stamps.append(t)
            time.sleep(0.0005)
        steps = np.diff(stamps) / PROFILES["cb3"].dt
        np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)  # whole 8 ms controller periods
        # every package, read with a minimal RTDE client of our own: consecutive stamps 8 ms apart
        raw = raw_rtde_timestamps(HOST_CB3, frequency=125.0, n=40)
        np.testing.assert_allclose(np.diff(raw), PROFILES["cb3"].dt, atol=1e-9)
        assert emu.link.state()["script_sha256"] == PINNED_SCRIPT_SHA256["cb3"]
        assert c.speedL([0, 0, 0.02, 0, 0, 0], 1.0, 0.0)
        assert wait_until(lambda: r.getActualTCPSpeed()[2] > 0.019)
        assert c.speedStop(10.0)
    finally:
        c.stopScript()
        c.disconnect()
        r.disconnect()


# ------------------------------------------------------------------------------ side by side, faults
SIDE_Q = DEFAULT_Q + np.radians([10.0, -5.0, 5.0, 0.0, 20.0, -30.0])


@pytest.fixture(scope="module")
def side(ur_emulator_factory):
    return ur_emulator_factory(HOST_SIDE, initial_q=SIDE_Q)


@pytest.fixture(scope="module")
def rx_side(side):
    r = rtde_receive.RTDEReceiveInterface(HOST_SIDE)
    yield r
    r.disconnect()


def test_two_emulators_side_by_side(robot, emu, side, rx_side):
    np.testing.assert_allclose(rx_side.getActualQ(), SIDE_Q, atol=1e-9)  # --initial-q honoured
    c = rtde_control.RTDEControlInterface(HOST_SIDE)
    try:
        assert c.speedL([0, 0.03, 0, 0, 0, 0], 1.0, 0.0)
        assert wait_until(lambda: rx_side.getActualTCPSpeed()[1] > 0.029)
        assert np.linalg.norm(emu.link.state()["qd"]) == 0.0  # the other arm stands still
        assert side.link.state()["script_sha256"] == emu.link.state()["script_sha256"]
        assert c.speedStop(10.0)
    finally:
        c.stopScript()
        c.disconnect()


def test_freeze_stream(side, rx_side):
    try:
        side.link.inject("freeze-stream")  # no packages
        time.sleep(0.1)  # let packages in flight arrive
        t_frozen = rx_side.getTimestamp()
        time.sleep(0.1)
        assert rx_side.getTimestamp() == t_frozen
        assert side.link.state()["t"] > t_frozen + 0.09  # controller time goes on
        side.link.inject("unfreeze-stream")
        assert wait_until(lambda: rx_side.getTimestamp() > t_frozen + 0.09)
        side.link.inject("freeze-stream", mode="stale")  # packages keep coming, timestamp frozen
        time.sleep(0.1)
        t_stale = rx_side.getTimestamp()
        time.sleep(0.1)
        assert rx_side.getTimestamp() == t_stale and rx_side.isConnected()
    finally:
        side.link.inject("unfreeze-stream")
    assert wait_until(lambda: rx_side.getTimestamp() > t_stale)


def test_emergency_stop_and_power_up(side, rx_side):
    side.link.inject("e-stop")
    assert wait_until(rx_side.isEmergencyStopped)
    assert rx_side.getSafetyMode() == 7 and rx_side.getRobotMode() == 3
    side.link.inject("clear-e-stop")
    assert wait_until(lambda: rx_side.getSafetyMode() == 1)
    assert rx_side.getRobotMode() == 3  # still powered off
    d = dashboard_client.DashboardClient(HOST_SIDE)
    d.connect()
    d.powerOn()
    d.brakeRelease()
    d.disconnect()
    assert wait_until(lambda: rx_side.getRobotMode() == 7)


def test_refuse_connections(side):
    side.link.inject("refuse-connections", on=True)
    for port in (29999, 30003, 30004):
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection((HOST_SIDE, port), timeout=1.0).close()
    side.link.inject("refuse-connections", on=False)
    socket.create_connection((HOST_SIDE, 30004), timeout=1.0).close()


def test_drop_sockets_closes_every_client(side, rx_side):
    with socket.create_connection((HOST_SIDE, 29999), timeout=1.0) as s:
        assert s.recv(100).startswith(b"Connected")
        assert side.link.inject("drop-sockets")["closed"] >= 2  # dashboard + RTDE receive
        assert s.recv(100) == b""
    assert wait_until(lambda: not rx_side.isConnected(), timeout=4.0)


def test_emulator_process_errors_and_clean_exit(emu):
    with pytest.raises(HardwareError, match=f"UR emulator on {HOST} exited: .*cannot listen"):
        EmulatorProcess(HOST).start()  # the address is taken by this module's emulator
    with pytest.raises(HardwareError, match="unknown fault"):
        emu.link.inject("meteor-strike")
    with socket.create_connection((HOST, 30004), timeout=2.0) as s:  # a malformed output setup
        s.sendall(struct.pack(">HB", 3 + 10, ord("O")) + b"\xff" * 10)
        assert s.recv(100) == b""  # that client is dropped ...
    assert raw_rtde_timestamps(HOST, 500.0, 3)  # ... the server serves the next one
    with pytest.raises(HardwareError, match="unreachable"):
        EmulatorLink(HOST_SPARE, timeout=0.5).state()
    spare = EmulatorProcess(HOST_SPARE).start()
    assert spare.proc is not None
    spare.proc.send_signal(signal.SIGINT)
    assert spare.proc.wait(timeout=5.0) == 0
    assert "stopped" in spare.log_path.read_text()
    spare.stop()
    assert not spare.log_path.exists()  # a clean exit leaves no temporary log behind


CONTROL_CLIENT = """
import sys, time, rtde_control
c = rtde_control.RTDEControlInterface(sys.argv[1])
c.setWatchdog(1.0)
print("connected", flush=True)
time.sleep(30)
"""


def test_dropped_link_makes_the_control_client_reupload_without_watchdog():
    # docs/facts/ur-rtde-facts.md: after a disconnect the control client reconnects by itself and
    # re-uploads its script without re-arming the watchdog. (In 1.6.5 its receive thread never resets
    # `should_reconnect`: it goes on reconnecting a few times, then stalls.) Run in a child: it may crash.
    with EmulatorProcess(HOST_SPARE) as spare:
        child = subprocess.Popen(
            [sys.executable, "-c", CONTROL_CLIENT, HOST_SPARE],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        try:
            assert child.stdout is not None and child.stdout.readline().strip() == "connected"
            assert spare.link.state()["watchdog_hz"] == 1.0
            spare.link.inject("drop-sockets")
            assert wait_until(lambda: len(spare.link.state()["scripts_sha256"]) >= 2, timeout=5.0)
            time.sleep(0.5)
            assert spare.link.state()["watchdog_hz"] is None  # re-uploaded, never re-armed
        finally:
            child.kill()
            child.wait()


# ------------------------------------------------------------------------------------------ the model alone
MINIMAL_SCRIPT = "def rtde_control():\n    global reg_offset_int = # int register offset\n0\nend\n"


def playing_controller() -> Controller:
    c = Controller(PROFILES["e-series"], DEFAULT_Q, unlock_delay=0.0)
    c.start_program(MINIMAL_SCRIPT)
    assert c.playing and c.out_int[0] == 1
    return c


def test_handshake_ready_done_clear():
    c = playing_controller()
    c.write_inputs(
        {"input_int_register_0": 35, "input_double_register_0": 10.0}
    )  # setWatchdog, not real-time
    c.step()
    assert c.out_int[0] == 2 and c.watchdog is not None
    c.step()  # the command stays in the register: executed once only, "done" held
    assert c.out_int[0] == 2
    c.write_inputs({"input_int_register_0": 0})
    c.step()
    assert c.out_int[0] == 1
    c.write_inputs({"input_int_register_0": 10, **{f"input_double_register_{i}": 0.0 for i in range(8)}})
    c.step()
    assert c.out_int[0] == 1 and c.motion.mode == "speedl"  # real-time: ready again at once


def test_speedl_ramp_is_the_discrete_acceleration_limit():
    c = playing_controller()
    v, a = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0]), 2.0
    c.write_inputs(
        {
            "input_int_register_0": 10,
            "input_double_register_6": a,
            **{f"input_double_register_{i}": v[i] for i in range(6)},
        }
    )
    for n in range(1, 40):
        c.step()
        V = ur5e.jacobian(c.q) @ c.qd
        np.testing.assert_allclose(V, v * min(1.0, n * a * c.dt / 0.1), atol=1e-4)  # J moves within a step


def test_watchdog_trips_after_one_over_f_of_controller_time():
    c = playing_controller()
    c.write_inputs({"input_int_register_0": 35, "input_double_register_0": 10.0})
    c.step()
    t_last = c.t
    c.write_inputs({"input_int_register_0": 0})  # the last update
    while c.playing:
        c.step()
    assert 0.1 < c.t - t_last <= 0.1 + 2 * c.dt
    assert c.watchdog is None


def test_dls_inverse_is_exact_away_from_singularities():
    J = ur5e.jacobian(DEFAULT_Q)
    V = np.array([0.1, -0.05, 0.02, 0.1, 0.2, -0.3])
    np.testing.assert_allclose(J @ dls_joint_velocity(J, V), V, atol=1e-5)


def test_program_stop_decelerates_at_the_stop_rate():
    c = playing_controller()
    qd = np.array([0.5, -0.3, 0.0, 0.0, 0.0, 0.2])
    c.write_inputs(
        {
            "input_int_register_0": 9,
            "input_double_register_6": 40.0,
            **{f"input_double_register_{i}": qd[i] for i in range(6)},
        }
    )
    for _ in range(10):  # 40 rad/s² reaches 0.5 rad/s in 7 periods
        c.step()
    np.testing.assert_allclose(c.qd, qd)
    c.write_inputs({"input_int_register_0": 255})  # stopScript
    speeds = []
    while np.any(c.qd) and len(speeds) < 100:
        c.step()
        speeds.append(np.max(np.abs(c.qd)))
    assert not c.playing
    # the leading joint loses PROGRAM_STOP_DECEL·dt per period: 0.5 rad/s → 0 in 0.05 s
    np.testing.assert_allclose(np.diff([0.5, *speeds]), -PROGRAM_STOP_DECEL * c.dt, atol=1e-12)


def test_a_command_overwritten_within_one_period_is_never_seen():
    # the script samples input_int_register_0 once per period, as the real one does: a kick (0) right
    # after a speedL replaces it before the controller looks (why URRobot guards its kicks)
    c = playing_controller()
    c.write_inputs(
        {"input_int_register_0": 10, "input_double_register_0": 0.1, "input_double_register_6": 1.0}
    )
    c.write_inputs({"input_int_register_0": 0})
    c.step()
    assert c.motion.mode == "idle"
    c.write_inputs({"input_int_register_0": 10})
    c.step()
    c.write_inputs({"input_int_register_0": 0})
    c.step()
    assert c.motion.mode == "speedl"  # seen once: the speed thread keeps going

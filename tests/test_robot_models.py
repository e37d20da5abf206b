"""The arm model at connect, against the emulator impersonating a model (sim.emulator.model): the
dashboard and the RTDE version tell which arm it is, a mismatch is refused before anything moves, the
TCP offset comes from the controller, and a UR10e cell converges (judged by the final camera pose from
the emulator's joints through the UR10e's own kinematics)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vservo.daemon.app.cell import X_EC_of, sim_initial_q
from vservo.daemon.app.replay import replay
from vservo.daemon.app.run import run_once
from vservo.daemon.config import load_config
from vservo.drivers.recording import read_recording
from vservo.drivers.ur_identity import identify
from vservo.drivers.ur_robot import URRobot
from vservo.servo.errors import HardwareError
from vservo.servo.kinematics import MODELS
from vservo.servo.se3 import pose_distance, pose_from_rotvec

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.sim
TCP_POSE = [0.01, -0.02, 0.15, 0.0, 0.2, 0.1]  # x y z (m), rotation vector (rad)
# as tests/test_serve.py: a smaller image and a 5 Hz RTDE watchdog, so that this shared 2-core machine's
# load does not starve the loop (the convergence criteria are the closed-loop tests')
LIGHT = ["camera.width=320", "camera.height=240", "robot.watchdog_hz=5", "loop.max_duration_s=40"]


def test_the_controller_tells_its_model_and_tcp_offset(ur_emulator_factory):
    emu = ur_emulator_factory("127.0.0.81", model="ur10e", tcp_offset=TCP_POSE)
    ident = identify("127.0.0.81")
    assert (ident.model, ident.dashboard_model, ident.generation) == ("ur10e", "UR10", "e-series")
    robot = URRobot("127.0.0.81", model="ur10e")
    robot.connect()
    try:
        X_EP = pose_from_rotvec(TCP_POSE[:3], TCP_POSE[3:])
        np.testing.assert_allclose(robot.tcp_offset(), X_EP, atol=1e-12)
        state = robot.state()
        # the reported TCP is the UR10e's flange (not the UR5e's) carried by the offset
        np.testing.assert_allclose(state.X_BE, MODELS["ur10e"].with_tcp(X_EP).fk(state.q), atol=1e-9)
    finally:
        robot.close()
    with pytest.raises(HardwareError, match=r"robot\.model is ur5e: refusing") as err:
        URRobot("127.0.0.81", model="ur5e").connect()
    assert err.value.reason == "robot-model-mismatch"
    assert emu.link.state()["scripts_sha256"][-1:] == emu.link.state()["scripts_sha256"][:1]  # one upload


def test_a_cb3_arm_is_told_from_its_controller_version(ur_emulator_factory):
    ur_emulator_factory("127.0.0.82", model="ur5")  # profile cb3 from the model
    ident = identify("127.0.0.82")
    assert (ident.model, ident.generation, ident.version[0]) == ("ur5", "cb3", 3)


def test_run_with_another_model_than_the_emulated_arm_exits_3_and_never_moves(ur_emulator_factory):
    config = load_config(REPO / "config" / "sim.yaml", ["robot.host=127.0.0.83"])
    emu = ur_emulator_factory("127.0.0.83", model="ur5e", initial_q=sim_initial_q(config, config.sim))
    before = emu.link.state()
    proc = subprocess.run(
        [sys.executable, "-m", "vservo", "run", "--config", "config/sim.yaml", "--set",
         "robot.host=127.0.0.83", "--set", "robot.model=ur10e", "--set", "sim.emulator.start=false"],
        cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 3, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("vservo: error:")]
    assert len(errors) == 1 and "ur5e" in errors[0] and "robot.model is ur10e" in errors[0], proc.stderr
    assert "Traceback" not in proc.stderr
    after = emu.link.state()
    assert after["scripts_sha256"] == before["scripts_sha256"] == []  # no control script was uploaded
    np.testing.assert_array_equal(after["q"], before["q"])
    assert max(abs(v) for v in after["qd"]) == 0.0


def test_a_ur10e_cell_converges_onto_the_goal():
    config = load_config(REPO / "config" / "sim.yaml", [
        "robot.host=127.0.0.84", "robot.model=ur10e", "sim.emulator.model=ur10e", *LIGHT])
    summary = run_once(config)
    assert summary.converged, summary
    assert summary.initial_error_px > 20.0 and summary.final_error_px < 1.0
    X_BC = MODELS["ur10e"].flange(np.asarray(summary.final_q)) @ X_EC_of(config)
    X_BD = config.sim.target_in_base.matrix() @ config.goal.camera_in_target.matrix()
    dist_m, angle_rad = pose_distance(X_BC, X_BD)
    assert dist_m < 0.005 and np.rad2deg(angle_rad) < 1.0


def test_a_tcp_offset_read_from_the_controller_is_servoed_with(tmp_path):
    """With a 15 cm tool turned 120° about the flange z the commands are the TCP's (speedL moves the
    TCP): the camera, which rides on the flange, still ends on the goal. (Commands computed for the
    flange, X_EC instead of X_EP⁻¹ X_EC, are turned by 120° and lose the tag: checked.)"""
    tcp = "{translation_m: [0.0, 0.0, 0.15], rotation_uthetadeg: [0.0, 0.0, 120.0]}"
    config = load_config(REPO / "config" / "sim.yaml", [
        "robot.host=127.0.0.85", f"sim.emulator.tcp_offset={tcp}", "camera.width=320",
        "camera.height=240", "robot.watchdog_hz=5", "loop.max_duration_s=40"])
    summary = run_once(config, record=str(tmp_path / "run.mcap"))
    assert summary.converged, summary
    # the recording holds the TCP offset: replay commands the same TCP twists, bit for bit
    report = replay(read_recording(tmp_path / "run.mcap"))
    assert report.commands_match and report.max_abs_diff == 0.0, report
    X_BC = MODELS["ur5e"].flange(np.asarray(summary.final_q)) @ X_EC_of(config)
    X_BD = config.sim.target_in_base.matrix() @ config.goal.camera_in_target.matrix()
    dist_m, angle_rad = pose_distance(X_BC, X_BD)
    assert dist_m < 0.005 and np.rad2deg(angle_rad) < 1.0

"""The fixed-camera cell (config/sim-fixed.yaml) in closed loop, on the real code path: MuJoCo renders the
camera on its stand watching the tag on the flange -> OpenCV AprilTag detector -> a law in its
eye-to-hand form (servo/mount.py) -> safety filter -> the real ur-rtde client -> UR controller emulator.

Convergence is judged by the loop's pixel error and, independently, by the tool marker's pose from the
emulator's final joint angles (forward kinematics, the rendered X_EM and X_BC) against the goal X_CM*."""

from pathlib import Path

import numpy as np
import pytest

from vservo.daemon.app.cell import sim_initial_q
from vservo.daemon.app.run import run_once
from vservo.daemon.config import load_config
from vservo.daemon.mount_config import desired_marker_in_camera, sim_fixed_poses
from vservo.servo.se3 import inv, pose_distance
from vservo.servo.ur5e import fk

REPO = Path(__file__).resolve().parents[1]
FIXED = REPO / "config" / "sim-fixed.yaml"
pytestmark = pytest.mark.sim

# the laws with an eye-to-hand form (planned has none: refused at load, tests/test_mount_config.py;
# disparity needs a stereo pair, not offered fixed); ibvs-mean reuses ibvs's address after it
LAWS = ["ibvs", "ibvs-desired", "partitioned", "depth2d", "points3d", "pose", "pbvs"]
CASES = [(law, f"127.0.0.{130 + k}") for k, law in enumerate(LAWS)] + [("ibvs-mean", "127.0.0.130")]


def marker_error(config, q) -> tuple[float, float]:
    """(m, rad) between the tool marker's true pose in the camera at q and the goal X_CM*."""
    X_BC, X_EM = sim_fixed_poses(config)
    return pose_distance(inv(X_BC) @ fk(q) @ X_EM, desired_marker_in_camera(config))


@pytest.mark.parametrize(("law", "host"), CASES)
def test_fixed_camera_cell_converges_with_each_law(law, host):
    _converges(law, [f"robot.host={host}"])


def test_a_board_on_the_tool():
    """config/board_2x2.yaml (four 45 mm markers) on the flange instead of the one tag."""
    _converges("ibvs", ["robot.host=127.0.0.131", f"target.board={REPO / 'config' / 'board_2x2.yaml'}"])


def _converges(law: str, overrides: list[str]) -> None:
    config = load_config(FIXED, [*overrides, f"law.name={law}", "loop.max_duration_s=40",
                                 "loop.converge_px=0.3"])
    summary = run_once(config)
    assert summary.law == law
    assert summary.converged, summary
    assert summary.initial_error_px > 20.0 and summary.final_error_px < 1.0
    dist_m, angle_rad = marker_error(config, np.asarray(summary.final_q))
    start_m, start_rad = marker_error(config, sim_initial_q(config, config.sim))
    print(f"{law}: marker {1e3 * dist_m:.2f} mm, {np.rad2deg(angle_rad):.3f}° from the goal")
    # 0.3 px RMS at 0.35 m with f = 416 px is ~0.25 mm; a tilt of the frontal 8 cm marker moves its corners
    # by only f (s/2)²/Z² = 3.3 px/rad, so the partitioned scheme, which leaves the tilt to its slow IBVS
    # part, may stop with a tilt of a degree or two under 0.3 px; the others reach 0.2° (measured)
    assert dist_m < 0.002 and np.rad2deg(angle_rad) < (3.0 if law == "partitioned" else 0.5)
    assert start_m > 0.05 and np.rad2deg(start_rad) > 20.0  # it started well away


def test_check_knows_the_fixed_cell():
    """`vservo check` on the shipped fixed-camera cell: the goal's flange pose reachable, the tool's tag
    seen by the fixed camera."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "vservo", "check", "--config", str(FIXED), "--set",
                           "robot.host=127.0.0.138"], capture_output=True, text=True, timeout=180, cwd=REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    assert any(line.startswith("ok   goal: reachable by ur5e") for line in lines), proc.stdout
    assert any(line.startswith("ok   tag: tag 0 seen") for line in lines), proc.stdout


def test_relative_task_cancels_the_camera_pose_error():
    """With the config's X_BC 5 mm and 2° off the rendered camera's, the relative task (goal.tool_in_part,
    the part's marker seen beside the tool's) puts the flange within 0.5 mm and 0.2° of its goal in the
    part's frame, judged from the joints; the same goal given in the base (goal.marker_in_base) goes
    through the wrong X_BC and misses by the calibration error: 2° of rotation, and 5 mm plus the 2° turn
    over the marker's 0.45 m from the camera (bench/bench_eye_to_hand.py prints both)."""
    from vservo.bench.bench_eye_to_hand import miss, task_config

    relative = miss(task_config("relative", "127.0.0.138", 5.0, 2.0), "relative")
    assert relative.converged, relative
    assert relative.error_mm < 0.5 and relative.error_deg < 0.2, relative
    absolute = miss(task_config("absolute", "127.0.0.138", 5.0, 2.0), "absolute")
    assert absolute.converged, absolute
    assert 1.8 < absolute.error_deg < 2.2, absolute  # the rotation error of X_BC, carried over whole
    # the marker 0.35 m from the camera: about 0.35 m · 2° ± 5 mm there, and the flange 16 cm from it
    assert absolute.error_mm > 7.0, absolute


def test_the_fault_suite_on_the_fixed_camera_cell():
    """The fault suite (sim_backends/harness/faults) on the fixed-camera cell: every fault hits a moving
    arm and ends in standstill, judged from the emulator's joint speeds, within the eye-in-hand cell's
    bound (two frame periods, the RTDE watchdog period and the braking from the speed at the fault). At
    640x480: the suite's 320x240 leaves the 8 cm marker at 0.5 m too few pixels to be decoded."""
    from vservo.sim_backends.harness.faults.suite import FAULT_NAMES, suite_on

    host = "127.0.0.138"  # after the relative task and the check: one emulator at a time on it
    with suite_on(host, FIXED, ["camera.width=640", "camera.height=480"]) as suite:
        results = suite.run()
    assert [r.fault for r in results] == list(FAULT_NAMES)
    for r in results:
        print(f"{r.fault}: {r.stop_latency_ms} ms (bound {r.bound_ms:.0f} ms) {r.final_state} {r.reason}")
        assert not r.ended_early, r  # the fault hit a servoing arm
        assert r.standstill and r.within_bound, r
        assert r.final_state in ("holding", "fault", "killed"), r

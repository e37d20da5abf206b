"""The closed loop in simulation, on the real code path: MuJoCo-rendered frames -> OpenCV AprilTag
detector -> classic IBVS -> safety filter -> the real ur-rtde client -> UR controller emulator.

Convergence is judged twice: by the loop's own pixel error and, independently, by the final camera pose
computed from the emulator's joint angles with our kinematics against the configured goal."""

import itertools
import threading
from pathlib import Path

import numpy as np
import pytest

from vservo.daemon.app.cell import X_EC_of
from vservo.daemon.app.run import run_once
from vservo.daemon.config import load_config
from vservo.servo.se3 import pose_distance
from vservo.servo.ur5e import fk

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.sim

START_OFFSETS = [  # (translation m, θu deg): each ≥ 20° rotation and ≥ 5 cm translation from the goal
    ([0.05, 0.00, 0.03], [0.0, 0.0, 25.0]),
    ([-0.04, 0.05, 0.02], [15.0, -10.0, 10.0]),
    ([0.03, -0.04, 0.04], [-10.0, 8.0, -20.0]),
]


def final_camera_error(config, q) -> tuple[float, float]:
    X_BC = fk(q) @ X_EC_of(config)
    X_BD = config.sim.target_in_base.matrix() @ config.goal.camera_in_target.matrix()
    return pose_distance(X_BC, X_BD)


def servo_from(host: str, translation, rotation, law: str = "ibvs"):
    config = load_config(REPO / "config" / "sim.yaml", [
        f"robot.host={host}",
        f"law.name={law}",
        f"sim.start_offset.translation_m={translation}",
        f"sim.start_offset.rotation_uthetadeg={rotation}",
        "loop.max_duration_s=40",
    ])
    return config, run_once(config)


def assert_converged_onto_goal(config, summary) -> None:
    assert summary.converged, summary
    assert summary.final_error_px < 1.0
    assert summary.initial_error_px > 20.0
    dist_m, angle_rad = final_camera_error(config, np.asarray(summary.final_q))
    assert dist_m < 0.005
    assert np.rad2deg(angle_rad) < 1.0


@pytest.mark.parametrize("index", range(len(START_OFFSETS)))
def test_ibvs_converges_from_offsets(index):
    translation, rotation = START_OFFSETS[index]
    assert np.linalg.norm(translation) >= 0.05 and np.linalg.norm(rotation) >= 20.0
    config, summary = servo_from(f"127.0.0.{41 + index}", translation, rotation)
    assert_converged_onto_goal(config, summary)


@pytest.mark.parametrize(("law", "host"), [("partitioned", "127.0.0.44"), ("pose", "127.0.0.45")])
def test_laws_from_the_papers_run_in_the_daemon_loop(law, host):
    """Issue 3: any law runs in the simulated closed loop, chosen by config (law.name)."""
    translation, rotation = START_OFFSETS[0]
    config, summary = servo_from(host, translation, rotation, law)
    assert summary.law == law
    assert_converged_onto_goal(config, summary)


def test_the_demo_converges_beside_a_cpu_burner():
    """Issue 9 item 1: beside one CPU-busy process, `vservo run` on the demo config used to end with a
    command timeout and the RTDE watchdog stopping the program (a full collection held the GIL for over
    100 ms). The CLI's robot link child feeds the watchdog, and no full collection runs in the loop."""
    import json
    import os
    import subprocess
    import sys

    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        command = [sys.executable, "-m", "vservo", "run", "--config", str(REPO / "config" / "sim.yaml"),
                   "--json", "--set", "robot.host=127.0.0.46"]
        proc = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=180,
                              env={**os.environ, "PYTHONPATH": str(REPO)})
    finally:
        burner.kill()
        burner.wait()
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["stop_reason"] == "converged" and proc.returncode == 0, summary
    assert summary["extra"]["final_state"] == "converged"


def test_roi_tracking_in_the_live_loop_searches_windows_moved_by_the_commanded_twist():
    """camera.roi_tracking in the simulated cell: the tracker is told every commanded camera twist by the
    pipeline, finds the tag in its window on nearly every frame, and the run converges onto the goal."""

    from vservo.daemon.app.cell import Cell
    from vservo.daemon.app.run import make_loop
    from vservo.daemon.state_machine import State, StateMachine

    config = load_config(REPO / "config" / "sim.yaml", [
        "robot.host=127.0.0.49", "camera.roi_tracking=true", "loop.max_duration_s=40"])
    with Cell(config) as cell:
        roi = cell.parts.roi
        assert roi is not None and cell.parts.pipeline.on_command == roi.note_twist
        sm = StateMachine()
        sm.transition(State.CONNECTING, "test")
        sm.transition(State.READY, "connected")
        summary = make_loop(cell.parts, config, sm, threading.Event()).run()
    assert_converged_onto_goal(config, summary)
    searches = roi.stats.window + roi.stats.full_no_track + roi.stats.full_too_large
    assert roi.stats.window >= 0.9 * (searches + roi.stats.full_window_failed), roi.stats


def test_a_120_hz_loop_on_a_free_running_camera_ticks_on_fresh_frames_counts_the_dropped_and_converges():
    """Issue 12 item 4: the camera renders on its own clock at 120 Hz in a process of its own (like the
    OAK's mono cameras); the loop runs the law, the filter and the command on each fresh frame, never on
    one it already used, and the frames it was too busy to take are counted in the summary, not hidden.
    Each tick's latency runs from the frame's capture, before the loop had it, to the command."""
    from vservo.daemon.app.cell import Cell, Wrappers
    from vservo.daemon.app.run import make_loop
    from vservo.daemon.state_machine import State, StateMachine
    from vservo.sim_backends.render_process import RenderProcessCamera

    seqs: list[int] = []
    cameras: list[object] = []

    def numbered(camera):
        cameras.append(camera)

        class Numbered:
            def __init__(self) -> None:
                self.camera = camera.camera

            def read(self, timeout: float):
                frame = camera.read(timeout)
                seqs.append(frame.seq)
                return frame

            def __getattr__(self, name: str):
                return getattr(camera, name)

        return Numbered()

    config = load_config(REPO / "config" / "sim.yaml", [
        "robot.host=127.0.0.91", "camera.rate_hz=120", "sim.camera_timing=free-running",
        "camera.roi_tracking=true", "loop.max_duration_s=40"])
    ticks = []
    with Cell(config, Wrappers(camera=numbered)) as cell:
        sm = StateMachine()
        sm.transition(State.CONNECTING, "test")
        sm.transition(State.READY, "connected")
        summary = make_loop(cell.parts, config, sm, threading.Event(), on_tick=ticks.append).run()
    assert isinstance(cameras[0], RenderProcessCamera)
    assert_converged_onto_goal(config, summary)
    assert summary.extra["frames_read"] == summary.iterations == len(ticks) + 1  # the last one converged
    run_seqs = seqs[-summary.iterations:]  # the cell read one frame before the run (its warm-up)
    assert all(b > a for a, b in itertools.pairwise(seqs)), "a frame was used twice"
    assert summary.extra["frames_dropped"] == sum(b - a - 1 for a, b in itertools.pairwise(run_seqs))
    gaps = [b - a - 1 for a, b in itertools.pairwise(run_seqs)]
    assert [t.frames_dropped for t in ticks[1:]] == gaps[:len(ticks) - 1]
    assert all(0 < t.processing_s < t.latency_s for t in ticks)

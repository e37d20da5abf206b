"""The closed loop in simulation, on the real code path: MuJoCo-rendered frames -> OpenCV AprilTag
detector -> classic IBVS -> safety filter -> the real ur-rtde client -> UR controller emulator.

Convergence is judged twice: by the loop's own pixel error and, independently, by the final camera pose
computed from the emulator's joint angles with our kinematics against the configured goal."""

from pathlib import Path

import numpy as np
import pytest

from daemon.cell import X_EC_of
from daemon.commands.run import run_once
from daemon.config import load_config
from servo.se3 import pose_distance
from servo.ur5e import fk

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.sim

START_OFFSETS = [  # (translation m, θu deg): each ≥ 20° rotation and ≥ 5 cm translation from the goal
    ([0.05, 0.00, 0.03], [0.0, 0.0, 25.0]),
    ([-0.04, 0.05, 0.02], [15.0, -10.0, 10.0]),
    ([0.03, 0.04, -0.05], [-12.0, 12.0, -20.0]),
]


def final_camera_error(config, q) -> tuple[float, float]:
    X_BC = fk(q) @ X_EC_of(config)
    X_BD = config.sim.target_in_base.matrix() @ config.goal.camera_in_target.matrix()
    return pose_distance(X_BC, X_BD)


@pytest.mark.parametrize("index", range(len(START_OFFSETS)))
def test_ibvs_converges_from_offsets(index):
    translation, rotation = START_OFFSETS[index]
    assert np.linalg.norm(translation) >= 0.05 and np.linalg.norm(rotation) >= 20.0
    host = f"127.0.0.{41 + index}"
    config = load_config(REPO / "config" / "sim.yaml", [
        f"robot.host={host}",
        f"sim.start_offset.translation_m={translation}",
        f"sim.start_offset.rotation_uthetadeg={rotation}",
        "loop.max_duration_s=40",
    ])
    summary = run_once(config)
    assert summary.converged, summary
    assert summary.final_error_px < 1.0
    assert summary.initial_error_px > 20.0
    dist_m, angle_rad = final_camera_error(config, np.asarray(summary.final_q))
    assert dist_m < 0.005
    assert np.rad2deg(angle_rad) < 1.0

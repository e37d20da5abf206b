"""The relative task against the absolute one with a wrong camera pose, in the fixed-camera cell
(config/sim-fixed.yaml): the config believes X_BC off the rendered camera's by `--error-mm` and
`--error-deg`. The absolute task (goal.marker_in_base: where the tool's marker should be in the base) turns
its goal into the camera frame through the wrong X_BC and misses by about that error; the relative task
(goal.tool_in_part: the flange relative to the part's marker, both seen by the camera) compares the two
markers in the same image, so the error of X_BC cancels. Both are judged from the emulator's joints:
the flange's true pose in the part's frame X_PE = X_BP⁻¹ · fk(q) against the goal X_PE*.

    .venv/bin/python bench/bench_eye_to_hand.py [--error-mm 5] [--error-deg 2] [--host 127.0.0.1]
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vservo.config import shipped
from vservo.daemon.app.run import run_once
from vservo.daemon.config import Config, load_config
from vservo.servo.se3 import inv, pose_distance, pose_from_rotvec, pose_to_rotvec

# the desired flange pose in the part marker's frame, X_PE*, that puts the tool's marker where the shipped
# cell's goal.marker_in_camera does: 13 cm beside the part's marker along its x, 5 cm above it
TOOL_IN_PART = {"translation_m": [0.13, 0.09, 0.15], "rotation_uthetadeg": [180.0, 0.0, 0.0]}
PART_TAG_ID = 1


@dataclass
class Miss:
    """How far a run ended from its goal, judged from the joints: flange in the part's frame."""

    task: str
    converged: bool
    stop_reason: str
    error_mm: float
    error_deg: float


def _pose(X: np.ndarray) -> str:
    t, r = pose_to_rotvec(X)
    return (f"{{translation_m: [{', '.join(repr(float(v)) for v in t)}], "
            f"rotation_uthetadeg: [{', '.join(repr(float(v)) for v in np.rad2deg(r))}]}}")


def perturbed(X_BC: np.ndarray, error_mm: float, error_deg: float) -> np.ndarray:
    """X_BC moved by error_mm along a fixed oblique direction and turned by error_deg about a fixed
    oblique axis, both in the camera frame (a calibration error of that size)."""
    direction, axis = np.array([0.6, -0.8, 0.0]), np.array([1.0, 1.0, 1.0]) / math.sqrt(3.0)
    return X_BC @ pose_from_rotvec(direction * error_mm * 1e-3, axis * math.radians(error_deg))


def task_config(task: str, host: str, error_mm: float, error_deg: float, extra: list[str] | None = None,
                base: Path | None = None) -> Config:
    """The fixed-camera cell believing X_BC off by the error, with the relative goal (task "relative") or
    the same goal in the base (task "absolute")."""
    path = base or shipped("sim-fixed.yaml")
    true = load_config(path)
    assert true.camera.camera_in_base is not None and true.sim is not None
    X_BC = true.camera.camera_in_base.matrix()
    X_BP = true.sim.target_in_base.matrix()
    X_PE = pose_from_rotvec(TOOL_IN_PART["translation_m"], np.deg2rad(TOOL_IN_PART["rotation_uthetadeg"]))
    assert true.target.marker_in_flange is not None
    X_BM = X_BP @ X_PE @ true.target.marker_in_flange.matrix()
    text = path.read_text().split("\ngoal:\n", 1)
    head, tail = text[0], text[1].split("\nlaw:", 1)[1]
    goal = (f"goal:\n  tool_in_part: {TOOL_IN_PART}\n" if task == "relative" else
            f"goal:\n  marker_in_base: {_pose(X_BM)}\n")
    tmp = Path(_tmp_dir()) / f"sim-fixed-{task}.yaml"
    tmp.write_text(f"{head}\n{goal}\nlaw:{tail}")
    overrides = [f"robot.host={host}", f"sim.camera_in_base={_pose(X_BC)}",
                 f"camera.camera_in_base={_pose(perturbed(X_BC, error_mm, error_deg))}",
                 "loop.converge_px=0.1", "loop.max_duration_s=40"]
    if task == "relative":
        overrides.append(f"target.part_tag_id={PART_TAG_ID}")
    return load_config(tmp, overrides + (extra or []))


def _tmp_dir() -> str:
    import tempfile

    return tempfile.mkdtemp(prefix="vservo-e2h-")


def miss(config: Config, task: str) -> Miss:
    """Runs the cell once (vservo run's path) and judges the final flange pose in the part's frame."""
    from vservo.servo.kinematics import get_model

    summary = run_once(config)
    assert config.sim is not None and summary.final_q is not None
    X_PE = inv(config.sim.target_in_base.matrix()) @ get_model(config.robot.model).fk(np.asarray(
        summary.final_q))
    goal = pose_from_rotvec(TOOL_IN_PART["translation_m"], np.deg2rad(TOOL_IN_PART["rotation_uthetadeg"]))
    d, a = pose_distance(X_PE, goal)
    return Miss(task, summary.converged, summary.stop_reason, 1e3 * d, math.degrees(a))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--error-mm", type=float, default=5.0)
    ap.add_argument("--error-deg", type=float, default=2.0)
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--law", default="ibvs")
    args = ap.parse_args()
    print(f"X_BC believed {args.error_mm:g} mm and {args.error_deg:g}° off the camera's real pose; law "
          f"{args.law}; the flange's pose in the part's frame against the goal, from the joints:")
    for task in ("relative", "absolute"):
        config = task_config(task, args.host, args.error_mm, args.error_deg, [f"law.name={args.law}"])
        m = miss(config, task)
        print(f"  {task:8s}  {m.error_mm:7.3f} mm  {m.error_deg:6.3f}°  ({m.stop_reason})")


if __name__ == "__main__":
    main()

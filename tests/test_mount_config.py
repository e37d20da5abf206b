"""camera.mount at load: the fixed camera's keys, the one goal it needs, the laws it refuses, each a line
naming the file and the key; and the pipeline settings a fixed camera makes (the goal X_CM*)."""

from pathlib import Path

import numpy as np
import pytest

from vservo.daemon.app.cell import pipeline_settings
from vservo.daemon.config import load_config
from vservo.servo.errors import ConfigError
from vservo.servo.se3 import inv

REPO = Path(__file__).resolve().parents[1]
FIXED = REPO / "config" / "sim-fixed.yaml"


def _error(path: Path, overrides: list[str]) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides)
    return info.value.message


def test_shipped_fixed_cell_loads_with_its_camera_and_marker():
    config = load_config(FIXED)
    assert config.camera.mount == "fixed"
    settings = pipeline_settings(config)
    np.testing.assert_allclose(settings.X_BC[:3, 3], [-0.385, -0.22, 0.70])
    # the target seen is the tool's marker, at the goal X_CM*: X_TD is the camera in the desired marker
    np.testing.assert_allclose(inv(settings.X_TD)[:3, 3], [0.065, -0.02, 0.35], atol=1e-12)
    assert settings.part_tag_id is None and settings.X_PM is None


def test_the_eye_in_hand_cell_is_unchanged():
    settings = pipeline_settings(load_config(REPO / "config" / "sim.yaml"))
    assert settings.X_BC is None and settings.X_PM is None


@pytest.mark.parametrize(("overrides", "expected"), [
    (["law.name=planned"], "law.name: 'planned' plans the joint path of a camera on the flange: it has no "
                           "eye-to-hand form"),
    (["goal.marker_in_base={translation_m: [-0.3, -0.2, 0.05], rotation_uthetadeg: [0, 0, 0]}"],
     "goal: camera.mount fixed needs exactly one of marker_in_camera, marker_in_base, tool_in_part: 2 given"),
    (["goal.marker_in_camera.translation_m=[0, 0, -0.2]"], "goal.marker_in_camera: puts the marker at z = "
                                                           "-0.2 m in the camera frame"),
    (["goal.marker_in_camera.rotation_uthetadeg=[0, 0, 0]"],
     "goal.marker_in_camera: turns the marker's back"),
    (["goal.camera_in_target={translation_m: [0, 0, 0.4], rotation_uthetadeg: [180, 0, 0]}"],
     "goal.camera_in_target: is the eye-in-hand goal"),
    (["target.part_tag_id=3"], "target.part_tag_id: is read only with goal.tool_in_part"),
    (["camera.stereo=true"], "camera.stereo: not with camera.mount: fixed"),
    (["cell.camera_body={capsule: {a_m: [-0.03, 0.05, 0.005], b_m: [0.03, 0.05, 0.005], radius_m: 0.018}}"],
     "cell.camera_body: is the camera's housing on the flange; a fixed camera is not there"),
    (["camera.mount=hand"], "camera.camera_in_base: is read only with camera.mount: fixed"),
])
def test_fixed_camera_mistakes_are_refused_at_load(overrides, expected):
    message = _error(FIXED, overrides)
    assert f"{FIXED}: {expected}" in message, message


def test_fixed_camera_needs_its_poses(tmp_path):
    text = FIXED.read_text()
    cut = text.replace("  camera_in_base:          # X_BC", "  not_camera_in_base:      # X_BC")
    path = tmp_path / "no-pose.yaml"
    path.write_text(cut.replace("not_camera_in_base", "camera_in_base_unused"))
    assert "camera.camera_in_base_unused: unknown key" in _error(path, [])
    lines = [line for line in text.splitlines(keepends=True)]
    start = next(i for i, line in enumerate(lines) if line.startswith("  camera_in_base:"))
    path.write_text("".join(lines[:start] + lines[start + 3:]))
    assert "camera.camera_in_base: required with camera.mount: fixed" in _error(path, [])


def test_relative_task_needs_the_part_marker():
    overrides = ["goal.tool_in_part={translation_m: [0.13, 0.09, 0.05], rotation_uthetadeg: [180, 0, 0]}"]
    message = _error(FIXED, overrides)
    assert "target.part_tag_id: required with goal.tool_in_part" in message
    assert "target.part_tag_id: 0 is also target.tag_id" in _error(FIXED, ["target.part_tag_id=0"])


@pytest.mark.parametrize(("goal", "law", "target_id", "expected"), [
    (True, None, 0, "start: a fixed camera's goal is the config's"),
    (False, "planned", 0, "start: law 'planned' plans the joint path of a camera on the flange"),
    (False, None, 1, "start: target_id 1 is the part's marker"),
])
def test_the_control_api_refuses_a_start_a_fixed_camera_cannot_run(goal, law, target_id, expected):
    """vservo serve on a fixed camera's cell: a start with a camera-pose goal, a law without an
    eye-to-hand form or the part's tag is a 422 (ConfigError) before anything is built."""
    from vservo.bench.bench_eye_to_hand import task_config
    from vservo.daemon.api.requests import GoalSpec, StartRequest
    from vservo.daemon.serve import ServoDaemon

    config = task_config("relative", "127.0.0.1", 0.0, 0.0) if target_id == 1 else load_config(FIXED)
    spec = GoalSpec((0.0, 0.0, 0.3), (180.0, 0.0, 0.0)) if goal else None
    with pytest.raises(ConfigError, match=expected.replace("(", r"\(")):
        ServoDaemon(config)._run_config(StartRequest(target_id, spec, law))

"""Config validation: every wrong key or value gives one line naming the file and the key."""

from pathlib import Path

import numpy as np
import pytest

from vservo.daemon.config import load_config
from vservo.servo.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]


def test_shipped_sim_config_loads_and_converts_units():
    config = load_config(REPO / "config" / "sim.yaml")
    assert config.robot.host == "127.0.0.1"
    assert config.limits.max_angular_rad_s == pytest.approx(np.deg2rad(45))
    X_TD = config.goal.camera_in_target.matrix()
    np.testing.assert_allclose(X_TD[:3, 3], [0, 0, 0.30])
    # 180° about x: the camera looks down the tag's -z, i.e. at the tag
    np.testing.assert_allclose(X_TD[:3, 2], [0, 0, -1], atol=1e-12)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("robot:\n  hots: 1.2.3.4\n", "robot.hots: unknown key"),
        ("camera:\n  width: wide\n", "camera.width: expected a number"),
        ("camera:\n  driver: webcam\n", "camera.driver: 'webcam' is not one of sim, uvc, oak"),
        ("law:\n  gain: -1\n", "law.gain: must be > 0.0"),
        ("sim:\n  home_q_deg: [1, 2]\n", "sim.home_q_deg: expected 6 values"),
        ("goal:\n  camera_in_target:\n    translation_m: [0, 0, .nan]\n", "must be finite"),
        ("robot: [1, 2]\n", "robot: expected a mapping"),
        ("robot:\n  host: [\n", "not valid YAML at line"),
        ("- a\n- b\n", "expected a mapping of sections"),
    ],
)
def test_bad_config_names_file_and_key(tmp_path, text, expected):
    path = tmp_path / "cell.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert message.startswith(str(path))
    assert expected in message
    assert "\n" not in message
    assert info.value.exit_code == 2


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "nope.yaml")


def test_overrides_are_validated_like_the_file(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text("law:\n  gain: 1.0\n")
    assert load_config(path, ["law.gain=0.5"]).law.gain == 0.5
    with pytest.raises(ConfigError, match=r"law\.gain: must be > 0\.0"):
        load_config(path, ["law.gain=0"])
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        load_config(path, ["law.gain"])


def test_hand_eye_comes_from_the_calibration_file_unless_the_config_sets_it(tmp_path):
    from vservo.calib.calibration_file import CalibrationFile
    from vservo.servo.se3 import pose_from_rotvec

    X_EC = pose_from_rotvec([0.01, 0.049, 0.021], np.deg2rad([0.5, -0.3, 89.0]))
    (tmp_path / "cam.yaml").write_text(
        __import__("yaml").safe_dump(CalibrationFile(X_EC=X_EC).to_dict()))
    path = tmp_path / "cell.yaml"
    path.write_text("camera:\n  calibration_file: cam.yaml\n")
    config = load_config(path)
    np.testing.assert_allclose(config.camera.camera_in_flange.matrix(), X_EC, atol=1e-12)
    assert config.camera.calibration_file == str(tmp_path / "cam.yaml")
    explicit = load_config(path, ["camera.camera_in_flange.translation_m=[0, 0, 0.1]"])
    np.testing.assert_allclose(explicit.camera.camera_in_flange.matrix()[:3, 3], [0, 0, 0.1])
    path.write_text("camera:\n  calibration_file: missing.yaml\n")
    with pytest.raises(ConfigError, match=r"camera\.calibration_file: .*missing\.yaml not found"):
        load_config(path)


def test_shipped_real_cell_example_is_valid(tmp_path):
    text = (REPO / "config" / "cell-example.yaml").read_text()
    (tmp_path / "camera.yaml").write_text("camera: {fx: 900, fy: 900, cx: 639.5, cy: 399.5, "
                                          "width: 1280, height: 800}\n")
    path = tmp_path / "cell.yaml"
    path.write_text(text.replace("/etc/vservo/camera.yaml", "camera.yaml"))
    config = load_config(path)
    assert config.camera.driver == "oak" and config.sim is None
    assert config.limits.max_linear_m_s == 0.10

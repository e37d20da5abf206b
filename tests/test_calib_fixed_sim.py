"""`vservo calib capture` and `vservo calib handeye --mount fixed` on the simulated fixed-camera cell: the
rendered camera and the tool's marker sit at poses hidden from the config (drawn here: the config only
knows the nominal ones the capture plans with); the arm carries the marker through the grid in front of
the camera (real ur-rtde client, emulator, rendered frames, OpenCV detector) and the calibration recovers
both hidden poses within its own covariance, writes them to the calibration file, and a config naming
that file uses them."""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from vservo.daemon.cli import main
from vservo.daemon.config import load_config
from vservo.servo.camera import PinholeCamera
from vservo.servo.se3 import pose_from_rotvec, pose_to_rotvec

REPO = Path(__file__).resolve().parents[1]
FIXED = REPO / "config" / "sim-fixed.yaml"
HOST = "127.0.0.137"
pytestmark = [pytest.mark.sim, pytest.mark.slow, pytest.mark.numerics]


def _setting(X: np.ndarray) -> str:
    t, r = pose_to_rotvec(X)
    return (f"{{translation_m: [{', '.join(map(repr, t.tolist()))}], "
            f"rotation_uthetadeg: [{', '.join(map(repr, np.rad2deg(r).tolist()))}]}}")


def _vec(X: np.ndarray) -> np.ndarray:
    t, r = pose_to_rotvec(X)
    return np.concatenate([r, t])


def _estimate(report: dict) -> tuple[np.ndarray, np.ndarray]:
    """(pose, covariance of (θu, t) from its standard deviations) of a `calib handeye --json` pose."""
    X = pose_from_rotvec(np.array(report["translation_mm"]) / 1e3, np.deg2rad(report["rotation_uthetadeg"]))
    sd = np.r_[np.deg2rad(report["std_deg"]), np.array(report["std_mm"]) / 1e3]
    return X, np.diag(sd ** 2)


def test_fixed_camera_calibration_recovers_the_hidden_poses(tmp_path, capsys):
    nominal = load_config(FIXED)
    rng = np.random.default_rng(27)  # the hidden cell: a few mm and about a degree off the nominal poses
    hidden = {name: X @ pose_from_rotvec(rng.uniform(-4e-3, 4e-3, 3), np.deg2rad(rng.uniform(-1.2, 1.2, 3)))
              for name, X in (("camera_in_base", nominal.camera.camera_in_base.matrix()),
                              ("marker_in_flange", nominal.target.marker_in_flange.matrix()))}
    cell = ["--set", f"robot.host={HOST}",
            "--set", f"sim.camera_in_base={_setting(hidden['camera_in_base'])}",
            "--set", f"sim.marker_in_flange={_setting(hidden['marker_in_flange'])}"]
    out = tmp_path / "session"
    assert main(["calib", "capture", "--config", str(FIXED), *cell, "--out", str(out), "--grid", "3x3x2",
                 "--frames", "2", "--settle-s", "0.05", "--json"]) == 0
    assert json_out(capsys)["captured"] == 18
    cal = tmp_path / "cal.yaml"
    camera = PinholeCamera.from_fovy(640, 480, np.deg2rad(60.0))  # the sim camera's (sim.fovy_deg)
    cal.write_text(yaml.safe_dump(json.loads(json.dumps({"camera": camera.to_dict()}, default=float))))
    handeye = ["calib", "handeye", "--dataset", str(out), "--calibration", str(cal), "--json",
               "--sigma-px", "0.05", "--tag-id", "0"]
    assert main(handeye) == 2  # captured with the fixed camera: refused without --mount fixed
    assert "give --mount fixed" in capsys.readouterr().err
    assert main([*handeye, "--mount", "fixed"]) == 0
    h = json_out(capsys)
    for name, report in (("camera_in_base", h), ("marker_in_flange", h["marker_in_flange"])):
        X, cov = _estimate(report)
        e = _vec(X) - _vec(hidden[name])
        d2 = float(e @ np.linalg.solve(cov, e))
        off = np.linalg.norm((X @ np.linalg.inv(hidden[name]))[:3, 3]) * 1e3
        print(f"{name}: {off:.3f} mm from the hidden pose (σ up to {max(report['std_mm']):.3f} mm, "
              f"{max(report['std_deg']):.4f}°), Mahalanobis² {d2:.2f} (6 axes, per-axis σ)")
        # each axis within 3σ of its own standard deviation (the correlations left aside: σ per axis)
        assert np.all(np.abs(e) < 3 * np.sqrt(np.diag(cov))), (name, e, np.sqrt(np.diag(cov)))
    written = yaml.safe_load(cal.read_text())
    assert set(written) >= {"camera_in_base", "marker_in_flange", "hand_eye_fixed"}
    # a config naming the file and setting neither pose takes both from it
    text = FIXED.read_text()
    lines = text.splitlines(keepends=True)
    for key in ("  camera_in_base:", "  marker_in_flange:"):
        start = next(i for i, line in enumerate(lines) if line.startswith(key))
        del lines[start:start + 3]
    config_path = tmp_path / "cell.yaml"
    with_file = "".join(lines).replace("  mount: fixed", f"  mount: fixed\n  calibration_file: {cal}")
    config_path.write_text(with_file)
    config = load_config(config_path)
    np.testing.assert_allclose(config.camera.camera_in_base.matrix(), _estimate(h)[0], atol=1e-9)
    np.testing.assert_allclose(config.target.marker_in_flange.matrix(), _estimate(h["marker_in_flange"])[0],
                               atol=1e-9)


def json_out(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])

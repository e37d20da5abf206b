"""Issue 15 item 4: `calib capture --board` on the simulated cell records every marker of the board in
each view, and `calib intrinsics --dataset` uses them all (16 points per view of a 2x2 board instead of
4), recovering the rendered camera's intrinsics and the configured hand-eye transform."""

import json
from pathlib import Path

import numpy as np
import pytest

from vservo.calib import dataset as ds
from vservo.daemon.cli import main
from vservo.servo.camera import PinholeCamera
from vservo.servo.se3 import inv, pose_distance, pose_from_rotvec, transform_points

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.64"
CAM = PinholeCamera.from_fovy(640, 480, np.deg2rad(60.0))
X_EC = pose_from_rotvec([0.0, 0.05, 0.02], [0.0, 0.0, 0.0])
pytestmark = pytest.mark.sim


@pytest.mark.numerics
def test_capture_with_a_board_then_calibrate_uses_every_marker(tmp_path, capsys, gate_margin):
    out = tmp_path / "session"
    assert main(["calib", "capture", "--config", str(REPO / "config" / "sim.yaml"), "--set",
                 f"robot.host={HOST}", "--board", str(REPO / "config" / "board_2x2.yaml"), "--out", str(out),
                 "--grid", "2x2x2", "--frames", "1", "--settle-s", "0.05", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["captured"] == 8
    data = ds.load(out)
    assert data.board is not None and data.board.ids == [0, 1, 2, 3]
    assert all(sorted(v.tags) == [0, 1, 2, 3] for v in data.views)
    lattice = data.to_lattice()
    assert lattice.X_W.shape == (8 * 16, 3)
    # each marker's lattice points are its board corners seen from the flange: they reproject onto
    # its detected corners with the true camera and hand-eye transform
    v = data.views[0]
    for tag_id, corners in v.tags.items():
        p_C = transform_points(inv(v.X_BE @ X_EC) @ data.X_BT, data.corners_T(tag_id))
        assert np.max(np.linalg.norm(CAM.project(p_C) - corners, axis=1)) < 0.5
    assert main(["calib", "intrinsics", "--dataset", str(out), "--method", "nonlinear", "--json",
                 "--sigma-px", "0.05"]) == 0
    s = json.loads(capsys.readouterr().out)
    for k, truth in (("fx", CAM.fx), ("fy", CAM.fy), ("cx", CAM.cx), ("cy", CAM.cy)):
        assert abs(s[k] - truth) < 2e-3 * CAM.fx, (k, s[k], truth)
    chi2 = s["quality"]["chi2"]
    gate_margin("chi2 pass, simulated board, nonlinear", chi2["interval_px"][1] / chi2["rms_px"], 1.02)
    dt, dr = pose_distance(pose_from_rotvec(s["X_EC_from_lattice"][:3], s["X_EC_from_lattice"][3:]), X_EC)
    assert dt < 2e-3 and dr < np.deg2rad(0.3)
    # hand-eye from every marker at once (one rigid target of 16 points), and from one marker alone
    from vservo.calib.handeye import NoiseModel, calibrate_handeye

    board_data, one = data.to_handeye(CAM), data.to_handeye(CAM, tag_id=2)
    assert board_data.board.shape == (16, 3) and board_data.uv.shape == (8, 16, 2)
    assert one.board.shape == (4, 3) and np.allclose(one.uv, board_data.uv[:, 8:12])
    noise = NoiseModel(sigma_px=0.05, sigma_t_m=1e-5, sigma_r_rad=1e-5)
    with_board, with_one = (calibrate_handeye(d, noise, min_diversity_deg=0.5) for d in (board_data, one))
    dt, dr = pose_distance(with_board.X_EC, X_EC)
    assert dt < 2e-3 and dr < np.deg2rad(0.3)
    assert np.trace(with_board.cov) < 0.5 * np.trace(with_one.cov)  # 4x the points: a tighter estimate

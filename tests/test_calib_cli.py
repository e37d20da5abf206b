"""`vservo calib intrinsics` and `vservo calib handeye` on files: results against the synthetic truth,
one-line errors with exit code 2, the no-silent-overwrite rule, the report files."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from vservo.calib import dataset as ds
from vservo.calib.handeye import NoiseModel
from vservo.calib.handeye_sim import X_EC_TRUE, synthetic
from vservo.calib.lattice import (
    default_view,
    grid_points,
    observe,
    smooth_error_field,
    table3_camera,
    write_csv,
)
from vservo.calib.quality import CV_RATIO_MAX
from vservo.daemon.cli import main
from vservo.servo.se3 import exp_so3, make_pose, pose_distance, pose_from_rotvec

REPO = Path(__file__).resolve().parents[1]
CAM = table3_camera()


@pytest.fixture(scope="module")
def lattice_csv(tmp_path_factory):
    X = grid_points((7, 7, 4))
    uv, _ = observe(CAM, default_view(), X, 0.2, np.random.default_rng(4))
    path = tmp_path_factory.mktemp("lat") / "lattice.csv"
    write_csv(path, X, uv)
    return path


@pytest.mark.numerics
@pytest.mark.parametrize("method", ["linear", "eigen", "nonlinear"])
def test_json_result_per_method(lattice_csv, method, capsys, gate_margin):
    # the linear method ignores distortion: its χ² gate fails, it still prints its figures, exits 2
    assert main(["calib", "intrinsics", "--lattice", str(lattice_csv), "--image-size", "1280x1024",
                 "--method", method, "--json"]) == (2 if method == "linear" else 0)
    s = json.loads(capsys.readouterr().out)
    assert s["method"] == method and len(s["dist"]) == 5 and len(s["std"]["dist"]) == 5
    for k in ("fx", "fy", "cx", "cy"):
        assert s["std"][k] > 0
        if method != "linear":  # the linear method ignores distortion and is biased (Table III)
            assert abs(s[k] - getattr(CAM, k)) < 5 * s["std"][k], (k, s[k], s["std"][k])
    if method != "linear":
        assert abs(s["dist"][0] - CAM.dist[0]) < 0.01
        assert s["quality"]["chi2"]["passed"]
        _accepted_by_far(s, gate_margin, method)
    else:
        assert not s["quality"]["chi2"]["passed"]  # distortion left in the residuals
        gate_margin("chi2 fail, linear (no distortion), --json only", _chi2_over(s), 1.5)


def test_compare_prints_the_three_methods(lattice_csv, capsys):
    assert main(["calib", "intrinsics", "--lattice", str(lattice_csv), "--image-size", "1280x1024",
                 "--compare"]) == 0  # the chosen method's gates: as test_json_result_per_method[nonlinear]
    out = capsys.readouterr().out
    header = out.splitlines()[0].split()
    assert header == ["Linear", "Eigen", "Nonlinear"]
    assert "χ² test" in out and "object-space error" in out


@pytest.mark.numerics
def test_calibration_file_is_never_silently_replaced_by_a_worse_one(lattice_csv, tmp_path, capsys,
                                                                    gate_margin):
    cal = tmp_path / "camera.yaml"
    base = ["calib", "intrinsics", "--image-size", "1280x1024", "--out", str(cal)]
    assert main([*base, "--lattice", str(lattice_csv), "--method", "nonlinear"]) == 0
    written = yaml.safe_load(cal.read_text())
    capsys.readouterr()
    assert written["camera"]["fx"] == pytest.approx(CAM.fx, rel=2e-3)
    # a noisier lattice: passes its gates at its σ, but projects with a larger uncertainty
    X = grid_points((7, 7, 4))
    uv, _ = observe(CAM, default_view(), X, 1.0, np.random.default_rng(5))
    write_csv(tmp_path / "noisy.csv", X, uv)
    worse = [*base, "--lattice", str(tmp_path / "noisy.csv"), "--sigma-px", "1.0", "--method", "eigen"]
    assert main(worse) == 2
    assert "holds a better calibration" in capsys.readouterr().err
    assert yaml.safe_load(cal.read_text()) == written
    assert main([*worse, "--force", "--json"]) == 0
    _accepted_by_far(json.loads(capsys.readouterr().out), gate_margin, "eigen, 1 px noise at sigma 1 px")
    assert (tmp_path / "camera.yaml.prev").exists()
    assert yaml.safe_load(cal.read_text())["intrinsics"]["method"] == "eigen"
    # the daemon's UVC driver reads the same file
    from vservo.calib.calibration_file import camera_of

    fx = yaml.safe_load(cal.read_text())["camera"]["fx"]
    assert camera_of(cal).fx == pytest.approx(fx)


def test_report_files(lattice_csv, tmp_path, capsys):  # gates: as test_json_result_per_method[nonlinear]
    rep = tmp_path / "report"
    assert main(["calib", "intrinsics", "--lattice", str(lattice_csv), "--image-size", "1280x1024",
                 "--report", str(rep)]) == 0
    for name in ("residuals.png", "uncertainty.png", "cross_validation.png"):
        assert (rep / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((rep / "summary.json").read_text())
    assert summary["quality"]["uncertainty"]["median_px"] > 0


@pytest.mark.parametrize("argv, message", [
    (["--lattice", "missing.csv", "--image-size", "640x480"], "lattice file not found"),
    (["--lattice", "LAT"], "--lattice needs --image-size"),
    (["--lattice", "LAT", "--image-size", "640by480"], "is not WxH"),
    (["--lattice", "BAD", "--image-size", "640x480"], "needs a header with columns X,Y,Z,u,v"),
    (["--lattice", "FLAT", "--image-size", "640x480"], "coplanar"),
])
def test_bad_input_is_one_line_and_exit_2(lattice_csv, tmp_path, argv, message):
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    flat = tmp_path / "flat.csv"
    flat.write_text("X,Y,Z,u,v\n" + "".join(f"{i % 4},{i // 4},0,{10 * i},{5 * i}\n" for i in range(16)))
    argv = [{"LAT": str(lattice_csv), "BAD": str(bad), "FLAT": str(flat)}.get(a, a) for a in argv]
    proc = subprocess.run([sys.executable, "-m", "vservo", "calib", "intrinsics", *argv],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in proc.stderr


def _handeye_dataset(root: Path, X_BE, uv, board_size_m, camera) -> None:
    d = ds.create(root, camera, board_size_m, list(X_BE), None)
    for i, (X, corners) in enumerate(zip(X_BE, uv, strict=True)):
        d.append(ds.View(i, X, np.zeros(6), {0: corners}))


HANDEYE_NOISE = NoiseModel(0.1, 1e-4, 1e-4)  # 0.1 px; 0.1 mm and 0.1 mrad (0.0057°) per axis
HANDEYE_FLAGS = ["--sigma-px", "0.1", "--robot-sigma-mm", "0.1", "--robot-sigma-deg", "0.0057"]


@pytest.fixture(scope="module")
def handeye_views():
    """12 views of a 0.1 m tag (its 4 corners, 0.1 px noise) from 0.25–0.45 m, as a capture grid's
    layers, from robot poses with 0.1 mm / 0.1 mrad errors: (measured X_BE, exact X_BE, corners, camera).
    (From one distance alone a tag of the wrong size fits as well as the right one: the scale moves
    X_EC along the optical axis and nothing else.)"""
    from vservo.calib.handeye_sim import X_BT_TRUE
    from vservo.servo.se3 import inv, transform_points
    from vservo.servo.target import tag_corners_T

    meas, exact = synthetic(12, np.random.default_rng(8), HANDEYE_NOISE, distance_m=(0.25, 0.45))
    uv = np.array([meas.camera.project(transform_points(inv(Xb @ X_EC_TRUE) @ X_BT_TRUE, tag_corners_T(0.1)))
                   for Xb in exact.X_BE]) + 0.1 * np.random.default_rng(9).standard_normal((12, 4, 2))
    return meas.X_BE, exact.X_BE, uv, meas.camera


def _handeye_files(tmp_path, handeye_views, tag_size_m=0.1, X_BE=None):
    X_meas, _, uv, camera = handeye_views
    _handeye_dataset(tmp_path / "he", X_meas if X_BE is None else X_BE, uv, tag_size_m, camera)
    cal = tmp_path / "cal.yaml"
    cal.write_text(yaml.safe_dump({"camera": camera.to_dict()}))
    return tmp_path / "he", cal


def _handeye(dataset, cal, *extra):
    return main(["calib", "handeye", "--dataset", str(dataset), "--calibration", str(cal), "--json", *extra])


@pytest.mark.numerics
def test_handeye_cli_recovers_x_ec_and_passes_its_gate(tmp_path, capsys, handeye_views, gate_margin):
    dataset, cal = _handeye_files(tmp_path, handeye_views)
    assert _handeye(dataset, cal, *HANDEYE_FLAGS) == 0
    captured = capsys.readouterr()
    assert "warning" not in captured.err
    h = json.loads(captured.out)
    X = pose_from_rotvec(np.array(h["translation_mm"]) / 1000, np.deg2rad(h["rotation_uthetadeg"]))
    dt, dr = pose_distance(X, X_EC_TRUE)
    assert dt < 5 * max(h["std_mm"]) / 1000 and dr < 5 * np.deg2rad(max(h["std_deg"]))
    written = yaml.safe_load(cal.read_text())
    assert written["camera_in_flange"]["translation_m"] == pytest.approx(list(X[:3, 3]), abs=1e-9)
    assert set(h["seeds"]) >= {"tsai", "park"}
    assert h["quality"]["chi2"]["outcome"] == "inside"
    gate_margin("chi2 pass, hand-eye", _chi2_under(h), 1.02)


@pytest.mark.numerics
def test_handeye_refuses_motions_about_one_axis(tmp_path, handeye_views, gate_margin):
    from vservo.calib.handeye import rotation_diversity_deg

    # the same views with every rotation replaced by one about the base z axis only
    X_meas = handeye_views[0]
    X_BE = np.array([make_pose(exp_so3([0, 0, a]) @ X_meas[0][:3, :3], X[:3, 3])
                     for a, X in zip(np.linspace(-0.6, 0.6, 12), X_meas, strict=True)])
    dataset, cal = _handeye_files(tmp_path, handeye_views, X_BE=X_BE)
    proc = subprocess.run([sys.executable, "-m", "vservo", "calib", "handeye", "--dataset", str(dataset),
                           "--calibration", str(cal)], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 2
    assert "lack rotation diversity" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "camera_in_flange" not in yaml.safe_load(cal.read_text())
    gate_margin("rotation diversity fail, hand-eye", 3.0 / max(rotation_diversity_deg(X_BE), 1e-300), 1.5)


@pytest.mark.numerics
def test_handeye_with_a_wrong_tag_size_fails_the_chi2_gate_and_writes_nothing(tmp_path, capsys,
                                                                             handeye_views, gate_margin):
    # the dataset says 0.05 m, the printed tag is 0.10 m: X_EC comes out 167 mm off along z
    dataset, cal = _handeye_files(tmp_path, handeye_views, tag_size_m=0.05)
    before = cal.read_text()
    code = _handeye(dataset, cal, *HANDEYE_FLAGS)
    captured = capsys.readouterr()
    assert code == 2, captured.err
    lines = [line for line in captured.err.splitlines() if line.startswith("vservo: ")]
    assert len(lines) == 1 and lines[0].startswith("vservo: error: hand-eye calibration rejected: χ² test "
                                                   "failed: residual RMS ")
    assert "image RMS" in lines[0] and "tag_size_m" in lines[0] and lines[0].endswith("; nothing written")
    assert cal.read_text() == before and not list(tmp_path.glob("cal.yaml.*"))
    h = json.loads(captured.out)  # the figures are still printed
    assert h["quality"]["chi2"]["outcome"] == "above"
    gate_margin("chi2 fail, hand-eye, tag 0.05 m for 0.10 m", _chi2_over(h), 1.5)


@pytest.mark.numerics
def test_handeye_residuals_below_the_interval_write_with_a_warning(tmp_path, capsys, handeye_views,
                                                                   gate_margin):
    # every σ 10x pessimistic: the whitened residuals are a tenth of what the test expects
    dataset, cal = _handeye_files(tmp_path, handeye_views)
    assert _handeye(dataset, cal, "--sigma-px", "1", "--robot-sigma-mm", "1", "--robot-sigma-deg",
                    "0.057") == 0
    captured = capsys.readouterr()
    h = json.loads(captured.out)
    warning = [line for line in captured.err.splitlines() if line.startswith("vservo: ")]
    assert len(warning) == 1 and warning[0].startswith("vservo: warning: hand-eye calibration accepted: χ² "
                                                       "below the interval (σ pessimistic): residual RMS ")
    assert "camera_in_flange" in yaml.safe_load(cal.read_text())
    flags = warning[0].split(" pass ")[1].removesuffix(" next time").split()
    assert flags[0::2] == ["--sigma-px", "--robot-sigma-mm", "--robot-sigma-deg"]
    assert float(flags[1]) == pytest.approx(0.1, rel=0.3)  # the noise the views were made with
    margin = h["quality"]["chi2"]["interval_px"][0] / h["quality"]["chi2"]["rms_px"]
    # the flags it names pass the test
    assert _handeye(dataset, cal, *flags, "--force") == 0
    captured = capsys.readouterr()
    assert "warning" not in captured.err
    assert json.loads(captured.out)["quality"]["chi2"]["outcome"] == "inside"
    gate_margin("chi2 lower tail, hand-eye, sigmas 10x", margin, 1.5)


# --- issue 9 item 5: a calibration its own gates reject is never written -------------------------------


def _intrinsics(tmp_path, X, uv, *extra):
    path = tmp_path / "lattice.csv"
    write_csv(path, X, uv)
    out = tmp_path / "cam.yaml"
    code = main(["calib", "intrinsics", "--lattice", str(path), "--image-size", "1280x1024",
                 "--out", str(out), "--report", str(tmp_path / "report"), *extra])
    return code, out


def _refused(capsys, code, out, *needles):
    """The one-line refusal of a gate, nothing written; returns the figures printed (--json) or None."""
    captured = capsys.readouterr()
    err = captured.err
    assert code == 2, err
    lines = [line for line in err.splitlines() if line.startswith("vservo: ")]
    assert len(lines) == 1 and "nothing written" in lines[0], err
    for needle in needles:
        assert needle in lines[0], lines[0]
    assert not out.exists() and not (out.parent / "report").exists()
    return json.loads(captured.out) if captured.out.startswith("{") else None


def _chi2_over(s):
    """A failing case's margin: the residual RMS over the upper end of the χ² interval."""
    c = s["quality"]["chi2"]
    return c["rms_px"] / c["interval_px"][1]


def _chi2_under(s):
    """A passing case's margin: the upper end of the χ² interval over the residual RMS."""
    c = s["quality"]["chi2"]
    return c["interval_px"][1] / c["rms_px"]


def _accepted_by_far(s, gate_margin, name):
    """A case every gate must accept: by how much it clears the χ² upper end and cross-validation."""
    gate_margin(f"chi2 pass, {name}", _chi2_under(s), 1.02)
    cv = s["quality"].get("cross_validation")
    if cv is not None:
        gate_margin(f"cross-validation pass, {name}", CV_RATIO_MAX / cv["ratio"], 1.5)


def _outlier_lattice(seed=5):
    X = grid_points((7, 7, 4))
    uv, inliers = observe(CAM, default_view(), X, 0.2, np.random.default_rng(seed), outlier_fraction=0.4,
                          outlier_px=(5.0, 100.0))
    return X, uv, inliers


@pytest.mark.numerics
def test_robust_fit_passes_its_gate_with_40_percent_outliers(tmp_path, capsys, gate_margin):
    X, uv, inliers = _outlier_lattice()
    code, out = _intrinsics(tmp_path, X, uv, "--method", "nonlinear", "--json")
    captured = capsys.readouterr()
    assert code == 0, captured.err
    s = json.loads(captured.out)
    assert s["n_inliers"] == inliers.sum() == 118 and s["quality"]["chi2"]["passed"]
    assert out.exists()
    _accepted_by_far(s, gate_margin, "40 % outliers, nonlinear")


@pytest.mark.numerics
@pytest.mark.parametrize("case", ["noise 5x the assumed sigma", "a 1 mm robot error field"])
def test_residuals_the_noise_cannot_explain_fail_the_chi2_gate_and_write_nothing(tmp_path, capsys, case,
                                                                                 gate_margin):
    X = grid_points((7, 7, 4))
    rng = np.random.default_rng(5)
    if case == "noise 5x the assumed sigma":  # the detector's noise is 1 px, the user says 0.2 px
        uv, _ = observe(CAM, default_view(), X, 1.0, rng)
    else:  # the arm reports X, the tag is at X + e(X): an uncalibrated arm's smooth geometry error
        uv, _ = observe(CAM, default_view(), X + smooth_error_field(X, 1e-3, rng), 0.2, rng)
    code, out = _intrinsics(tmp_path, X, uv, "--method", "nonlinear", "--json")
    s = _refused(capsys, code, out, "nonlinear calibration rejected: χ² test failed")
    gate_margin(f"chi2 fail, {case}", _chi2_over(s), 1.5)


@pytest.mark.numerics
def test_model_without_distortion_fails_its_gate_even_with_force(lattice_csv, tmp_path, capsys, gate_margin):
    out = tmp_path / "cam.yaml"
    code = main(["calib", "intrinsics", "--lattice", str(lattice_csv), "--image-size", "1280x1024",
                 "--method", "linear", "--out", str(out), "--force", "--json"])
    s = _refused(capsys, code, out, "linear calibration rejected: χ² test failed")
    gate_margin("chi2 fail, linear (no distortion)", _chi2_over(s), 1.5)


@pytest.mark.numerics
@pytest.mark.parametrize("method", ["linear", "eigen", "nonlinear"])
def test_pixels_in_the_wrong_unit_give_no_focal_length_and_write_nothing(tmp_path, capsys, method,
                                                                         gate_margin):
    # u,v in millimetres on a sensor of 4.8 µm pixels: every method fits a camera with fx ≈ 6.7 "px",
    # well determined (the data fit it to their noise), and the gate knows no 1280x1024 camera has it
    X = grid_points((3, 3, 2))
    uv, _ = observe(CAM, default_view(), X, 0.2, np.random.default_rng(0))
    code, out = _intrinsics(tmp_path, X, 0.0048 * uv, "--method", method, "--json")
    s = _refused(capsys, code, out, "is not the focal length of a 1280x1024 camera")
    gate_margin(f"focal length fail, pixels in mm, {method}", 0.05 * 1280 / max(s["fx"], s["fy"]), 1.5)


def test_too_few_points_write_nothing(tmp_path, capsys):
    X = np.random.default_rng(1).uniform(-0.2, 0.2, (6, 3))
    uv, _ = observe(CAM, default_view(), X)
    code, out = _intrinsics(tmp_path, X, uv, "--method", "linear")
    err = capsys.readouterr().err
    assert code == 2 and "6 lattice points; a calibration needs at least 12" in err
    assert not out.exists()


def test_few_points_leave_too_few_residuals_for_the_model():
    from vservo.calib.lattice import Lattice
    from vservo.calib.pipeline import METHODS, assess
    from vservo.calib.quality import gate_failures

    X = np.random.default_rng(1).uniform(-0.2, 0.2, (6, 3))
    lattice = Lattice(X, observe(CAM, default_view(), X)[0], 1280, 1024)
    result = METHODS["linear"](lattice)
    assert any("too few points: 12 residuals for 10 parameters" in f
               for f in gate_failures(result, assess(result, lattice, 0.2)[0]))


def _grid_rows(scale=1.0):
    X = grid_points((3, 3, 2))
    uv, _ = observe(CAM, default_view(), X)
    return X * scale, uv


def _csv(X, uv, u_scale=1.0):
    return "X,Y,Z,u,v\n" + "".join(f"{x!r},{y!r},{z!r},{u * u_scale!r},{v!r}\n"
                                    for (x, y, z), (u, v) in zip(X.tolist(), uv.tolist(), strict=True))


@pytest.mark.parametrize(("content", "message"), [
    (b"X,Y,Z,u,v\n1,2,3,\xff\xfe,5\n", "not UTF-8 text"),
    (_csv(*_grid_rows(1e200)), "positions are metres"),
    (_csv(*_grid_rows(1e-200)), "all points at one place?"),
    (_csv(*_grid_rows(0.0)), "all points at one place?"),
    (_csv(_grid_rows()[0], np.full((18, 2), 512.0) + np.linspace(0, 1e-3, 18)[:, None]),
     "pixels span 0.001 px (all points imaged at one place?)"),
    (_csv(*_grid_rows(), u_scale=1e9), "far outside the 1280x1024 image"),
    ("X,Y,Z,u,v\n1,2,3,4,5,6,7,8\n", "line 2: 8 values, the header names 5"),
    ("X,Y,Z,u,v\n1,2,3\n", "line 2: 3 values, the header names 5"),
    ("X,Y,Z,u,v\n1,2,3,4,1e999\n", "line 2: a value is not finite"),
    ("X,Y,Z,u,v\n" + "1,2,3,4,5\n" * 100_001, "at most 100000 are read"),
])
def test_bad_lattice_files_are_one_line_and_exit_2(tmp_path, content, message):
    path = tmp_path / "bad.csv"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    proc = subprocess.run([sys.executable, "-m", "vservo", "calib", "intrinsics", "--lattice", str(path),
                           "--image-size", "1280x1024", "--out", str(tmp_path / "cam.yaml")],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "cam.yaml").exists()


def test_lattice_file_with_a_bom_header_is_read(tmp_path):
    from vservo.calib.lattice import read_csv

    X, uv = _grid_rows()
    path = tmp_path / "bom.csv"
    write_csv(path, X, uv)
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    np.testing.assert_array_equal(read_csv(path, 1280, 1024).X_W, X)


# --- issue 24 item 4: the χ² lower tail means the assumed σ is pessimistic: written, with a warning ----


@pytest.mark.numerics
def test_residuals_below_the_interval_write_with_a_warning_naming_the_sigma_that_passes(tmp_path, capsys,
                                                                                       gate_margin):
    # corners good to 0.0005 px, the user assumes 0.2 px: the χ² statistic is 1.6e5 times too small
    X = grid_points((7, 7, 4))
    uv, _ = observe(CAM, default_view(), X, 0.0005, np.random.default_rng(3))
    code, out = _intrinsics(tmp_path, X, uv, "--method", "nonlinear")
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert out.exists() and (tmp_path / "report" / "summary.json").exists()
    assert "χ² below the interval (σ pessimistic)" in captured.out.splitlines()[0]
    warning = [line for line in captured.err.splitlines() if line.startswith("vservo: ")]
    assert len(warning) == 1 and warning[0].startswith("vservo: warning: nonlinear calibration accepted: "
                                                       "χ² below the interval (σ pessimistic): residual RMS ")
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    c = summary["quality"]["chi2"]
    assert c["outcome"] == "below" and not c["passed"]
    assert f"residual RMS {c['rms_px']:.3g} px" in warning[0] and f"{c['interval_px'][0]:.3g}–" in warning[0]
    # the σ it names passes the test: inside the interval, no warning
    sigma = warning[0].split("pass --sigma-px ")[1].split()[0]
    assert float(sigma) == pytest.approx(0.0005, rel=0.1)
    again = tmp_path / "again"
    again.mkdir()
    code, out = _intrinsics(again, X, uv, "--method", "nonlinear", "--sigma-px", sigma, "--json")
    captured = capsys.readouterr()
    assert code == 0 and "warning" not in captured.err
    assert json.loads(captured.out)["quality"]["chi2"]["outcome"] == "inside"
    gate_margin("chi2 lower tail, 0.0005 px at sigma 0.2 px", c["interval_px"][0] / c["rms_px"], 1.5)


# --- issue 22 items 2 and 4: odd input is one line, exit 2, no traceback, nothing written ---------------


def _one_line(proc, message):
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vservo: error: ") and "Traceback" not in proc.stderr, \
        proc.stderr
    assert "internal error" not in lines[0] and message in lines[0], lines[0]


def _vservo(*argv, cwd=REPO):
    return subprocess.run([sys.executable, "-m", "vservo", *argv], capture_output=True, text=True, cwd=cwd,
                          timeout=120)


@pytest.mark.parametrize(("step", "flag", "value", "message"), [
    ("intrinsics", "--sigma-px", "nan", "argument --sigma-px: must be a number > 0 and ≤ 100 px, got 'nan'"),
    ("intrinsics", "--sigma-px", "inf", "got 'inf'"),
    ("intrinsics", "--sigma-px", "0", "got '0'"),
    ("intrinsics", "--sigma-px", "-0.2", "got '-0.2'"),
    ("handeye", "--sigma-px", "nan", "argument --sigma-px: must be a number > 0"),
    ("handeye", "--sigma-px", "-1", "got '-1'"),
    ("handeye", "--robot-sigma-mm", "nan", "argument --robot-sigma-mm: must be a number > 0"),
    ("handeye", "--robot-sigma-mm", "0", "got '0'"),
    ("handeye", "--robot-sigma-deg", "inf", "argument --robot-sigma-deg: must be a number > 0"),
    ("handeye", "--min-diversity-deg", "nan", "argument --min-diversity-deg: must be a number ≥ 0"),
    ("capture", "--standoff-mm", "nan", "argument --standoff-mm: must be a number > 0"),
    ("capture", "--settle-s", "-1", "argument --settle-s: must be a number ≥ 0"),
    ("capture", "--roll-deg", "inf", "argument --roll-deg"),
    ("capture", "--extent-mm", "nanx1x1", "argument --extent-mm: 'nanx1x1': each value must be in 0..10000"),
    ("capture", "--grid", "0x3x3", "argument --grid: '0x3x3': each value must be in 1..100"),
    ("capture", "--target-in-base", "0,0,nan,0,0,0", "argument --target-in-base"),
])
def test_bad_numbers_are_refused_at_parse_time_in_one_line(tmp_path, step, flag, value, message):
    required = {"intrinsics": ["--lattice", "LAT", "--image-size", "640x480"],
                "handeye": ["--dataset", "D", "--calibration", "C"],
                "capture": ["--config", "CFG", "--out", str(tmp_path / "o")]}[step]
    proc = _vservo("calib", step, *required, f"{flag}={value}")
    _one_line(proc, message)
    assert f"(see `vservo calib {step} --help`)" in proc.stderr


def _rewrite_view(dataset: Path, line: int, **changes):
    path = dataset / "views.jsonl"
    lines = path.read_text().splitlines()
    view = json.loads(lines[line])
    view.update(changes)
    lines[line] = json.dumps(view)
    path.write_text("\n".join(lines) + "\n")


def _rewrite_header(dataset: Path, **changes):
    path = dataset / "dataset.json"
    h = json.loads(path.read_text())
    h.update(changes)
    path.write_text(json.dumps(h))


NAN_POSE = [float("nan"), 0.0, 0.3, 0.0, 3.1, 0.0]


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: _rewrite_header(d, tag_size_m=-1), "dataset.json: tag_size_m: must be > 0 and ≤ 10, got -1.0"),
    (lambda d: _rewrite_header(d, tag_size_m=0), "dataset.json: tag_size_m: must be > 0"),
    (lambda d: _rewrite_header(d, tag_size_m=float("nan")), "dataset.json: tag_size_m: must be > 0"),
    (lambda d: _rewrite_header(d, tag_size_m=1e300), "dataset.json: tag_size_m: must be > 0"),
    (lambda d: _rewrite_header(d, tag_size_m="0.1"), "dataset.json: tag_size_m: expected a number, got str"),
    (lambda d: _rewrite_header(d, camera={"fx": 900, "fy": 900, "cx": 640, "cy": 400, "width": 100_000_000,
                                          "height": 800}),
     "dataset.json: camera: width: expected an integer in 1..20000, got 100000000"),
    (lambda d: _rewrite_view(d, 3, X_BE=NAN_POSE), "views.jsonl: line 4: X_BE: not finite"),
    (lambda d: _rewrite_view(d, 3, X_BE=[1e300, 0, 0.3, 0, 3.1, 0]),
     "views.jsonl: line 4: X_BE: not a rigid transform of a robot cell"),
    (lambda d: _rewrite_view(d, 3, X_BE=[0.4, 0, 0.3, 1e300, 0, 0]),
     "views.jsonl: line 4: X_BE: not a rigid transform of a robot cell"),
    (lambda d: _rewrite_view(d, 5, tags={"0": [[float("nan"), 1]] * 4}),
     "views.jsonl: line 6: tags.0: not finite"),
    (lambda d: _rewrite_view(d, 2, q=[0, 0, 0]),
     "views.jsonl: line 3: q: expected 6 numbers, got shape (3,)"),
    (lambda d: _rewrite_view(d, 2, index=float("inf")), "views.jsonl: line 3: index: expected an integer"),
    (lambda d: _rewrite_view(d, 2, frames=1e400), "views.jsonl: line 3: frames: expected an integer"),
    (lambda d: _rewrite_view(d, 2, index=1), "views.jsonl: line 3: view 1 appears twice"),
    (lambda d: _rewrite_view(d, 2, tags=[]), "views.jsonl: line 3: tags: expected a mapping"),
    (lambda d: (d / "views.jsonl").write_text("{\n" + (d / "views.jsonl").read_text()),
     "views.jsonl: line 1: not JSON"),
])
@pytest.mark.parametrize("step", ["handeye", "intrinsics"])
def test_bad_dataset_values_are_one_line_naming_file_line_and_key(tmp_path, handeye_views, edit, message,
                                                                   step):
    dataset, cal = _handeye_files(tmp_path, handeye_views)
    edit(dataset)
    if step == "handeye":
        proc = _vservo("calib", "handeye", "--dataset", str(dataset), "--calibration", str(cal))
    else:
        proc = _vservo("calib", "intrinsics", "--dataset", str(dataset), "--target-in-base",
                       "450,50,20,180,0,0", "--out", str(tmp_path / "cam.yaml"))
    _one_line(proc, message)
    assert str(dataset) in proc.stderr
    assert "camera_in_flange" not in yaml.safe_load(cal.read_text()) and not (tmp_path / "cam.yaml").exists()


def test_a_resumed_dataset_keeps_the_views_after_an_interruption(tmp_path, handeye_views):
    X_meas, _, uv, camera = handeye_views
    d = ds.create(tmp_path / "d", camera, 0.1, list(X_meas), None)
    for i in range(3):
        d.append(ds.View(i, X_meas[i], np.zeros(6), {0: uv[i]}))
    with (tmp_path / "d" / "views.jsonl").open("a") as f:
        f.write('{"index": 3, "X_BE": [0.1, 0.2')  # cut by an interruption
    assert ds.load(tmp_path / "d").done == {0, 1, 2}
    again = ds.create(tmp_path / "d", camera, 0.1, list(X_meas), None)
    for i in range(3, 6):
        again.append(ds.View(i, X_meas[i], np.zeros(6), {0: uv[i]}))
    assert ds.load(tmp_path / "d").done == set(range(6))


def test_odd_lattice_inputs_are_one_line(tmp_path, lattice_csv):
    long = tmp_path / "long.csv"
    long.write_text("X,Y,Z,u,v\n" + "1" * 131_073 + ",0,0,0,0\n")
    _one_line(_vservo("calib", "intrinsics", "--lattice", str(long), "--image-size", "640x480"),
              f"{long}: line 2: not a lattice row (field larger than field limit (131072))")
    _one_line(_vservo("calib", "intrinsics", "--lattice", str(lattice_csv), "--image-size",
                      "100000000x100000000"),
              "image size '100000000x100000000': each side must be 1..20000 px (no camera sensor is larger)")


@pytest.mark.parametrize("target", ["out", "report"])
@pytest.mark.parametrize("where", ["/proc/vservo-x", "an existing file", "a missing folder"])
def test_outputs_that_cannot_be_written_are_one_line_and_leave_nothing(tmp_path, lattice_csv, target, where):
    existing = tmp_path / "existing.txt"
    existing.write_text("keep me\n")
    bad = {"/proc/vservo-x": "/proc/vservo-x", "an existing file": str(existing),
           "a missing folder": str(tmp_path / "missing" / "x")}[where]
    out, report = tmp_path / "cam.yaml", tmp_path / "report"
    args = {"out": str(out), "report": str(report)}
    args[target] = bad + (".yaml" if target == "out" and where != "an existing file" else "")
    proc = _vservo("calib", "intrinsics", "--lattice", str(lattice_csv), "--image-size", "1280x1024",
                   "--out", args["out"], "--report", args["report"])
    message = {"/proc/vservo-x": "cannot write /proc/vservo-x", "a missing folder": "cannot write",
               "an existing file": "not a calibration file (vservo's" if target == "out" else
               "it exists and is not a folder"}[where]
    _one_line(proc, message)
    assert "nothing written" in proc.stderr or where == "an existing file"
    assert existing.read_text() == "keep me\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing.txt"]


@pytest.mark.parametrize(("content", "message"), [
    ({"camera": {"fx": 900, "fy": 900, "cx": 640, "cy": 400, "width": 0, "height": 800}},
     "camera: width: expected an integer in 1..20000, got 0"),
    ({"camera": {"fx": float("nan"), "fy": 900, "cx": 640, "cy": 400, "width": 1280, "height": 800}},
     "camera: fx: must be > 0"),
    ({"camera": {"fx": 900, "fy": 900, "cx": 640, "cy": 400, "width": 1280, "height": 800, "dist": [1, 2]}},
     "camera: dist: expected 5 numbers, got shape (2,)"),
    ({"camera": [1, 2]}, "camera: expected a mapping"),
    ({"camera": {"fx": 900, "fy": 900, "cx": 640, "cy": 400, "width": 1280, "height": 800},
      "camera_in_flange": {"translation_m": [0, 0], "rotation_uthetadeg": [0, 0, 0]}},
     "camera_in_flange: expected 3 numbers"),
])
def test_bad_calibration_files_are_one_line_naming_the_key(tmp_path, handeye_views, content, message):
    dataset, _ = _handeye_files(tmp_path, handeye_views)
    cal = tmp_path / "bad.yaml"
    cal.write_text(yaml.safe_dump(content))
    _one_line(_vservo("calib", "handeye", "--dataset", str(dataset), "--calibration", str(cal), "--out",
                      str(tmp_path / "he.yaml")), f"{cal}: {message}")
    assert not (tmp_path / "he.yaml").exists()


def test_views_from_one_pose_determine_no_hand_eye_even_when_diversity_is_waived(tmp_path, handeye_views):
    X_meas, _, uv, camera = handeye_views
    _handeye_dataset(tmp_path / "he", np.repeat(X_meas[:1], 12, axis=0), np.repeat(uv[:1], 12, axis=0), 0.1,
                     camera)
    cal = tmp_path / "cal.yaml"
    cal.write_text(yaml.safe_dump({"camera": camera.to_dict()}))
    _one_line(_vservo("calib", "handeye", "--dataset", str(tmp_path / "he"), "--calibration", str(cal),
                      "--min-diversity-deg", "0"),
              "hand-eye calibration rejected: the views do not determine X_EC (its covariance is not finite "
              "and positive)")
    assert "camera_in_flange" not in yaml.safe_load(cal.read_text())


def test_a_report_without_matplotlib_is_one_line_and_writes_nothing(tmp_path, lattice_csv):
    code = ("import sys; sys.modules['matplotlib'] = None\n"
            "from vservo.daemon.cli import main\n"
            f"sys.exit(main(['calib', 'intrinsics', '--lattice', {str(lattice_csv)!r}, '--image-size', "
            f"'1280x1024', '--out', {str(tmp_path / 'cam.yaml')!r}, '--report', {str(tmp_path / 'r')!r}]))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    _one_line(proc, "plotting needs the plots extra: pip install 'vservo[plots]'")
    assert list(tmp_path.iterdir()) == []


def test_dataset_folders_that_cannot_be_written_are_one_line(tmp_path, handeye_views):
    from vservo.servo.errors import InputError

    X_meas, _, uv, camera = handeye_views
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match=r"cannot create the dataset .*file/d: Not a directory"):
        ds.create(tmp_path / "file" / "d", camera, 0.1, list(X_meas), None)
    d = ds.create(tmp_path / "d", camera, 0.1, list(X_meas), None)
    (tmp_path / "d" / "views.jsonl").mkdir()  # stands for a disk that refuses the write
    with pytest.raises(InputError, match=r"cannot append to .*views\.jsonl: Is a directory; the views "
                                         "before are kept, rerun to resume"):
        d.append(ds.View(0, X_meas[0], np.zeros(6), {0: uv[0]}))
    _one_line(_vservo("calib", "capture", "--config", str(REPO / "config" / "sim.yaml"), "--out",
                      str(tmp_path / "file")), "--out ")


# ---------------------------------------------------------------- other tools' formats (--format)

def _ros_parser(path: Path) -> tuple[np.ndarray, np.ndarray, int, int]:
    """What camera_calibration_parsers' readCalibrationYml needs of a file (its keys; each matrix's rows,
    cols and rows x cols data; plumb_bob's five coefficients), read with plain YAML: (K, D, width, height)."""
    d = yaml.safe_load(path.read_text())
    assert isinstance(d["image_width"], int) and isinstance(d["image_height"], int)
    assert isinstance(d["camera_name"], str) and d["distortion_model"] == "plumb_bob"
    shapes = {"camera_matrix": (3, 3), "distortion_coefficients": (1, 5), "rectification_matrix": (3, 3),
              "projection_matrix": (3, 4)}
    m = {}
    for key, (rows, cols) in shapes.items():
        assert (d[key]["rows"], d[key]["cols"]) == (rows, cols) and len(d[key]["data"]) == rows * cols, key
        m[key] = np.array(d[key]["data"], dtype=float).reshape(rows, cols)
    np.testing.assert_array_equal(m["projection_matrix"][:, :3], m["camera_matrix"])  # a monocular camera
    np.testing.assert_array_equal(m["rectification_matrix"], np.eye(3))
    return m["camera_matrix"], m["distortion_coefficients"].ravel(), d["image_width"], d["image_height"]


def _opencv_reader(path: Path) -> tuple[np.ndarray, np.ndarray, int, int]:
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        return (fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat().ravel(),
                int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()))
    finally:
        fs.release()


@pytest.mark.parametrize(("fmt", "reader"), [("ros", _ros_parser), ("opencv", _opencv_reader)])
def test_format_writes_what_ros_and_opencv_read_back(lattice_csv, tmp_path, capsys, fmt, reader):
    """The same calibration as the vservo file, to 1e-12 (the writers are repr-exact)."""
    base = ["calib", "intrinsics", "--lattice", str(lattice_csv), "--image-size", "1280x1024", "--out"]
    assert main([*base, str(tmp_path / "cam.yaml")]) == 0
    out = tmp_path / f"{fmt}.yaml"
    assert main([*base, str(out), "--format", fmt]) == 0
    assert f"wrote {out} (" in capsys.readouterr().out
    ours = yaml.safe_load((tmp_path / "cam.yaml").read_text())["camera"]
    K, D, width, height = reader(out)
    np.testing.assert_allclose(K, [[ours["fx"], 0, ours["cx"]], [0, ours["fy"], ours["cy"]], [0, 0, 1]],
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(D, ours["dist"], rtol=0, atol=1e-12)
    assert (width, height) == (ours["width"], ours["height"]) == (1280, 1024)


def test_formats_without_a_hand_eye_are_refused_where_it_would_be_lost(tmp_path, lattice_csv, handeye_views):
    from vservo.calib.calibration_file import CalibrationFile, load
    from vservo.calib.calibration_formats import ros_text

    dataset, cal = _handeye_files(tmp_path, handeye_views)
    he = ["calib", "handeye", "--dataset", str(dataset), *HANDEYE_FLAGS]
    _one_line(_vservo(*he, "--calibration", str(cal), "--format", "opencv"),
              "calib handeye writes the vservo format only: OpenCV FileStorage files have no place for the "
              "hand-eye transform (write the intrinsics in one with `calib intrinsics --format opencv`)")
    ros = tmp_path / "ros.yaml"
    ros.write_text(ros_text(handeye_views[3]))
    _one_line(_vservo(*he, "--calibration", str(ros)),
              f"{ros} is a ROS camera_info file, which has no place for the hand-eye transform: give --out")
    assert ros.read_text() == ros_text(handeye_views[3])
    # with --out: a vservo file with the ROS file's intrinsics and the hand-eye
    proc = _vservo(*he, "--calibration", str(ros), "--out", str(tmp_path / "he.yaml"))
    assert proc.returncode == 0, proc.stderr
    written = load(tmp_path / "he.yaml")
    assert written.kind == "vservo" and written.camera == handeye_views[3] and written.X_EC is not None
    # intrinsics in a format without a hand-eye over a file holding one: refused unless forced
    base = ["calib", "intrinsics", "--lattice", str(lattice_csv), "--image-size", "1280x1024",
            "--format", "ros"]
    with_he = tmp_path / "with-he.yaml"
    with_he.write_text(yaml.safe_dump(CalibrationFile(X_EC=np.eye(4)).to_dict()))
    _one_line(_vservo(*base, "--out", str(with_he)),
              f"{with_he} holds a hand-eye transform, which a ROS camera_info file has no place for: write "
              "to another file, or pass --force to drop it")
    assert load(with_he).X_EC is not None
    assert _vservo(*base, "--out", str(with_he), "--force").returncode == 0
    assert load(with_he).kind == "ros" and (tmp_path / "with-he.yaml.prev").exists()
    _one_line(_vservo(*base, "--out", str(tmp_path / "cam.json")),
              "--format ros writes YAML: name the file .yaml or .yml, not cam.json")

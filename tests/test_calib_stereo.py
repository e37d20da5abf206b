"""Table III of the source (000_95bdf1f8cc59db75.txt) on a synthetic stereo pair: calibration-only
measurement errors (noise-free measurement images) averaged over 40 calibrations at σ = 0.2 px.

Measured over 60 calibrations: eigen / nonlinear = 0.97 ± 0.02 on δD and 1.00 ± 0.04 on δL, so with
40 the 1.10 threshold sits about two standard errors above the expected ratio."""

import numpy as np
import pytest

from vservo.calib.dlt import calibrate_dlt
from vservo.calib.eigen import calibrate_eigen
from vservo.calib.lattice import Lattice, grid_points, observe
from vservo.calib.nonlinear import calibrate_nonlinear
from vservo.calib.stereo import make_targets, table3_metrics, table3_rig, triangulate
from vservo.servo.se3 import transform_points

METHODS = {"linear": calibrate_dlt, "eigen": calibrate_eigen, "nonlinear": calibrate_nonlinear}


def test_triangulation_is_exact_for_exact_projections():
    rig = table3_rig()
    X = np.random.default_rng(0).uniform(-0.15, 0.15, (30, 3))
    views = list(zip(rig.cameras, rig.X_CW, strict=True))
    P = [c.K @ x[:3, :] for c, x in views]
    uv = [c.project(transform_points(x, X), distort=False) for c, x in views]
    assert np.abs(triangulate(P[0], P[1], *uv) - X).max() < 1e-12


@pytest.fixture(scope="module")
def table3():
    rig = table3_rig()
    X = grid_points((9, 9, 5))
    rng = np.random.default_rng(3)
    targets = make_targets(rng)
    rows = {name: [] for name in METHODS}
    for _ in range(40):
        lattices = [Lattice(X, observe(c, x, X, 0.2, rng)[0], 1280, 1024)
                    for c, x in zip(rig.cameras, rig.X_CW, strict=True)]
        for name, method in METHODS.items():
            calibs = tuple(method(lat) for lat in lattices)
            rows[name].append(table3_metrics(rig, calibs, targets))
    return {name: {k: float(np.mean([r[k] for r in v])) for k in v[0]} for name, v in rows.items()}


def test_linear_is_at_least_twice_as_bad_as_nonlinear(table3):
    assert table3["linear"]["dD"] >= 2 * table3["nonlinear"]["dD"]
    assert table3["linear"]["dL"] >= 2 * table3["nonlinear"]["dL"]


def test_eigen_method_matches_nonlinear(table3):
    for k in ("dD", "dL"):
        assert table3["eigen"][k] <= 1.10 * table3["nonlinear"][k], (k, table3)


def test_errors_are_tens_of_micrometres_as_in_the_paper(table3):
    """The paper's nonlinear column: δD 27 µm, δL 12 µm; ours is the same order of magnitude."""
    assert 5e-6 < table3["nonlinear"]["dD"] < 100e-6
    assert 2e-6 < table3["nonlinear"]["dL"] < 60e-6


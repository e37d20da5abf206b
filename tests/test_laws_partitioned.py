"""Partitioned IBVS (000_95bdf1f8cc59db75.txt Sec. V–VI): z-axis features, boundary force, smoothing and
clipping, rotation direction."""

from __future__ import annotations

import numpy as np
import pytest

from vservo.servo.camera import PinholeCamera
from vservo.servo.laws.base import Goal, Observation
from vservo.servo.laws.partitioned import PartitionedIBVS, boundary_force
from vservo.servo.laws.registry import make_law
from vservo.servo.se3 import exp_so3, make_pose, transform_points
from vservo.sim_backends.scenario import SCENARIO_DIR, load_scenario, run_scenario

pytestmark = pytest.mark.numerics  # results decided by rounding: .ci/run reruns them

CAM = PinholeCamera(800.0, 800.0, 256.0, 256.0, 512, 512)
SQUARE = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]])


def _view(angle: float, z: float = 8.0, shift=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    X_CT = make_pose(exp_so3([0, 0, angle]), [shift[0], shift[1], z])
    p = transform_points(X_CT, SQUARE)
    return CAM.project(p), p[:, 2]


def test_boundary_force_closed_form() -> None:
    """000 eq. (14): F = η (1/ρ − 1/ρ0)/ρ² inside ρ0, zero outside, summed over the points."""
    eta, rho0 = 5e6, 50.0
    assert boundary_force(np.array([60.0, 200.0]), eta, rho0) == 0.0
    expect = eta * (1 / 25 - 1 / 50) / 25**2 + eta * (1 / 10 - 1 / 50) / 10**2
    assert boundary_force(np.array([25.0, 10.0, 300.0]), eta, rho0) == pytest.approx(expect)
    assert boundary_force(np.array([-4.0]), eta, rho0) == boundary_force(np.array([0.5]), eta, rho0)


def test_pure_rotation_gives_pure_omega_z() -> None:
    uv, Z = _view(0.0)
    uv_s, Z_s = _view(0.8)
    out = make_law("partitioned", gain=0.5).step(Observation(uv, CAM, Z), Goal(uv_s, Z_s))
    # the target appears turned by +0.8 rad: the camera must turn by −0.8 about its z (θ̇ = −ω_z)
    np.testing.assert_allclose(out.V_C[:5], 0.0, atol=1e-9)
    assert out.diagnostics["theta_error"] == pytest.approx(-0.8)
    assert out.V_C[5] == pytest.approx(0.5 * -0.8)


def test_depth_only_gives_pure_tz_with_exponential_sigma() -> None:
    """T_z = γ Z̄ (σ* − σ)/σ makes σ̇ = γ (σ* − σ) (σ ∝ 1/Z, Ż = −T_z)."""
    uv, Z = _view(0.0, z=10.0)
    uv_s, Z_s = _view(0.0, z=8.0)
    law = PartitionedIBVS(gain=0.4, potential=False)
    out = law.step(Observation(uv, CAM, Z), Goal(uv_s, Z_s))
    np.testing.assert_allclose(out.V_C[[0, 1, 3, 4, 5]], 0.0, atol=1e-9)
    sigma, sigma_s = 80.0, 100.0
    sigma_dot = sigma * out.V_C[2] / 10.0
    assert sigma_dot == pytest.approx(0.4 * (sigma_s - sigma))


def test_tz_is_smoothed_and_clipped_asymmetrically() -> None:
    """000 eqs. (15)–(16): T_z'(k) = μ T_z'(k−1) + (1−μ) u(k), then clipped; retreat faster than approach."""
    law = PartitionedIBVS(gain=1.0, mu=0.8, approach_rate=0.05, retreat_rate=0.5)
    uv, Z = _view(0.0, z=16.0)  # far: σ* − σ > 0, wants to approach
    uv_s, Z_s = _view(0.0, z=8.0)
    tz = [law.step(Observation(uv, CAM, Z), Goal(uv_s, Z_s)).V_C[2] for _ in range(3)]
    raw = 1.0 * 16.0 * (100.0 - 50.0) / 50.0
    assert tz[0] == pytest.approx(min(0.2 * raw, 0.05 * 16.0))
    assert tz[2] == pytest.approx(0.05 * 16.0)  # clipped at the approach limit
    law.reset()
    near_edge = uv + np.array([230.0, 0.0])  # the points are pushed into the boundary zone
    out = law.step(Observation(near_edge, CAM, Z), Goal(near_edge, Z))
    assert out.diagnostics["boundary_force"] > 0 and out.V_C[2] < 0  # the force makes the camera retreat
    assert out.V_C[2] >= -0.5 * 16.0 - 1e-9


@pytest.mark.parametrize(("direction", "sign"), [("positive", 1.0), ("negative", -1.0)])
def test_explicit_rotation_direction(direction: str, sign: float) -> None:
    sc = load_scenario(SCENARIO_DIR / "chaumette-conundrum.yaml")
    law = make_law("partitioned", rotation_direction=direction)
    r = run_scenario(sc, law)
    assert r.converged and r.max_retreat_ratio < 1.01
    assert np.all(sign * r.V_C[:, 5] >= -1e-9)  # it turned only one way


def test_theta_error_keeps_its_sign_at_pi_under_noise() -> None:
    """Near ±π the wrapped error would flip with noise; the law keeps continuity with its last error."""
    rng = np.random.default_rng(0)
    uv_s, Z_s = _view(np.pi)
    law = make_law("partitioned")
    signs = set()
    for _ in range(20):
        uv, Z = _view(0.0)
        out = law.step(Observation(uv + rng.uniform(-1, 1, uv.shape), CAM, Z), Goal(uv_s, Z_s))
        signs.add(np.sign(out.V_C[5]))
    assert len(signs) == 1

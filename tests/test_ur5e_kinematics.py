"""servo/ur5e.py against finite differences, UR's published home pose and MuJoCo (an independent chain
of transforms built from the same DH table by sim_backends/ur5e_mjcf.py)."""

from __future__ import annotations

import numpy as np
import pytest

from vservo.sim_backends import ur5e_mjcf

# isort: split

import mujoco

from vservo.servo.se3 import log_so3, make_pose
from vservo.servo.ur5e import fk, ik, jacobian, manipulability_condition

RNG = np.random.default_rng(20261213)
RANDOM_Q = RNG.uniform(-np.pi, np.pi, size=(200, 6))


@pytest.mark.parametrize("q", RANDOM_Q[:20])
def test_jacobian_matches_central_differences_of_fk(q: np.ndarray) -> None:
    h = 1e-6
    J_fd = np.zeros((6, 6))
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        X_plus, X_minus = fk(q + dq), fk(q - dq)
        J_fd[:3, i] = (X_plus[:3, 3] - X_minus[:3, 3]) / (2 * h)
        # ω in base components: R(q+h) R(q−h)ᵀ ≈ exp([2h ω]×)
        J_fd[3:, i] = log_so3(X_plus[:3, :3] @ X_minus[:3, :3].T) / (2 * h)
    J = jacobian(q)
    np.testing.assert_allclose(J[:3], J_fd[:3], atol=1e-8)
    np.testing.assert_allclose(J[3:], J_fd[3:], atol=1e-8)


def test_fk_at_zero_is_urs_published_home_position() -> None:
    # UR5e with all joints at 0: TCP at (−0.817, −0.233, 0.063) m, tool z along −y of the base
    X = fk(np.zeros(6))
    np.testing.assert_allclose(X[:3, 3], [-0.817, -0.233, 0.063], atol=6e-4)
    np.testing.assert_allclose(X[:3, 2], [0.0, -1.0, 0.0], atol=1e-12)


def test_fk_matches_mujoco_flange_pose() -> None:
    model = ur5e_mjcf.load_model()
    data = mujoco.MjData(model)
    for q in RANDOM_Q:
        ur5e_mjcf.set_joints(model, data, q)
        np.testing.assert_allclose(ur5e_mjcf.body_pose(data, ur5e_mjcf.FLANGE_BODY), fk(q), atol=1e-9)
        # and the camera body sits at X_EC on it
        X_BC = ur5e_mjcf.body_pose(data, ur5e_mjcf.CAMERA_BODY)
        np.testing.assert_allclose(X_BC, fk(q) @ ur5e_mjcf.DEFAULT_X_EC, atol=1e-9)


def test_ik_round_trip_from_a_nearby_seed() -> None:
    well_conditioned = [q for q in RANDOM_Q if manipulability_condition(q) < 30][:25]
    assert len(well_conditioned) >= 10
    for q in well_conditioned:
        seed = q + RNG.uniform(-0.2, 0.2, 6)
        q_ik = ik(fk(q), seed)
        assert q_ik is not None
        np.testing.assert_allclose(fk(q_ik), fk(q), atol=1e-9)


def test_ik_reports_an_unreachable_pose_as_none() -> None:
    X_far = make_pose(np.eye(3), [2.0, 0.0, 0.5])  # reach of a UR5e is 0.85 m
    assert ik(X_far, ur5e_mjcf.Q_VIEW, iterations=50) is None


@pytest.mark.parametrize("name", ["ur3", "ur5", "ur10", "ur3e", "ur10e", "ur16e", "ur20", "ur30"])
def test_every_models_mujoco_arm_matches_its_fk(name: str) -> None:
    """The MuJoCo arm of every other model (Scene.arm) against that model's own DH flange pose."""
    from vservo.servo.kinematics import MODELS

    arm = MODELS[name]
    model = ur5e_mjcf.load_model(ur5e_mjcf.Scene(arm=arm))
    data = mujoco.MjData(model)
    for q in RANDOM_Q[:10]:
        ur5e_mjcf.set_joints(model, data, q)
        np.testing.assert_allclose(ur5e_mjcf.body_pose(data, ur5e_mjcf.FLANGE_BODY), arm.flange(q), atol=1e-9)

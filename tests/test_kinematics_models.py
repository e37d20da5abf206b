"""Every UR model: its published figures, its TCP Jacobian against finite differences of its own forward
kinematics with a non-zero TCP offset, the safety filter's joint prediction with that Jacobian, the
joint limits the filter gets from the model, and the models vservo refuses."""

import numpy as np
import pytest

from vservo.daemon.app.cell import make_safety
from vservo.daemon.config import config_from_dict, load_config
from vservo.servo.errors import ConfigError
from vservo.servo.kinematics import MODEL_NAMES, MODELS, UNSUPPORTED, get_model, model_from_controller
from vservo.servo.robot_state import RobotState
from vservo.servo.safety.filter import _kinematics
from vservo.servo.se3 import log_so3, pose_from_rotvec

# a tool 12 cm out along the flange z and 3 cm aside, tilted 20°: a TCP offset a gripper could have
X_EP = pose_from_rotvec([0.03, -0.01, 0.12], np.deg2rad([0.0, 20.0, 10.0]))
Q = np.deg2rad([10.0, -80.0, 70.0, -80.0, -95.0, 15.0])  # away from singularities on every arm
H = 1e-6


def fd_twist(model, q, qd):
    """(v, ω) of the TCP from central differences of fk along the joint velocity qd."""
    Xp, Xm = model.fk(q + H * qd), model.fk(q - H * qd)
    v = (Xp[:3, 3] - Xm[:3, 3]) / (2 * H)
    X0 = model.fk(q)
    w = (X0[:3, :3] @ (log_so3(X0[:3, :3].T @ Xp[:3, :3]) - log_so3(X0[:3, :3].T @ Xm[:3, :3]))) / (2 * H)
    return np.concatenate([v, w])


def dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """The standard DH transform Rz(θ) Tz(d) Tx(a) Rx(α), as a 4x4 product (written independently of
    URModel's row updates)."""
    Rz, Tz, Tx, Rx = np.eye(4), np.eye(4), np.eye(4), np.eye(4)
    Rz[:2, :2] = [[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]]
    Tz[2, 3], Tx[0, 3] = d, a
    Rx[1:3, 1:3] = [[np.cos(alpha), -np.sin(alpha)], [np.sin(alpha), np.cos(alpha)]]
    return Rz @ Tz @ Tx @ Rx


@pytest.mark.parametrize("name", sorted(MODELS))
def test_joint_frames_are_the_products_of_the_dh_transforms(name):
    model = MODELS[name]
    for q in np.random.default_rng(4).uniform(-2 * np.pi, 2 * np.pi, (20, 6)):
        X = np.eye(4)
        frames = model.joint_frames(q)
        np.testing.assert_array_equal(frames[0], np.eye(4))
        for i in range(6):
            X = X @ dh(q[i], model.d[i], model.a[i], model.alpha[i])
            np.testing.assert_allclose(frames[i + 1], X, rtol=0, atol=1e-14)
    assert np.isnan(model.jacobian([np.inf, 0, 0, 0, 0, 0])).any()  # NaN out, not an exception


def test_every_ur_type_is_either_modelled_or_refused():
    assert set(MODEL_NAMES) == set(MODELS) | set(UNSUPPORTED)
    assert not set(MODELS) & set(UNSUPPORTED)
    for name in UNSUPPORTED:
        with pytest.raises(ConfigError, match=f"robot model {name} is not supported"):
            get_model(name)
    with pytest.raises(ConfigError, match="unknown robot model"):
        get_model("ur99")


def test_published_figures_of_some_arms():
    """Spot values from UR's DH article (UR5e, UR10e, UR20) and ur_description's speed limits."""
    assert MODELS["ur5e"].d == (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
    assert MODELS["ur10e"].a[1:3] == (-0.6127, -0.57155)
    assert MODELS["ur20"].d[0] == 0.2363 and MODELS["ur20"].a[1] == -0.862
    assert np.rad2deg(MODELS["ur10e"].qd_max[0]) == pytest.approx(120.0)
    assert np.rad2deg(MODELS["ur30"].qd_max[5]) == pytest.approx(210.0)
    assert MODELS["ur3"].q_max[5] == np.inf  # endless wrist 3
    # the UR10e reaches 1.3 m, the UR5e 0.85 m (datasheets): the DH chain agrees within the wrist
    assert MODELS["ur10e"].reach_m == pytest.approx(1.30, abs=0.02)
    assert MODELS["ur5e"].reach_m == pytest.approx(0.92, abs=0.08)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_tcp_jacobian_matches_finite_differences(name):
    model = MODELS[name].with_tcp(X_EP)
    J = model.jacobian(Q)
    for i in range(6):
        np.testing.assert_allclose(J[:, i], fd_twist(model, Q, np.eye(6)[i]), atol=1e-6)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_filter_joint_prediction_matches_finite_differences(name):
    """The filter predicts q̇ = J⁺V for a TCP twist V (joint-limit and joint-speed stages): moving the
    joints by that q̇ must move the TCP (at X_EP) by V, per finite differences of the model's fk."""
    model = MODELS[name].with_tcp(X_EP)
    state = RobotState(q=Q, qd=np.zeros(6), X_BE=model.fk(Q), V_B=np.zeros(6), timestamp=0.0, t_received=0.0)
    safety = make_safety(config_from_dict({"robot": {"model": name}}), model)
    kin = _kinematics(state, safety.jacobian)
    V = np.array([0.05, -0.02, 0.03, 0.1, -0.2, 0.15])
    qd = kin.J_pinv @ V
    np.testing.assert_allclose(fd_twist(model, Q, qd), V, atol=1e-6)
    np.testing.assert_allclose(kin.p, model.fk(Q)[:3, 3])
    # the flange Jacobian would predict other joint speeds: the offset matters
    flange = MODELS[name]
    assert np.linalg.norm(np.linalg.pinv(flange.jacobian(Q)) @ V - qd) > 1e-3


@pytest.mark.parametrize("name", sorted(MODELS))
def test_ik_inverts_fk_with_the_tcp_offset(name):
    model = MODELS[name].with_tcp(X_EP)
    q = model.ik(model.fk(Q), Q + 0.05)
    assert q is not None
    np.testing.assert_allclose(model.fk(q), model.fk(Q), atol=1e-9)


def test_safety_limits_come_from_the_configured_model():
    for name in ("ur5e", "ur10e", "ur30"):
        limits = make_safety(config_from_dict({"robot": {"model": name}})).limits
        assert limits.qd_max_rad_s == MODELS[name].qd_max
        assert limits.q_max_rad == MODELS[name].q_max


def test_filter_slows_a_ur10e_base_joint_to_its_own_speed_limit():
    """120°/s on a UR10e base (a UR5e's is 180°/s); at a fifth of them, 24°/s and 36°/s: a 30°/s base
    rotation the UR5e filter passes is capped on the UR10e."""
    V = np.zeros(6)
    q = np.deg2rad([0.0, -90.0, 90.0, -90.0, -90.0, 0.0])
    rates = {}
    for name in ("ur5e", "ur10e"):
        model = MODELS[name]
        cfg = config_from_dict({"robot": {"model": name},
                                "limits": {"max_linear_m_s": 1.0, "max_linear_accel_m_s2": 10.0,
                                           "max_angular_deg_s": 180.0, "joint_speed_fraction": 0.2,
                                           "max_angular_accel_deg_s2": 1000.0, "horizon_s": 1.0}})
        safety = make_safety(cfg, model)
        state = RobotState(q=q, qd=np.zeros(6), X_BE=model.fk(q), V_B=np.zeros(6), timestamp=0.0,
                           t_received=0.0)
        V = model.jacobian(q) @ np.deg2rad([30.0, 0, 0, 0, 0, 0])  # base joint at 30°/s
        out = None
        for k in range(200):  # past the acceleration ramp
            out = safety.apply(V, state, k * 0.01)
        rates[name] = np.rad2deg(np.linalg.pinv(model.jacobian(q)) @ out.V_B)[0]
    assert rates["ur5e"] == pytest.approx(30.0, rel=1e-6)
    assert rates["ur10e"] == pytest.approx(24.0, rel=1e-6)


@pytest.mark.parametrize(("reply", "major", "expected"), [
    ("UR5", 5, "ur5e"), ("UR5", 3, "ur5"), ("UR10", 5, "ur10e"), ("UR16", 5, "ur16e"),
    ("UR20", 5, "ur20"), ("UR30", 5, "ur30"), ("UR3", 3, "ur3"), ("UR15", 5, "ur15"),
    ("UR8LONG", 5, "ur8long"), ("no such thing", 5, None),
])
def test_model_from_the_dashboard_and_controller_version(reply, major, expected):
    assert model_from_controller(reply, major) == expected


def test_config_names_the_key_of_a_refused_model():
    with pytest.raises(ConfigError, match=r"sim.yaml: robot.model: robot model ur15 is not supported"):
        load_config("config/sim.yaml", ["robot.model=ur15"])
    with pytest.raises(ConfigError, match=r"sim.emulator.model: unknown robot model"):
        load_config("config/sim.yaml", ["sim.emulator.model=ur4"])

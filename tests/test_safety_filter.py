"""Safety filter: closed-form cases for every stage and hypothesis properties over whole input sequences
(docs/architecture.md, testing pyramid level 2: no input, however wild, yields a command over the limits)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from vservo.drivers.interfaces import RobotState
from vservo.servo import ur5e
from vservo.servo.errors import ConfigError
from vservo.servo.safety import FilterState, SafetyFilter, SafetyLimits, SafetyStatus, safety_step

pytestmark = pytest.mark.numerics  # results decided by rounding: .ci/run reruns them

Q_HOME = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])  # cond(J) ≈ 8: far from singularities
FREE = SafetyLimits(max_linear_accel_m_s2=math.inf, max_angular_accel_rad_s2=math.inf,
                    workspace_min_m=(-5.0, -5.0, -5.0), workspace_max_m=(5.0, 5.0, 5.0))


def state_at(q: np.ndarray, p: np.ndarray | None = None, **kw: object) -> RobotState:
    X_BE = ur5e.fk(q)
    if p is not None:
        X_BE[:3, 3] = p
    return RobotState(q=np.asarray(q, dtype=float), qd=np.zeros(6), X_BE=X_BE, V_B=np.zeros(6), timestamp=0.0,
                      t_received=0.0, **kw)  # type: ignore[arg-type]


def joint_twist(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """The TCP twist that moves the joints at qd (so J⁺V = qd exactly where J is invertible)."""
    return ur5e.jacobian(q) @ qd


def once(limits: SafetyLimits, V: np.ndarray, rs: RobotState):
    return SafetyFilter(limits).apply(V, rs, 0.0)


# ---------------------------------------------------------------- speed caps and direction


def test_linear_cap_scales_whole_twist_by_one_factor() -> None:
    V = np.array([0.6, 0.0, 0.8, 0.0, 0.0, 0.1])  # |v| = 1 m/s, 4x the cap
    r = once(FREE, V, state_at(Q_HOME))
    assert r.status is SafetyStatus.SPEED_CAPPED and not r.stop
    assert r.scale == pytest.approx(0.25)
    np.testing.assert_allclose(r.V_B, 0.25 * V, rtol=1e-12)


def test_angular_cap_binds_when_rotation_dominates() -> None:
    V = np.array([0.01, 0.0, 0.0, 0.0, 3.0, 4.0])  # |ω| = 5 rad/s
    r = once(FREE, V, state_at(Q_HOME))
    np.testing.assert_allclose(np.linalg.norm(r.V_B[3:]), FREE.max_angular_rad_s, rtol=1e-12)
    np.testing.assert_allclose(r.V_B, V * FREE.max_angular_rad_s / 5.0, rtol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-10.0, 10.0), min_size=6, max_size=6))
def test_output_is_the_asked_twist_scaled_when_nothing_else_binds(values: list[float]) -> None:
    V = np.array(values)
    r = once(FREE, V, state_at(Q_HOME))
    assert not r.stop and 0.0 <= r.scale <= 1.0
    np.testing.assert_allclose(r.V_B, r.scale * V, atol=1e-12)
    # direction kept: the output is a non-negative multiple of the input (Cauchy–Schwarz equality)
    assert float(r.V_B @ V) >= np.linalg.norm(r.V_B) * np.linalg.norm(V) * (1 - 1e-9) - 1e-15


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_command_stops(bad: float) -> None:
    V = np.array([0.1, 0.0, bad, 0.0, 0.0, 0.0])
    r = once(FREE, V, state_at(Q_HOME))
    assert r.stop and r.status is SafetyStatus.INVALID_COMMAND and not np.any(r.V_B)


@pytest.mark.parametrize("bad", [np.zeros(5), np.zeros((2, 3)), "fast", None])
def test_wrong_shape_command_stops(bad: object) -> None:
    r = once(FREE, bad, state_at(Q_HOME))  # type: ignore[arg-type]
    assert r.stop and r.status is SafetyStatus.INVALID_COMMAND


def test_huge_finite_command_is_capped_not_zeroed() -> None:
    V = np.array([1e300, 1e300, 0.0, 0.0, 0.0, 0.0])
    r = once(FREE, V, state_at(Q_HOME))
    np.testing.assert_allclose(r.V_B[:3], FREE.max_linear_m_s * np.array([1, 1, 0]) / np.sqrt(2), rtol=1e-12)


def test_non_finite_robot_state_and_safety_stops_stop() -> None:
    q = Q_HOME.copy()
    q[2] = np.nan
    r = once(FREE, np.full(6, 0.01), replace(state_at(Q_HOME), q=q))
    assert r.stop and r.status is SafetyStatus.INVALID_ROBOT_STATE
    r = once(FREE, np.full(6, 0.01), state_at(Q_HOME, protective_stopped=True))
    assert r.stop and r.status is SafetyStatus.ROBOT_NOT_READY


def test_time_going_backwards_stops() -> None:
    f = SafetyFilter(FREE)
    f.apply(np.zeros(6), state_at(Q_HOME), 10.0)
    r = f.apply(np.zeros(6), state_at(Q_HOME), 9.0)
    assert r.stop and r.status is SafetyStatus.CLOCK_ERROR


# ---------------------------------------------------------------- acceleration and jerk


def test_accel_limit_ramps_linearly_to_the_target() -> None:
    limits = SafetyLimits(workspace_min_m=(-5.0,) * 3, workspace_max_m=(5.0,) * 3)
    f = SafetyFilter(limits)
    dt, a = 0.04, limits.max_linear_accel_m_s2
    speeds = [f.apply(np.array([0.2, 0, 0, 0, 0, 0]), state_at(Q_HOME), k * dt).V_B[0] for k in range(1, 14)]
    # first tick after reset uses the nominal period; then a·dt per tick until 0.2 m/s
    expected = np.minimum(a * (limits.period_s + dt * np.arange(13)), 0.2)
    np.testing.assert_allclose(speeds, expected, rtol=1e-12)


def test_jerk_limit_ramps_the_acceleration() -> None:
    limits = SafetyLimits(workspace_min_m=(-5.0,) * 3, workspace_max_m=(5.0,) * 3, max_linear_jerk_m_s3=2.0)
    f = SafetyFilter(limits)
    dt = limits.period_s
    out = [f.apply(np.array([0.2, 0, 0, 0, 0, 0]), state_at(Q_HOME), k * dt) for k in range(40)]
    v = np.array([0.0] + [r.V_B[0] for r in out])
    acc = np.diff(v) / dt
    jerk = np.diff(np.concatenate([[0.0], acc])) / dt
    met = [SafetyStatus.JERK_RELAXED not in r.reasons for r in out]
    # closed form while ramping up: a_k = min(j·dt·k, a_max)
    ramp = np.minimum(2.0 * dt * np.arange(1, 8), limits.max_linear_accel_m_s2)
    np.testing.assert_allclose(acc[:7], ramp, rtol=1e-9)
    assert all(abs(j) <= 2.0 * (1 + 1e-9) for j, ok in zip(jerk, met, strict=True) if ok)
    assert v[-1] == pytest.approx(0.2) and max(v) <= 0.2 + 1e-12  # reaches the target without overshoot


# ---------------------------------------------------------------- workspace box


def test_workspace_slows_the_wallward_component_and_keeps_sliding() -> None:
    limits = replace(FREE, workspace_min_m=(-1.0, -1.0, 0.0), workspace_max_m=(0.5, 1.0, 1.0))
    p = np.array([0.45, 0.0, 0.5])  # 5 cm from the +x wall
    r = once(limits, np.array([0.2, 0.1, 0.0, 0, 0, 0]), state_at(Q_HOME, p))
    # p + v·horizon stays in the box: vx <= 0.05 / 0.5 = 0.1 m/s, vy untouched
    np.testing.assert_allclose(r.V_B[:3], [0.1, 0.1, 0.0], rtol=1e-12)
    assert r.status is SafetyStatus.WORKSPACE_LIMIT


@pytest.mark.parametrize("x", [0.5, 0.55])
def test_at_or_beyond_the_wall_only_motion_back_in_is_allowed(x: float) -> None:
    limits = replace(FREE, workspace_min_m=(-1.0, -1.0, 0.0), workspace_max_m=(0.5, 1.0, 1.0))
    rs = state_at(Q_HOME, np.array([x, 0.0, 0.5]))
    np.testing.assert_allclose(once(limits, np.array([0.1, 0.1, 0, 0, 0, 0]), rs).V_B[:3], [0.0, 0.1, 0.0])
    np.testing.assert_allclose(once(limits, np.array([-0.1, 0, 0, 0, 0, 0]), rs).V_B[:3], [-0.1, 0.0, 0.0])


def test_cannot_brake_before_a_wall_is_a_stop_then_ramps_from_rest() -> None:
    limits = SafetyLimits(workspace_min_m=(-1.0, -1.0, 0.0), workspace_max_m=(0.5, 1.0, 1.0))
    f = SafetyFilter(limits)
    f.state = FilterState(V_prev=np.array([0.25, 0, 0, 0, 0, 0]), t_prev=0.0)
    r = f.apply(np.array([0.25, 0, 0, 0, 0, 0]), state_at(Q_HOME, np.array([0.499, 0.0, 0.5])), 0.03)
    assert r.stop and r.status is SafetyStatus.CANNOT_BRAKE and "workspace" in r.message
    r2 = f.apply(np.array([-0.25, 0, 0, 0, 0, 0]), state_at(Q_HOME, np.array([0.499, 0.0, 0.5])), 0.06)
    np.testing.assert_allclose(r2.V_B[0], -limits.max_linear_accel_m_s2 * 0.03)


# ---------------------------------------------------------------- joint limits


def test_joint_limit_prediction_closed_form() -> None:
    q = Q_HOME.copy()
    q[0] = ur5e.Q_MAX[0] - FREE.joint_margin_rad - 0.05  # 0.05 rad before the margin
    qd = np.array([0.2, 0, 0, 0, 0, 0])  # predicted q0 + 0.2·0.5 = 0.05 rad past the margin
    r = once(FREE, joint_twist(q, qd), state_at(q))
    assert r.status is SafetyStatus.JOINT_LIMIT
    assert r.scale == pytest.approx(0.5, rel=1e-9)


def test_inside_the_joint_margin_toward_the_limit_halts_and_away_is_free() -> None:
    q = Q_HOME.copy()
    q[3] = ur5e.Q_MAX[3] - 0.5 * FREE.joint_margin_rad  # wrist 1 inside its margin
    toward = once(FREE, joint_twist(q, np.array([0, 0, 0, 0.2, 0, 0])), state_at(q))
    assert not toward.stop and toward.scale == 0.0 and not np.any(toward.V_B)
    V_away = joint_twist(q, np.array([0, 0, 0, -0.2, 0, 0]))
    away = once(FREE, V_away, state_at(q))
    assert away.scale == 1.0
    np.testing.assert_allclose(away.V_B, V_away)


# ---------------------------------------------------------------- singularity


def q_with_condition(c: float) -> np.ndarray:
    """Wrist singularity of the UR5e at q5 = 0: cond(J) decreases monotonically in q5 on (0, π/2)."""
    def f(q5: float) -> float:
        return ur5e.manipulability_condition(np.r_[Q_HOME[:4], q5, 0.0]) - c

    return np.r_[Q_HOME[:4], brentq(f, 1e-3, 1.5, xtol=1e-12), 0.0]


def test_singularity_slowdown_is_linear_between_17_and_30() -> None:
    q = q_with_condition(25.0)
    V = joint_twist(q, np.array([0, 0, 0, 0, -0.05, 0]))  # toward q5 = 0
    r = once(FREE, V, state_at(q))
    assert r.status is SafetyStatus.SINGULARITY_SLOWDOWN
    assert r.scale == pytest.approx((30 - 25) / (30 - 17), rel=1e-6)
    away = once(FREE, -V, state_at(q))
    assert away.scale == 1.0 and away.status is SafetyStatus.OK


def test_singularity_halts_above_30_but_lets_the_arm_leave() -> None:
    q = q_with_condition(40.0)
    V = joint_twist(q, np.array([0, 0, 0, 0, -0.05, 0]))
    r = once(FREE, V, state_at(q))
    assert r.stop and r.status is SafetyStatus.SINGULARITY_HALT and r.condition == pytest.approx(40.0)
    leave = once(FREE, -V, state_at(q))
    assert not leave.stop
    np.testing.assert_allclose(leave.V_B, -V)


# ---------------------------------------------------------------- properties over sequences

PROP = SafetyLimits(workspace_min_m=(-0.5, -0.5, 0.0), workspace_max_m=(0.5, 0.5, 0.6),
                    max_linear_jerk_m_s3=5.0)
wild = st.one_of(st.floats(-1.0, 1.0), st.floats(allow_nan=True, allow_infinity=True))
tick = st.fixed_dictionaries({
    "V": st.lists(wild, min_size=6, max_size=6),
    "q": st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
    "p": st.lists(st.floats(-0.7, 0.7), min_size=3, max_size=3),
    "dt": st.floats(0.0, 0.15),
})


def map_q(u: list[float]) -> np.ndarray:
    """[-1, 1] onto the joint range plus 0.05 rad past each limit, with extra weight near the limits."""
    u = np.sign(u) * np.abs(u) ** 0.3
    mid, half = (ur5e.Q_MAX + ur5e.Q_MIN) / 2, (ur5e.Q_MAX - ur5e.Q_MIN) / 2 + 0.05
    return mid + half * np.asarray(u)


def check_limits(limits: SafetyLimits, r, prev: np.ndarray, rs: RobotState, dt: float,
                 accel_prev: np.ndarray) -> None:
    V = r.V_B
    assert V.shape == (6,) and np.all(np.isfinite(V))
    assert np.linalg.norm(V[:3]) <= limits.max_linear_m_s * (1 + 1e-9)
    assert np.linalg.norm(V[3:]) <= limits.max_angular_rad_s * (1 + 1e-9)
    if r.stop:
        assert not np.any(V) and r.status.stops
        return
    assert not r.status.stops
    assert np.linalg.norm(V[:3] - prev[:3]) <= limits.max_linear_accel_m_s2 * dt * (1 + 1e-9) + 1e-15
    assert np.linalg.norm(V[3:] - prev[3:]) <= limits.max_angular_accel_rad_s2 * dt * (1 + 1e-9) + 1e-15
    if dt > 0 and SafetyStatus.JERK_RELAXED not in r.reasons:  # jerk: met unless the filter says not
        jerk = ((V - prev) / dt - accel_prev) / dt
        assert np.linalg.norm(jerk[:3]) <= limits.max_linear_jerk_m_s3 * (1 + 1e-6) + 1e-9
    # workspace: never further out, never across a wall within a tick
    p, tau = rs.X_BE[:3, 3], max(dt, limits.period_s)
    lo, hi = limits.lower_box, limits.upper_box
    assert np.all((V[:3] <= 1e-12) | (p + V[:3] * tau <= hi + 1e-9))
    assert np.all((V[:3] >= -1e-12) | (p + V[:3] * tau >= lo - 1e-9))
    # joints (rates by least squares, independent of the filter's pseudo-inverse). Two solvers of J q̇ = V
    # agree to about cond(J)·ε·‖q̇‖ (least-squares perturbation bound): near a singularity the filter may
    # let the arm leave (cond 1e14: 3 % of ‖q̇‖), so the allowance grows with cond(J)
    J = ur5e.jacobian(rs.q)
    qd = np.linalg.lstsq(J, V, rcond=None)[0]
    speed = float(np.linalg.norm(qd))  # at rest no allowance (cond(J) may be inf at a singularity)
    solver_spread = np.linalg.cond(J) * np.finfo(float).eps * speed if speed > 0.0 else 0.0
    assert np.all(np.abs(qd) <= limits.qd_cap * (1 + 1e-6) + 1e-9 + solver_spread)
    pred = rs.q + qd * limits.horizon_s
    spread = solver_spread * limits.horizon_s
    assert np.all((qd <= 1e-9) | (pred <= limits.q_hi + 1e-6 + spread))
    assert np.all((qd >= -1e-9) | (pred >= limits.q_lo - 1e-6 - spread))


@settings(max_examples=300, deadline=None)
@given(st.lists(tick, min_size=1, max_size=12), st.booleans())
@example(ticks=[{"V": [0.0] * 6, "q": [0.0] * 6, "p": [0.0] * 3, "dt": 0.0}] * 3 + [  # leaving at cond 1e14
    {"V": [1.0, 0.0, 0.0, 0.0, 0.0, 0.0], "q": [1.175494351e-38, 0.0, 0.40625, 0.0, 1.4e-45, 0.0],
     "p": [0.0, 0.0, 0.0], "dt": 0.125}], protective=False)
def test_no_sequence_of_inputs_exceeds_a_limit(ticks: list[dict], protective: bool) -> None:
    f = SafetyFilter(PROP)
    prev, accel, now = np.zeros(6), np.zeros(6), 0.0
    for k, t in enumerate(ticks):
        rs = state_at(map_q(t["q"]), np.array(t["p"]), protective_stopped=protective and k == len(ticks) // 2)
        before, now = now, now + t["dt"]  # dt as the clock sees it (0.1 + 1e-300 == 0.1)
        dt = PROP.period_s if f.state.t_prev is None else min(now - before, PROP.max_dt_s)
        r = f.apply(np.array(t["V"]), rs, now)
        check_limits(PROP, r, prev, rs, dt, accel)
        if r.stop:  # the arm brakes to rest: the next command ramps up from zero
            prev, accel = np.zeros(6), np.zeros(6)
        else:
            accel = (r.V_B - prev) / dt if dt > 0 else accel
            prev = r.V_B


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-0.3, 0.3), min_size=6, max_size=6), st.floats(0.0, 0.1))
def test_safety_step_is_pure(values: list[float], dt: float) -> None:
    state = FilterState(V_prev=np.array([0.05, 0, 0, 0, 0.1, 0]), accel_prev=np.zeros(6), t_prev=1.0)
    before = state.V_prev.copy()
    a, sa = safety_step(PROP, state, np.array(values), state_at(Q_HOME), 1.0 + dt)
    b, sb = safety_step(PROP, state, np.array(values), state_at(Q_HOME), 1.0 + dt)
    np.testing.assert_array_equal(a.V_B, b.V_B)
    np.testing.assert_array_equal(sa.V_prev, sb.V_prev)
    np.testing.assert_array_equal(state.V_prev, before)


# ---------------------------------------------------------------- limits from config


def test_limits_reject_a_horizon_shorter_than_the_braking_time() -> None:
    with pytest.raises(ConfigError, match="braking time"):
        SafetyLimits(max_linear_m_s=1.0, max_linear_accel_m_s2=0.5, horizon_s=1.0)


def test_limits_from_config_convert_degrees() -> None:
    from vservo.servo.schema import load

    section = {"max_linear_m_s": 0.2, "max_angular_deg_s": 30.0, "joint_margin_deg": 10.0,
               "workspace_min_m": [-0.4, -0.4, 0.0]}
    limits = load(SafetyLimits, section, "cell.yaml", "limits")
    assert limits.max_angular_rad_s == pytest.approx(math.radians(30.0))
    assert limits.joint_margin_rad == pytest.approx(math.radians(10.0))
    assert limits.workspace_min_m == (-0.4, -0.4, 0.0) and limits.max_linear_m_s == 0.2


# ---------------------------------------------------------------- closed loop: the arm integrates the output


def test_full_speed_at_a_wall_brakes_smoothly_and_stops_short_of_it() -> None:
    limits = SafetyLimits(workspace_min_m=(-1.0, -1.0, 0.0), workspace_max_m=(0.5, 1.0, 1.0))
    f, dt = SafetyFilter(limits), limits.period_s
    p = np.array([0.0, 0.0, 0.5])
    for k in range(300):  # 10 s of asking 0.25 m/s toward +x
        r = f.apply(np.array([0.25, 0, 0, 0, 0, 0]), state_at(Q_HOME, p), k * dt)
        assert not r.stop, r.message
        p = p + r.V_B[:3] * dt
        assert p[0] <= 0.5
    assert p[0] == pytest.approx(0.5, abs=2e-3) and r.V_B[0] == pytest.approx(0.0, abs=5e-3)


def test_joint_driven_to_its_limit_brakes_smoothly_inside_the_margin() -> None:
    limits = SafetyLimits()
    f, dt = SafetyFilter(limits), limits.period_s
    q = Q_HOME.copy()
    q[5] = ur5e.Q_MAX[5] - 0.6  # wrist 3: 0.6 rad from its limit
    for k in range(300):
        V = joint_twist(q, np.array([0, 0, 0, 0, 0, 0.8]))  # asks 0.8 rad/s toward the limit
        r = f.apply(V, state_at(q), k * dt)
        assert not r.stop, r.message
        q = q + np.linalg.lstsq(ur5e.jacobian(q), r.V_B, rcond=None)[0] * dt
        assert q[5] <= ur5e.Q_MAX[5] - limits.joint_margin_rad + 1e-6
    assert q[5] == pytest.approx(ur5e.Q_MAX[5] - limits.joint_margin_rad, abs=5e-3)

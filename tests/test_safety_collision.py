"""The safety filter's collision stage (servo/safety/collision.py): the distance rates against finite
differences, the damper keeping d + ḋ·τ >= clearance while the sliding part of a twist passes, and an arm
driven at a table stopping (collision-ahead, the pair named) never closer than the clearance, judged by a
distance computed here from the joint angles alone."""

from __future__ import annotations

import numpy as np
import pytest

from vservo.servo.collision.model import CollisionModel
from vservo.servo.collision.shapes import Body, BoxShape, CapsuleShape, CellShapes, Obstacle, PlaneShape
from vservo.servo.kinematics import MODELS
from vservo.servo.robot_state import RobotState
from vservo.servo.safety import SafetyLimits, SafetyStatus
from vservo.servo.safety.filter import FilterState, safety_step

ARM = MODELS["ur5e"]
Q_DOWN = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])  # flange down at z ≈ 0.49 m
LIMITS = SafetyLimits()


def state(q: np.ndarray) -> RobotState:
    return RobotState(q=q, qd=np.zeros(6), X_BE=ARM.fk(q), V_B=np.zeros(6), timestamp=0.0, t_received=0.0)


def table_at(z: float) -> CellShapes:
    return CellShapes(obstacles=(Obstacle("table", plane=PlaneShape((0.0, 0.0, z), (0.0, 0.0, 1.0))),))


def wrist_3_above(q: np.ndarray, z: float) -> float:
    """The wrist 3 capsule's height above the plane z (from the DH frames and the capsule table)."""
    from vservo.servo.collision.arm import CAPSULES

    _, a, b, r = next(row for row in CAPSULES["ur5e"] if row[0] == 6)
    X = ARM.joint_frames(q)[6]
    return min((X[:3, :3] @ np.asarray(p) + X[:3, 3])[2] for p in (a, b)) - r - z


def test_distance_rates_match_finite_differences():
    cell = CellShapes(obstacles=(
        Obstacle("table", plane=PlaneShape((0.0, 0.0, 0.0), (0.2, 0.1, 1.0))),
        Obstacle("box", box=BoxShape((0.3, -0.3, 0.3), (0.2, 0.1, 0.2), (0.0, 20.0, 10.0))),
        Obstacle("post", capsule=CapsuleShape((-0.3, 0.3, 0.0), (-0.3, 0.3, 0.8), 0.04))),
        camera_body=Body(box=BoxShape((0.0, 0.05, 0.01), (0.08, 0.03, 0.03))))
    model = CollisionModel(ARM, cell, 0.01)
    rng = np.random.default_rng(3)
    h, checked = 1e-7, 0
    for q in rng.uniform(-np.pi, np.pi, (200, 6)):
        frames = model.frames(q)
        D = model.distances(q, frames)
        g = model.rates(D, model.link_jacobians(frames))
        qd = rng.normal(size=6)
        d_plus, d_minus = model.distances(q + h * qd).d, model.distances(q - h * qd).d
        fd = (d_plus - d_minus) / (2 * h)
        smooth = (D.d > 1e-3) & (np.abs(d_plus + d_minus - 2 * D.d) < 1e-10)  # no switch of closest feature
        np.testing.assert_allclose(g[smooth] @ qd, fd[smooth], atol=1e-6)
        checked += int(smooth.sum())
    assert checked > 2000


def test_the_closing_part_is_taken_out_and_the_sliding_part_passes():
    """30 mm above the clearance, a twist that slides at 0.1 m/s and sinks at 0.1 m/s: held long enough
    for the accel ramp, the output sinks at exactly (d − clearance)/τ and still slides at 0.1 m/s."""
    q = Q_DOWN
    top = wrist_3_above(q, 0.0)
    model = CollisionModel(ARM, table_at(top - LIMITS.clearance_m - 0.03), LIMITS.clearance_m)
    V = np.array([0.1, 0.0, -0.1, 0.0, 0.0, 0.0])
    fs, rs = FilterState(), state(q)
    for k in range(60):
        result, fs = safety_step(LIMITS, fs, V, rs, k / 30.0, ARM.jacobian, model)
    assert not result.stop and SafetyStatus.COLLISION_SLOWDOWN in result.reasons, result
    assert result.collision.startswith("wrist_3 vs table"), result.collision
    q_dot = np.linalg.pinv(ARM.jacobian(q)) @ result.V_B
    h = 1e-6  # the table distance's rate along the output, by finite differences of the joint angles
    rate = (wrist_3_above(q + h * q_dot, top - LIMITS.clearance_m - 0.03)
            - wrist_3_above(q - h * q_dot, top - LIMITS.clearance_m - 0.03)) / (2 * h)
    assert rate == pytest.approx(-0.03 / LIMITS.horizon_s, abs=1e-6)
    assert result.V_B[0] == pytest.approx(0.1, abs=1e-6)  # the sliding part is untouched


@pytest.mark.parametrize("speed", [0.05, 0.25])
def test_an_arm_driven_at_the_table_stops_before_the_clearance(speed):
    """The flange driven straight down from 0.15 m above the table, the joints integrated from the
    filter's output: the distance shrinks ever slower and the filter stops with the pair named, never
    closer than the clearance, within the halt band."""
    q = Q_DOWN.copy()
    z_table = wrist_3_above(q, 0.0) - 0.15
    model = CollisionModel(ARM, table_at(z_table), LIMITS.clearance_m)
    V, fs, dt = np.array([0.0, 0.0, -speed, 0.0, 0.0, 0.0]), FilterState(), 1.0 / 30.0
    slowed, lowest = False, np.inf
    for k in range(600):
        result, fs = safety_step(LIMITS, fs, V, state(q), k * dt, ARM.jacobian, model)
        if result.stop:
            break
        slowed |= SafetyStatus.COLLISION_SLOWDOWN in result.reasons
        q = q + np.linalg.pinv(ARM.jacobian(q)) @ result.V_B * dt
        lowest = min(lowest, wrist_3_above(q, z_table))
    assert result.stop and result.status is SafetyStatus.COLLISION_AHEAD, result
    assert result.message.startswith("wrist_3 vs table, "), result.message
    assert result.pair == ("wrist_3", "table")  # the stop reason carries the pair as data
    assert slowed
    assert LIMITS.clearance_m <= lowest <= 1.5 * LIMITS.clearance_m + speed * dt, lowest


def test_a_pair_already_touching_stops_any_motion():
    q = Q_DOWN
    model = CollisionModel(ARM, table_at(wrist_3_above(q, 0.0) + 0.001), LIMITS.clearance_m)
    result, _ = safety_step(LIMITS, FilterState(), np.array([0.0, 0.0, 0.05, 0, 0, 0]), state(q), 0.0,
                            ARM.jacobian, model)
    assert result.stop and result.status is SafetyStatus.COLLISION_AHEAD
    assert result.message.startswith("wrist_3 vs table, -1 mm"), result.message


def test_random_twists_never_close_a_pair_faster_than_the_damper_allows():
    """Random states near a box and a post, random twists: every output that is not a stop closes no pair
    faster than max(d − clearance, 0)/τ (so d + ḋ·τ >= clearance from outside it, and a pair inside it
    only opens), ḋ from finite differences of the distances."""
    cell = CellShapes(obstacles=(
        Obstacle("box", box=BoxShape((0.1, 0.45, 0.35), (0.3, 0.1, 0.3))),
        Obstacle("post", capsule=CapsuleShape((0.5, -0.2, 0.0), (0.5, -0.2, 0.8), 0.03))))
    model = CollisionModel(ARM, cell, LIMITS.clearance_m)
    rng = np.random.default_rng(5)
    passed = 0
    for _ in range(300):
        q = Q_DOWN + rng.normal(0.0, 0.4, 6)
        V = rng.normal(0.0, 0.2, 6)
        fs = FilterState(V_prev=np.zeros(6))
        for k in range(30):  # past the accel ramp
            result, fs = safety_step(LIMITS, fs, V, state(q), k / 30.0, ARM.jacobian, model)
        if result.stop:
            continue
        q_dot = np.linalg.pinv(ARM.jacobian(q)) @ result.V_B
        d = model.distances(q).d
        rate = (model.distances(q + 1e-7 * q_dot).d - model.distances(q - 1e-7 * q_dot).d) / 2e-7
        allowed = np.maximum(d - LIMITS.clearance_m, 0.0) / LIMITS.horizon_s
        assert np.all(rate >= -allowed - 1e-5), (q, V)
        passed += 1
    assert passed > 100


def _kernels() -> dict[str, object]:
    """Every compiled kernel of the collision stage, by name."""
    from numba.core.registry import CPUDispatcher

    from vservo.servo.collision import distance, kernels
    from vservo.servo.safety import collision as stage

    return {f"{m.__name__}.{k}": v for m in (distance, kernels, stage) for k, v in vars(m).items()
            if isinstance(v, CPUDispatcher)}


def test_no_kernel_compiles_on_a_control_tick():
    """Once the filter and its model are made, ticks of every kind (free motion, the damper acting, a
    halt, a stop that cannot brake, a pair touching, odd inputs: an int horizon, a strided twist) use
    the kernels as compiled: no new compilation, which would stall a tick for seconds."""
    from vservo.servo.safety import SafetyFilter

    z = wrist_3_above(Q_DOWN, 0.0)
    limits = SafetyLimits(horizon_s=1)  # an int from a config file
    filt = SafetyFilter(limits, ARM.jacobian, CollisionModel(ARM, table_at(z - 0.03), limits.clearance_m))
    before = {name: len(k.signatures) for name, k in _kernels().items()}
    # the model and the filter warmed those a tick calls (the inner ones compile into them)
    assert all(before[f"vservo.servo.{m}"] for m in ("collision.kernels.place", "collision.kernels.screen",
               "collision.kernels.pair_distances", "collision.kernels.rates", "safety.collision._halt",
               "safety.collision._project", "safety.collision._violation")), before
    twists = np.array([[0.05, 0.0, 0.0, 0.0, 0.0, 0.1], [0.0, 0.0, -0.25, 0.0, 0.0, 0.0],
                       [0.0, 0.0, -0.05, 0.3, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    seen = set()
    for k in range(120):
        V = twists[k % 4] if k % 7 else np.repeat(twists[1], 2)[::2]  # every 7th: a strided view
        result = filt.apply(V, state(Q_DOWN + 0.01 * np.sin(k) * np.ones(6)), k / 30.0)
        seen.add(result.status)
        if result.stop:
            filt.reset()
    touching = SafetyFilter(LIMITS, ARM.jacobian,
                            CollisionModel(ARM, table_at(z + 0.001), LIMITS.clearance_m))
    seen.add(touching.apply(twists[0], state(Q_DOWN), 0.0).status)
    assert {SafetyStatus.COLLISION_SLOWDOWN, SafetyStatus.COLLISION_AHEAD} <= seen, seen
    after = {name: len(k.signatures) for name, k in _kernels().items()}
    assert after == before

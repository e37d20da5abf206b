"""The safety filter between the control law and the robot.

`safety_step(limits, state, V_B, robot_state, now)` is pure: the same inputs and explicit FilterState give
the same SafetyResult and next state; `SafetyFilter` only holds that state between ticks.

Order: reject invalid inputs → shape the asked twist into a target (speed caps, joint speed caps,
singularity slow-down, joint-limit prediction, workspace walls, the collision damper of
servo/safety/collision.py) → move from the last output toward the target within the accel (and jerk)
limits → check that output against every hard limit again. An output
that still breaks one (the arm cannot brake in time) becomes a stop: `stop=True`, zero twist, the caller
sends speedStop. So every non-stop output meets every limit, and a stop is always explained.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from vservo.servo.collision.model import CollisionModel
from vservo.servo.kinematics import MODELS
from vservo.servo.linalg import all_finite, condition, pinv_svd, singular_values
from vservo.servo.robot_state import RobotState
from vservo.servo.safety import collision as collision_stage
from vservo.servo.safety import stages
from vservo.servo.safety.collision import CollisionRows
from vservo.servo.safety.limits import SafetyLimits
from vservo.servo.safety.status import SafetyStatus, most_severe

Array = NDArray[np.float64]
Jacobian = Callable[[Array], Array]
_ZERO = np.zeros(6)
_DEFAULT_JACOBIAN = MODELS["ur5e"].jacobian  # callers pass their arm's TCP Jacobian
_COND_STEP_RAD = 1e-4  # joint-space step of the finite-difference condition-number derivative
_TOL = 1e-9
_ROUNDING_M_S = 1e-15  # what the convex combination of two admissible twists may round past a wall


@dataclass(frozen=True)
class SafetyResult:
    V_B: Array  # the twist the robot may execute (zeros when stop)
    status: SafetyStatus  # the most severe reason that acted
    scale: float  # uniform factor applied to the asked twist by caps and slow-downs (0 when stop)
    stop: bool  # True: send speedStop now instead of a twist
    reasons: tuple[SafetyStatus, ...] = ()  # every reason that acted
    message: str = ""  # one line for the log when stop
    condition: float = float("nan")  # Jacobian condition number at this state
    collision: str = ""  # the pair the collision stage acted on or stopped for (`camera vs table, 32 mm`)
    pair: tuple[str, str] | None = None  # that pair's two shapes (`camera`, `table`)


@dataclass(frozen=True)
class FilterState:
    """What the filter remembers: its last output, the acceleration it implied and when."""

    V_prev: Array = field(default_factory=lambda: _ZERO.copy())
    accel_prev: Array = field(default_factory=lambda: _ZERO.copy())
    t_prev: float | None = None


@dataclass(slots=True)  # built every tick and never changed (a frozen dataclass's __init__ costs 4x)
class _Kinematics:
    q: Array
    p: Array  # TCP position in B
    J: Array
    J_pinv: Array
    cond: float
    jacobian: Jacobian

    def dcond(self, V: Array) -> float:
        """Directional derivative sign source: change of cond(J) along the joint motion J⁺V."""
        qd = self.J_pinv @ V
        n = stages.safe_norm(qd)
        if n == 0.0:
            return 0.0
        # np.linalg.cond(J) bit for bit without its wrapper (which also turns the 0/0 of J = 0 into inf)
        step = [q + _COND_STEP_RAD * v / n for q, v in zip(self.q.tolist(), qd.tolist(), strict=True)]
        cond = condition(singular_values(self.jacobian(np.array(step))))  # at q + h·q̇/|q̇|
        return (cond if cond == cond else math.inf) - self.cond


def _kinematics(robot_state: RobotState, jacobian: Jacobian) -> _Kinematics | None:
    q = np.asarray(robot_state.q, dtype=float)
    X_BE = np.asarray(robot_state.X_BE, dtype=float)
    if q.shape != (6,) or X_BE.shape != (4, 4) or not (all_finite(q) and all_finite(X_BE)):
        return None
    J = jacobian(q)
    if not all_finite(J):
        return None
    J_pinv, sv = pinv_svd(J)  # one SVD: J⁺ (as np.linalg.pinv) and cond(J)
    cond = condition(sv)
    return _Kinematics(q, X_BE[:3, 3].copy(), J, J_pinv, cond if math.isfinite(cond) else math.inf, jacobian)


def _stop(state: FilterState, status: SafetyStatus, message: str, now: float, cond: float = math.nan,
          collision: str = "", pair: tuple[str, str] | None = None) -> tuple[SafetyResult, FilterState]:
    # after a stop the arm decelerates to rest: the next command ramps up from zero
    t = now if math.isfinite(now) else state.t_prev
    return (SafetyResult(_ZERO.copy(), status, 0.0, True, (status,), message, cond, collision, pair),
            FilterState(t_prev=t))


def _shape(limits: SafetyLimits, V: Array, kin: _Kinematics, cap: float, crows: CollisionRows | None = None,
           ) -> tuple[Array, float, list[SafetyStatus], str]:
    """The target twist: the asked one capped, clamped at the workspace walls, the closing components
    of the pairs that close too fast taken out (then the walls again, and a uniform scale for what the
    projection left), then scaled by the singularity and joint slow-downs. Those come last and scale
    uniformly, so they see the clamped direction (a clamp can speed up a joint) and keep every wall and
    pair constraint (v_i <= allowed_i, allowed_i >= 0, holds for s·v_i with s in [0, 1]; so does
    a·V >= -b, b >= 0)."""
    reasons: list[SafetyStatus] = []

    def scaled(s: float, why: SafetyStatus) -> float:
        if s < 1.0:
            reasons.append(why)
        return s

    # the caps first, so that nothing downstream sees a huge (overflowing) twist
    scale = scaled(cap, SafetyStatus.SPEED_CAPPED)  # cap: speed_scale(V, the speed limits)
    target = scale * V
    v = stages.clamp_toward_walls(target[:3], kin.p, limits.workspace_min_m, limits.workspace_max_m,
                                  limits.horizon_s)
    if (v != target[:3]).any():
        reasons.append(SafetyStatus.WORKSPACE_LIMIT)
        target = np.concatenate([v, target[3:]])
    acted = ""
    clamped = SafetyStatus.WORKSPACE_LIMIT in reasons
    if crows is not None:
        projected, k = collision_stage.project(crows, target, limits.horizon_s)
        if k is not None:
            reasons.append(SafetyStatus.COLLISION_SLOWDOWN)
            acted = crows.describe(k)
            v = stages.clamp_toward_walls(projected[:3], kin.p, limits.workspace_min_m,
                                          limits.workspace_max_m, limits.horizon_s)
            target = np.concatenate([v, projected[3:]])
            u = collision_stage.uniform_scale(crows, target, limits.horizon_s)
            target = u * target
            scale *= u
        # a pair measured as far was out of reach of the asked twist; one the walls or the projection
        # turned may reach it (a scaled asked twist cannot)
        if (clamped or k is not None) and crows.certify(target, limits.horizon_s):
            u = collision_stage.uniform_scale(crows, target, limits.horizon_s)
            target, scale = u * target, scale * u
    s_rest = 1.0
    if kin.cond > limits.singularity_slow:  # the derivative costs a Jacobian: only where it matters
        s_rest *= scaled(stages.singularity_scale(kin.cond, kin.dcond(target), limits.singularity_slow,
                                                  limits.singularity_stop), SafetyStatus.SINGULARITY_SLOWDOWN)
    qd_target = kin.J_pinv @ target
    s_rest *= scaled(stages.joint_speed_scale(s_rest * qd_target, limits.qd_cap),
                     SafetyStatus.JOINT_SPEED_CAPPED)
    s_rest *= scaled(stages.bound_scale(kin.q, s_rest * qd_target, limits.q_lo_margin, limits.q_hi_margin,
                                        limits.horizon_s), SafetyStatus.JOINT_LIMIT)
    return s_rest * target, scale * s_rest, reasons, acted


def _violation(limits: SafetyLimits, V: Array, kin: _Kinematics, tau: float) -> str | None:
    """Which hard limit the output `V` breaks, if any (the joint limits without margin: the margin is
    the slow-down zone, the limit is what must never be predicted past)."""
    if stages.speed_scale(V, limits.max_linear_m_s, limits.max_angular_rad_s) < 1.0 - _TOL:
        return "speed cap"
    qd = kin.J_pinv @ V
    if stages.joint_speed_scale(qd, limits.qd_cap) < 1.0 - _TOL:
        return "joint speed cap"
    if stages.bound_scale(kin.q, qd, limits.q_lo, limits.q_hi, limits.horizon_s) < 1.0 - _TOL:
        return "joint limit within the prediction horizon"
    v_ok = stages.clamp_toward_walls(V[:3], kin.p, limits.workspace_min_m, limits.workspace_max_m, tau)
    if (np.abs(V[:3] - v_ok) > _ROUNDING_M_S).any():
        return "workspace wall within one tick"
    if kin.cond >= limits.singularity_stop and kin.dcond(V) > 0.0:
        return "motion toward a singularity"
    return None


def safety_step(limits: SafetyLimits, state: FilterState, V_B: object, robot_state: RobotState, now: float,
                jacobian: Jacobian = _DEFAULT_JACOBIAN, collision: CollisionModel | None = None,
                ) -> tuple[SafetyResult, FilterState]:
    """One filter tick; pure. Returns the result and the filter's next state. `collision`: the arm's
    collision model in its cell (its clearance is limits.clearance_m), None for no collision checks."""
    V = np.asarray(V_B, dtype=float) if isinstance(V_B, np.ndarray | list | tuple) else np.full(6, np.nan)
    if V.shape != (6,) or not np.isfinite(V).all():
        return _stop(state, SafetyStatus.INVALID_COMMAND, "commanded twist is not six finite numbers", now)
    if not math.isfinite(now) or (state.t_prev is not None and now < state.t_prev):
        return _stop(state, SafetyStatus.CLOCK_ERROR, f"time went backwards ({now} after {state.t_prev})",
                     now)
    if robot_state.stopped_by_safety:
        return _stop(state, SafetyStatus.ROBOT_NOT_READY, "the controller reports a protective or emergency "
                     "stop", now)
    kin = _kinematics(robot_state, jacobian)
    if kin is None:
        return _stop(state, SafetyStatus.INVALID_ROBOT_STATE,
                     "robot state has no finite q (6) and X_BE (4x4)", now)
    cap = stages.speed_scale(V, limits.max_linear_m_s, limits.max_angular_rad_s)
    V_capped = cap * V
    if kin.cond >= limits.singularity_stop and kin.dcond(V_capped) > 0.0:
        return _stop(state, SafetyStatus.SINGULARITY_HALT,
                     f"Jacobian condition number {kin.cond:.1f} >= {limits.singularity_stop:g} and the "
                     "command moves toward the singularity", now, kin.cond)
    crows = (collision_stage.rows(collision, kin.q, kin.J_pinv, (V_capped, state.V_prev), limits.horizon_s)
             if collision is not None else None)
    if crows is not None and (k := collision_stage.halt(crows, V_capped)) is not None:
        return _stop(state, SafetyStatus.COLLISION_AHEAD, crows.describe(k), now, kin.cond, crows.describe(k),
                     crows.D.names[k])
    dt = limits.period_s if state.t_prev is None else min(now - state.t_prev, limits.max_dt_s)
    target, scale, reasons, acted = _shape(limits, V, kin, cap, crows)
    out, jerk_met = stages.dynamics_step(
        state.V_prev, target, state.accel_prev, dt,
        (limits.max_linear_accel_m_s2, limits.max_angular_accel_rad_s2),
        (limits.max_linear_jerk_m_s3, limits.max_angular_jerk_rad_s3))
    if (np.abs(out - target) > 0.0).any():
        reasons.append(SafetyStatus.ACCEL_LIMITED)
    if not jerk_met:
        reasons.append(SafetyStatus.JERK_RELAXED)
    tick = max(dt, limits.period_s)
    broken = _violation(limits, out, kin, tick)
    if broken:
        return _stop(state, SafetyStatus.CANNOT_BRAKE, f"cannot brake in time: {broken}", now, kin.cond)
    if crows is not None and (k := collision_stage.violation(crows, out, tick)) is not None:
        return _stop(state, SafetyStatus.COLLISION_AHEAD, f"cannot brake before {crows.describe(k)}", now,
                     kin.cond, crows.describe(k), crows.D.names[k])
    accel = (out - state.V_prev) / dt if dt > 0 else state.accel_prev
    status = most_severe(reasons)
    return (SafetyResult(out, status, scale, False, tuple(reasons), "", kin.cond, acted),
            FilterState(out.copy(), accel, now))


class SafetyFilter:
    """Holds the FilterState between ticks; `apply` is `safety_step` on it."""

    def __init__(self, limits: SafetyLimits, jacobian: Jacobian = _DEFAULT_JACOBIAN,
                 collision: CollisionModel | None = None) -> None:
        self.limits = limits
        self.jacobian = jacobian
        self.collision = collision
        self.state = FilterState()
        if collision is not None:
            collision_stage.warm()

    def apply(self, V_B: object, robot_state: RobotState, now: float) -> SafetyResult:
        result, self.state = safety_step(self.limits, self.state, V_B, robot_state, now, self.jacobian,
                                         self.collision)
        return result

    def reset(self) -> None:
        """Forget the last output (call after any stop: the arm is at rest, ramps start from zero)."""
        self.state = FilterState()

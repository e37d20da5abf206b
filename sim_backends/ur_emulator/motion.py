"""Motion integration of the emulated arm: speedL / speedJ targets with acceleration limits, stops, and
the joint-space step that the safety checks look at. Plain numpy, no I/O."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

DLS_DAMPING = 1e-6  # λ² of the damped least-squares inverse (m²: 1 mm of damping near singularities)
PROGRAM_STOP_DECEL = 10.0  # rad/s², joint deceleration when the program stops (watchdog, stopScript)
PROTECTIVE_STOP_DECEL = 20.0  # rad/s², joint deceleration of a protective stop


def ramp(current: Array, target: Array, max_step: float) -> Array:
    """Move `current` toward `target` by at most `max_step` in Euclidean norm (a vector rate limit)."""
    delta = target - current
    n = float(np.linalg.norm(delta))
    if n <= max_step:
        return target.copy()
    return current + delta * (max_step / n)


def ramp_twist(current: Array, target: Array, accel: float, dt: float) -> Array:
    """speedl's ramp: linear part limited to `accel` m/s², angular part to `accel` rad/s² (UR's aRot
    defaults to a)."""
    return np.concatenate(
        [ramp(current[:3], target[:3], accel * dt), ramp(current[3:], target[3:], accel * dt)]
    )


def ramp_joints(current: Array, target: Array, accel: float, dt: float) -> Array:
    """speedj's ramp: the leading joint accelerates at `accel` rad/s², the others in proportion."""
    delta = target - current
    lead = float(np.max(np.abs(delta)))
    if lead <= accel * dt:
        return target.copy()
    return current + delta * (accel * dt / lead)


def dls_joint_velocity(J: Array, V: Array, damping: float = DLS_DAMPING) -> Array:
    """qd = Jᵀ (J Jᵀ + λ² I)⁻¹ V: joint velocity producing the TCP twist V (exact away from singularities)."""
    return J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), V)


@dataclass
class Motion:
    """What the arm is doing. `mode` is one of idle, speedl, speedj, stopl, stopj, halt."""

    mode: str = "idle"
    V_target: Array = field(default_factory=lambda: np.zeros(6))  # speedl target twist (base frame, TCP)
    qd_target: Array = field(default_factory=lambda: np.zeros(6))  # speedj target
    accel: float = 0.5
    V_cmd: Array = field(default_factory=lambda: np.zeros(6))  # ramped twist speedl is executing

    def speedl(self, V: Array, accel: float, V_now: Array) -> None:
        if self.mode not in ("speedl", "stopl"):
            self.V_cmd = V_now.copy()  # continue smoothly from whatever the arm does now
        self.mode, self.V_target, self.accel = "speedl", np.asarray(V, dtype=float), float(accel)

    def speedj(self, qd: Array, accel: float) -> None:
        self.mode, self.qd_target, self.accel = "speedj", np.asarray(qd, dtype=float), float(accel)

    def stop(self, decel: float, linear: bool, V_now: Array) -> None:
        """stopl (linear=True: ramp the TCP twist down) or stopj (ramp joint speeds down)."""
        if linear and self.mode not in ("speedl", "stopl"):
            self.V_cmd = V_now.copy()
        self.mode, self.accel = ("stopl" if linear else "stopj"), float(decel)

    def halt(self, decel: float) -> None:
        """Program or protective stop: joint-space deceleration, never overridden by a command."""
        if self.mode != "idle":
            self.mode, self.accel = "halt", float(decel)

    @property
    def stopping(self) -> bool:
        return self.mode in ("stopl", "stopj", "halt")

    def joint_velocity(self, J: Array, qd: Array, dt: float) -> Array:
        """Joint velocity for the next period; J is the geometric Jacobian at the current q."""
        if self.mode in ("speedl", "stopl"):
            target = self.V_target if self.mode == "speedl" else np.zeros(6)
            self.V_cmd = ramp_twist(self.V_cmd, target, self.accel, dt)
            if self.mode == "stopl" and not self.V_cmd.any():
                self.mode = "idle"
                return np.zeros(6)
            return dls_joint_velocity(J, self.V_cmd)
        if self.mode == "speedj":
            return ramp_joints(qd, self.qd_target, self.accel, dt)
        if self.mode in ("stopj", "halt"):
            out = ramp_joints(qd, np.zeros(6), self.accel, dt)
            if not out.any():
                self.mode = "idle"
            return out
        return np.zeros(6)

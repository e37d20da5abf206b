"""One UR arm's kinematics from its standard DH table, with a tool centre point (TCP) offset.

Frames: B the robot base (UR's base frame, as getActualTCPPose reports it), E the tool flange (the last DH
frame), P the TCP: X_BP = X_BE · X_EP, X_EP the controller's TCP offset. Twists are (v, ω) of the TCP
point, components in B — what speedL takes and getActualTCPSpeed reports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.servo.se3 import log_so3

Array = NDArray[np.float64]
Vec6 = tuple[float, float, float, float, float, float]
# every UR arm has the same twists: α = (π/2, 0, 0, π/2, −π/2, 0) (UR, "DH parameters for calculations
# of kinematics and dynamics"); only d1, a2, a3, d4, d5, d6 differ between models
UR_ALPHA: Vec6 = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)


@dataclass(frozen=True, eq=False)
class URModel:
    """A UR arm: `name` is ur_description's `ur_type` (ur5e, ur10, ...), `generation` the controller
    family that runs it (`cb3`: controller major 3, `e-series`: major 5), `dashboard_name` what the
    dashboard's `get robot model` answers (e.g. "UR5" for both ur5 and ur5e)."""

    name: str
    generation: str
    dashboard_name: str
    d: Vec6
    a: Vec6
    q_min: Vec6  # rad; ±inf for a joint without position limits (UR3 wrist 3)
    q_max: Vec6
    qd_max: Vec6  # rad/s, the datasheet's maximum joint speeds
    source: str  # where the figures come from
    alpha: Vec6 = UR_ALPHA
    X_EP: Array = field(default_factory=lambda: np.eye(4))  # TCP offset: the TCP's pose in the flange

    # ------------------------------------------------------------------ arrays
    @property
    def q_lo(self) -> Array:
        return np.asarray(self.q_min, dtype=float)

    @property
    def q_hi(self) -> Array:
        return np.asarray(self.q_max, dtype=float)

    @property
    def qd_cap(self) -> Array:
        return np.asarray(self.qd_max, dtype=float)

    @property
    def reach_m(self) -> float:
        """Distance from the shoulder axis to the flange at full stretch: |a2| + |a3| + d5 (an upper
        bound on the horizontal reach used for sanity checks)."""
        return abs(self.a[1]) + abs(self.a[2]) + abs(self.d[4])

    def with_tcp(self, X_EP: ArrayLike) -> URModel:
        """The same arm with TCP offset X_EP (4x4)."""
        X = np.asarray(X_EP, dtype=float)
        if X.shape != (4, 4) or not np.all(np.isfinite(X)):
            raise ValueError(f"TCP offset must be a finite 4x4 pose, got shape {X.shape}")
        return replace(self, X_EP=X.copy())

    # ------------------------------------------------------------------ kinematics
    def joint_frames(self, q: ArrayLike) -> Array:
        """Poses X_B0 (identity), X_B1, …, X_B6 of the DH link frames, stacked (7, 4, 4); X_B6 is the
        flange X_BE. The six DH transforms are built at once from vectors of cos/sin (the safety filter
        and the emulator call this every tick)."""
        q = np.asarray(q, dtype=float)
        d, a, ca, sa = self._dh_columns
        ct, st = np.cos(q), np.sin(q)
        A = np.zeros((6, 4, 4))
        A[:, 0, 0], A[:, 0, 1], A[:, 0, 2], A[:, 0, 3] = ct, -st * ca, st * sa, a * ct
        A[:, 1, 0], A[:, 1, 1], A[:, 1, 2], A[:, 1, 3] = st, ct * ca, -ct * sa, a * st
        A[:, 2, 1], A[:, 2, 2], A[:, 2, 3] = sa, ca, d
        A[:, 3, 3] = 1.0
        frames = np.empty((7, 4, 4))
        frames[0] = np.eye(4)
        for i in range(6):
            np.matmul(frames[i], A[i], out=frames[i + 1])
        return frames

    @cached_property
    def _dh_columns(self) -> tuple[Array, Array, Array, Array]:
        """(d, a, cos α, sin α) as arrays, once per model (the model is immutable)."""
        alpha = np.asarray(self.alpha, dtype=float)
        return np.asarray(self.d, dtype=float), np.asarray(self.a, dtype=float), np.cos(alpha), np.sin(alpha)

    def flange(self, q: ArrayLike) -> Array:
        """Flange pose X_BE."""
        return self.joint_frames(q)[-1]

    def fk(self, q: ArrayLike) -> Array:
        """TCP pose X_BP = X_BE · X_EP (the flange when the TCP offset is zero)."""
        return self.flange(q) @ self.X_EP

    def jacobian(self, q: ArrayLike) -> Array:
        """Geometric Jacobian (6x6) of the TCP point: [v; ω] in base-frame components = J @ qd; column i
        is (z_i × (p − o_i), z_i) with z_i, o_i the axis and origin of DH frame i."""
        frames = self.joint_frames(q)
        p = (frames[-1] @ self.X_EP)[:3, 3]
        z, r = frames[:6, :3, 2], p - frames[:6, :3, 3]  # (6, 3) each
        J = np.empty((6, 6))
        J[0] = z[:, 1] * r[:, 2] - z[:, 2] * r[:, 1]
        J[1] = z[:, 2] * r[:, 0] - z[:, 0] * r[:, 2]
        J[2] = z[:, 0] * r[:, 1] - z[:, 1] * r[:, 0]
        J[3:] = z.T
        return J

    def manipulability_condition(self, q: ArrayLike) -> float:
        """Condition number of the Jacobian (MoveIt Servo's singularity measure)."""
        return float(np.linalg.cond(self.jacobian(q)))

    def within_limits(self, q: ArrayLike) -> bool:
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.q_lo) and np.all(q <= self.q_hi))

    def ik(self, X_BP: ArrayLike, q_seed: ArrayLike, iterations: int = 300, tol: float = 1e-10,
           max_step_rad: float = 0.2) -> Array | None:
        """Numerical inverse kinematics of the TCP pose by damped least squares from a seed, the joint
        step limited to `max_step_rad` so that far seeds do not oscillate; None when it does not
        converge. Used to place the simulated arm and by calibration planning; servoing needs no IK."""
        X_target = np.asarray(X_BP, dtype=float)
        q = np.asarray(q_seed, dtype=float).copy()
        damping = 1e-6
        for _ in range(iterations):
            X = self.fk(q)
            err = np.concatenate([X_target[:3, 3] - X[:3, 3],
                                  X[:3, :3] @ log_so3(X[:3, :3].T @ X_target[:3, :3])])
            if float(np.linalg.norm(err)) < tol:
                return q
            J = self.jacobian(q)
            dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
            step = float(np.max(np.abs(dq)))
            q = q + (dq if step <= max_step_rad else dq * (max_step_rad / step))
        return None

"""One UR arm's kinematics from its standard DH table, with a tool centre point (TCP) offset.

Frames: B the robot base (UR's base frame, as getActualTCPPose reports it), E the tool flange (the last DH
frame), P the TCP: X_BP = X_BE · X_EP, X_EP the controller's TCP offset. Twists are (v, ω) of the TCP
point, components in B — what speedL takes and getActualTCPSpeed reports.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.servo.se3 import log_so3

Array = NDArray[np.float64]
Vec6 = tuple[float, float, float, float, float, float]
Vec3 = tuple[float, float, float]
Rows = tuple[Vec3, Vec3, Vec3]  # a rotation matrix by rows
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
    def controller_rate_hz(self) -> float:
        """The rate of the controller that runs this arm, and the most RTDE streams at: 125 Hz for CB3
        (controller major 3), 500 Hz for the e-Series and later (docs/facts/ur-rtde-facts.md)."""
        return 125.0 if self.generation == "cb3" else 500.0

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
    def _chain(self, q: ArrayLike) -> list[tuple[Rows, Vec3]]:
        """(R_Bi as three rows, o_Bi) of the DH frames 0 (the base) … 6 (the flange), on Python floats:
        twelve numbers a joint cost less than the numpy calls on 4x4 arrays (the safety filter computes
        the Jacobian once or twice a tick). X_B(i+1) = X_Bi · A_i with UR's standard DH transform
        A_i = Rz(θ_i) Tz(d_i) Tx(a_i) Rx(α_i) = [[cθ, −sθ cα, sθ sα, a cθ], [sθ, cθ cα, −cθ sα, a sθ],
        [0, sα, cα, d]]: a row r of R_Bi gives the row of R_B(i+1)
        (r0 cθ + r1 sθ, u cα + r2 sα, r2 cα − u sα) with u = r1 cθ − r0 sθ, and
        o_B(i+1) = o_Bi + a·(R_Bi (cθ, sθ, 0)) + d·(R_Bi e_z)."""
        angles = np.asarray(q, dtype=float).ravel().tolist()
        if len(angles) != 6:
            raise ValueError(f"q must have 6 joint angles, got {len(angles)}")
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
        o0 = o1 = o2 = 0.0
        chain: list[tuple[Rows, Vec3]] = [(((r00, r01, r02), (r10, r11, r12), (r20, r21, r22)), (o0, o1, o2))]
        for theta, d, a, ca, sa in zip(angles, self.d, self.a, *self._cos_sin_alpha, strict=True):
            finite = theta - theta == 0.0  # math.cos(±inf) raises; np.cos gave NaN, and so do we
            ct, st = (math.cos(theta), math.sin(theta)) if finite else (math.nan, math.nan)
            # the row update of the docstring, row by row (the origin first: it reads the old r_i2)
            n, u = r00 * ct + r01 * st, r01 * ct - r00 * st
            o0 += a * n + d * r02
            r00, r01, r02 = n, u * ca + r02 * sa, r02 * ca - u * sa
            n, u = r10 * ct + r11 * st, r11 * ct - r10 * st
            o1 += a * n + d * r12
            r10, r11, r12 = n, u * ca + r12 * sa, r12 * ca - u * sa
            n, u = r20 * ct + r21 * st, r21 * ct - r20 * st
            o2 += a * n + d * r22
            r20, r21, r22 = n, u * ca + r22 * sa, r22 * ca - u * sa
            chain.append((((r00, r01, r02), (r10, r11, r12), (r20, r21, r22)), (o0, o1, o2)))
        return chain

    @cached_property
    def _cos_sin_alpha(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(cos α_i, sin α_i), once per model (the model is immutable)."""
        return tuple(math.cos(a) for a in self.alpha), tuple(math.sin(a) for a in self.alpha)

    def joint_frames(self, q: ArrayLike) -> Array:
        """Poses X_B0 (identity), X_B1, …, X_B6 of the DH link frames, stacked (7, 4, 4); X_B6 is the
        flange X_BE."""
        return np.array([((*r0, o[0]), (*r1, o[1]), (*r2, o[2]), (0.0, 0.0, 0.0, 1.0))
                         for (r0, r1, r2), o in self._chain(q)])

    def flange(self, q: ArrayLike) -> Array:
        """Flange pose X_BE."""
        return self.joint_frames(q)[-1]

    def fk(self, q: ArrayLike) -> Array:
        """TCP pose X_BP = X_BE · X_EP (the flange when the TCP offset is zero)."""
        return self.flange(q) @ self.X_EP

    def jacobian(self, q: ArrayLike) -> Array:
        """Geometric Jacobian (6x6) of the TCP point: [v; ω] in base-frame components = J @ qd; column i
        is (z_i × (p − o_i), z_i) with z_i, o_i the axis and origin of DH frame i."""
        chain = self._chain(q)
        R6, o6 = chain[-1]
        t = np.asarray(self.X_EP, dtype=float)[:3, 3].tolist()  # the TCP in the flange frame
        p = [o6[k] + R6[k][0] * t[0] + R6[k][1] * t[1] + R6[k][2] * t[2] for k in range(3)]
        columns = []
        for R, o in chain[:6]:
            z0, z1, z2 = R[0][2], R[1][2], R[2][2]
            r0, r1, r2 = p[0] - o[0], p[1] - o[1], p[2] - o[2]
            columns.append((z1 * r2 - z2 * r1, z2 * r0 - z0 * r2, z0 * r1 - z1 * r0, z0, z1, z2))
        # column by column into a C-ordered J (np.fromiter on the flat floats: half np.array's cost)
        return np.fromiter(itertools.chain.from_iterable(columns), float, 36).reshape(6, 6).T.copy()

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

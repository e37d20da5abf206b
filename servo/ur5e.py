"""UR5e kinematics from Universal Robots' published DH table.

Frames: B is the robot base (UR's base frame, as getActualTCPPose reports it), E the tool flange
(TCP with zero TCP offset). Twists are (v, ω) of the TCP point, components in B — what speedL takes.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.servo.se3 import log_so3

Array = NDArray[np.float64]

# UR5e standard DH parameters (Universal Robots, "DH parameters for calculations of kinematics")
DH_D = np.array([0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996])
DH_A = np.array([0.0, -0.425, -0.3922, 0.0, 0.0, 0.0])
DH_ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])

# Joint position limits (rad): ±2π on every joint, the elbow restricted to ±π by the controller.
Q_MIN = np.array([-2 * np.pi, -2 * np.pi, -np.pi, -2 * np.pi, -2 * np.pi, -2 * np.pi])
Q_MAX = -Q_MIN
# Joint speed limits (rad/s): UR5e datasheet, 180 °/s on all joints.
QD_MAX = np.full(6, np.pi)


def _dh(theta: float, d: float, a: float, alpha: float) -> Array:
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def joint_frames(q: ArrayLike) -> list[Array]:
    """Poses X_B0 (identity), X_B1, …, X_B6 of the DH link frames; X_B6 is the flange X_BE."""
    q = np.asarray(q, dtype=float)
    frames = [np.eye(4)]
    for i in range(6):
        frames.append(frames[-1] @ _dh(q[i], DH_D[i], DH_A[i], DH_ALPHA[i]))
    return frames


def fk(q: ArrayLike) -> Array:
    """Flange pose X_BE for joint angles q (rad)."""
    return joint_frames(q)[-1]


def jacobian(q: ArrayLike) -> Array:
    """Geometric Jacobian (6x6): [v; ω] of the flange point, in base-frame components, = J @ qd."""
    frames = joint_frames(q)
    p_E = frames[-1][:3, 3]
    J = np.zeros((6, 6))
    for i in range(6):
        z = frames[i][:3, 2]
        J[:3, i] = np.cross(z, p_E - frames[i][:3, 3])
        J[3:, i] = z
    return J


def ik(X_BE: ArrayLike, q_seed: ArrayLike, iterations: int = 300, tol: float = 1e-10,
       max_step_rad: float = 0.2) -> Array | None:
    """Numerical inverse kinematics by damped least squares from a seed, with the joint step limited to
    `max_step_rad` so that far seeds do not oscillate; None when it does not converge.

    Used to place the simulated arm and by calibration planning; the daemon itself never needs IK.
    """
    X_BE = np.asarray(X_BE, dtype=float)
    q = np.asarray(q_seed, dtype=float).copy()
    damping = 1e-6
    for _ in range(iterations):
        X = fk(q)
        err = np.concatenate([X_BE[:3, 3] - X[:3, 3], X[:3, :3] @ log_so3(X[:3, :3].T @ X_BE[:3, :3])])
        if float(np.linalg.norm(err)) < tol:
            return q
        J = jacobian(q)
        dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
        step = float(np.max(np.abs(dq)))
        q = q + (dq if step <= max_step_rad else dq * (max_step_rad / step))
    return None


def manipulability_condition(q: ArrayLike) -> float:
    """Condition number of the Jacobian (MoveIt Servo's singularity measure)."""
    return float(np.linalg.cond(jacobian(q)))

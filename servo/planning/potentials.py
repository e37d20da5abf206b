"""Repulsive potentials and the parameterisation Jacobian of the planner.

002_26c9a03aa09f40ed.txt builds both barriers as v² · (−log b): v a bounded function null on the border
of the acceptable set, b → 0 at the limit (eqs. (12), (13)). We write them per coordinate and normalise
by the band width, so that their scale does not depend on the number of points or joints:

    d = distance to the wall, w = band width:  V(d) = ((w − d)/w)² · (−log(d/w))  for 0 < d < w, else 0

V is C¹ at d = w (value and slope 0 there) and → ∞ as d → 0. Unlike the paper, the wall (d = 0) sits a
margin inside the hard limit (image edge, joint limit), so that the margin is a guarantee of the plan.
The planner narrows an image band to the goal point's own distance from the wall where the goal view
lies inside it (servo/planning/planner.py `_goal_bands`): V_s then vanishes at the goal, Υ = 0 stays the
minimum of the total potential and the attraction alone ends the path there.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.servo.se3 import exp_so3, skew

Array = NDArray[np.float64]


def barrier(d: ArrayLike, width: ArrayLike) -> tuple[Array, Array]:
    """(V(d), dV/dd) of the normalised barrier, elementwise; `width` a number or one per element (a
    width ≤ 0 makes V zero wherever d > 0). d ≤ 0 gives V = inf (and slope −inf)."""
    d = np.asarray(d, dtype=float)
    w = np.broadcast_to(np.asarray(width, dtype=float), d.shape)
    V = np.zeros_like(d)
    dV = np.zeros_like(d)
    band = (d > 0) & (d < w)
    wb = w[band]
    x = d[band] / wb
    v = 1.0 - x
    V[band] = -(v**2) * np.log(x)
    dV[band] = (2.0 * v * np.log(x) - v**2 / x) / wb
    wall = d <= 0
    V[wall], dV[wall] = np.inf, -np.inf
    return V, dV


def image_distances(uv: ArrayLike, bounds: tuple[float, float, float, float]) -> Array:
    """(N, 4) distances of pixels (N, 2) to the walls u_m, u_M, v_m, v_M (positive inside)."""
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    u_m, u_M, v_m, v_M = bounds
    return np.stack([uv[:, 0] - u_m, u_M - uv[:, 0], uv[:, 1] - v_m, v_M - uv[:, 1]], axis=1)


# d(distance)/d(u, v) for the four walls, in the order of image_distances
_WALL_SIGNS = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


def visibility_gradient(uv: ArrayLike, bounds: tuple[float, float, float, float],
                        width: ArrayLike) -> tuple[float, Array]:
    """V_s and ∇_s V_s (2N,) of the visibility potential. 002 eq. (13), per point and wall; `width` is
    the band's, one number or (N, 4) in the order of image_distances."""
    d = image_distances(uv, bounds)
    V, dV = barrier(d, width)
    grad = np.einsum("nk,kc->nc", dV, _WALL_SIGNS)
    return float(np.sum(V)), grad.ravel()


def joint_gradient(q: ArrayLike, q_min: ArrayLike, q_max: ArrayLike, width: float) -> tuple[float, Array]:
    """V_q and ∇_q V_q of the joint-limit potential. 002 eq. (12), per joint, walls at q_min and q_max
    (already moved the margin inside the hard limits by the caller)."""
    q = np.asarray(q, dtype=float)
    V_lo, dV_lo = barrier(q - np.asarray(q_min, dtype=float), width)
    V_hi, dV_hi = barrier(np.asarray(q_max, dtype=float) - q, width)
    return float(np.sum(V_lo + V_hi)), dV_lo - dV_hi


def rotation_jacobian(theta_u: ArrayLike) -> Array:
    """ω = J(θu) d(θu)/dt for R = exp([θu]×) and ω the body angular velocity (Ṙ = R[ω]×): the right
    Jacobian of SO(3). It is the paper's L_w⁺ (002 §III-C, from Malis et al. [14]) written for our
    frames, where R = R_DC is the current camera in the desired one and ω is expressed in the camera."""
    r = np.asarray(theta_u, dtype=float)
    theta = float(np.linalg.norm(r))
    K = skew(r)
    if theta < 1e-8:
        return np.eye(3) - 0.5 * K + K @ K / 6.0
    return np.eye(3) - ((1 - np.cos(theta)) / theta**2) * K + ((theta - np.sin(theta)) / theta**3) * K @ K


def parameterisation_jacobian(upsilon: ArrayLike, d_star: float = 1.0) -> Array:
    """M with T_c = M Υ̇ for Υ = (t, θu) of X_DC (t scaled by 1/d* in the unknown-target version):
    M = diag(d* Rᵀ, L_w⁺). 002 §III-C (known target, d* = 1) and eq. (20)."""
    upsilon = np.asarray(upsilon, dtype=float)
    M = np.zeros((6, 6))
    M[:3, :3] = d_star * exp_so3(upsilon[3:]).T
    M[3:, 3:] = rotation_jacobian(upsilon[3:])
    return M

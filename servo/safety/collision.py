"""The safety filter's collision stage: every pair of the collision model (servo/collision/model.py) kept
at least `clearance_m` apart.

Each pair's distance d changes with the commanded twist V (B, speedL form) as ḋ = a·V, a = J⁺ᵀ g
(q̇ = J⁺V, ḋ = g·q̇). Over the prediction horizon τ the filter keeps d + ḋ·τ ≥ clearance: the speed at
which a pair may close is (d − clearance)/τ, zero at the clearance. That is the velocity damper of
Faverjon & Tournassoud (ICRA 1987, "A local based approach for path planning of manipulators with a high
number of degrees of freedom"; also Kanehiro et al., ICRA 2008): ḋ ≥ −ξ (d − d_s)/(d_i − d_s) with the
security distance d_s = clearance and ξ/(d_i − d_s) = 1/τ, the same first-order prediction the filter
makes for the joint limits and the workspace walls, so the braking it asks is within the accel limits
(τ ≥ max speed / max accel). MoveIt Servo instead scales the whole twist by exp(k (d − threshold)) below
`scene_collision_proximity_threshold` (k = −ln(0.001)/threshold), which also slows the motions that slide
along or leave the obstacle; here only the component that closes a pair is taken out (the twist is
projected onto a_k·V = −(d − clearance)/τ), what is left slides.

Motion that still closes a pair within HALT_FRACTION × clearance above the clearance is stopped
(collision-ahead, naming the pair), as MoveIt Servo halts at its hard stop: the damper has slowed the
approach to at most that gap/τ, so the arm brakes to rest before the clearance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vservo.servo.collision.model import CollisionModel, Distances

Array = NDArray[np.float64]
HALT_FRACTION = 0.5  # motion closing a pair nearer than (1 + this) × clearance is stopped
CLOSING_M_S = 1e-6  # a pair closing slower than this (rounding) is not closing
_TOL_M = 1e-9


@dataclass(slots=True)
class CollisionRows:
    """The model's pairs at this state: distances, and ḋ = A @ V for the commanded twist V."""

    D: Distances
    A: Array  # (P, 6)
    gap: Array  # d − clearance (m)
    clearance: float

    def closing(self, V: Array) -> Array:
        return self.A @ V

    def describe(self, k: int) -> str:
        return f"{self.D.describe(k)} (clearance {self.clearance * 1e3:g} mm)"


def rows(model: CollisionModel, q: Array, J_pinv: Array) -> CollisionRows:
    frames = model.frames(q)
    D = model.distances(q, frames)
    return CollisionRows(D, model.rates(D, frames) @ J_pinv, D.d - model.clearance_m, model.clearance_m)


def halt(r: CollisionRows, V: Array) -> int | None:
    """The pair that stops motion V: touching (any motion), or closed by V within the halt band."""
    if not V.any():
        return None
    touching = np.flatnonzero(r.D.d <= 0.0)
    if touching.size:
        return int(touching[np.argmin(r.D.d[touching])])
    rate = r.closing(V)
    near = np.flatnonzero((r.gap < HALT_FRACTION * r.clearance) & (rate < -CLOSING_M_S))
    return int(near[np.argmin(r.gap[near])]) if near.size else None


def allowed(r: CollisionRows, tau: float) -> Array:
    """The speed (m/s) at which each pair may close: (d − clearance)/τ, zero at or inside it."""
    return np.maximum(r.gap, 0.0) / tau


def project(r: CollisionRows, V: Array, tau: float) -> tuple[Array, int | None]:
    """V with the closing component of each pair that closes too fast taken out (the most violated
    first, one pass), and the pair that acted most (None when none did)."""
    b = allowed(r, tau)
    excess = -b - r.closing(V)  # > 0: closes faster than allowed
    order = np.flatnonzero(excess > 0.0)
    if not order.size:
        return V, None
    order = order[np.argsort(-excess[order])]
    out = V.copy()
    for k in order.tolist():
        a = r.A[k]
        aa = float(a @ a)
        short = -b[k] - float(a @ out)
        if aa > 0.0 and short > 0.0:
            out = out + (short / aa) * a
    return out, int(order[0])


def uniform_scale(r: CollisionRows, V: Array, tau: float) -> float:
    """The largest s in [0, 1] with every pair of s·V closing no faster than allowed."""
    rate = r.closing(V)
    b = allowed(r, tau)
    fast = rate < -b
    if not fast.any():
        return 1.0
    return float(max(0.0, np.min(b[fast] / -rate[fast])))


def violation(r: CollisionRows, V: Array, tick: float) -> int | None:
    """The pair V brings inside the clearance within one tick (the output the arm cannot brake in time)."""
    rate = r.closing(V)
    bad = np.flatnonzero((r.D.d + rate * tick < r.clearance - _TOL_M) & (rate < -CLOSING_M_S))
    return int(bad[np.argmin(r.gap[bad])]) if bad.size else None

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

from vservo.servo.collision.model import CollisionModel, Distances, Frames, Geometry, Index

Array = NDArray[np.float64]
HALT_FRACTION = 0.5  # motion closing a pair nearer than (1 + this) × clearance is stopped
CLOSING_M_S = 1e-6  # a pair closing slower than this (rounding) is not closing
_TOL_M = 1e-9
MARGIN_M = 1e-3  # pairs this much beyond any twist's reach are still measured (rounding of the bounds)


def _nonzero(mask: NDArray[np.bool_]) -> Index:
    """The indices where a 1-D mask is true (np.flatnonzero without its ravel and its checks)."""
    return mask.nonzero()[0]


@dataclass(slots=True)
class CollisionRows:
    """The pairs near enough to matter at this state: their distances, and ḋ = A @ V for the commanded
    twist V. The others (`far`) are farther from the clearance, by their bounding spheres (`lower`), than
    any of the twists checked so far can close them within the horizon (CollisionModel.reach)."""

    D: Distances
    A: Array  # (P, 6)
    gap: Array  # d − clearance (m)
    clearance: float
    model: CollisionModel
    q: Array
    L: Array  # the links' twist Jacobians in the TCP twist (CollisionModel.link_jacobians)
    frames: Frames
    geometry: Geometry
    lower: Array  # every pair's lower bound (m)
    spheres: Array  # the bounding spheres' Jacobians (CollisionModel.sphere_jacobians)
    far: Index  # indices of the pairs not in D

    def closing(self, V: Array) -> Array:
        return self.A @ V

    def describe(self, k: int) -> str:
        return f"{self.D.describe(k)} (clearance {self.clearance * 1e3:g} mm)"

    def reach(self, V: Array) -> Array:
        """Per pair, the fastest V can close it (m/s)."""
        return self.model.reach(self.spheres, V)

    def certify(self, V: Array, tau: float) -> bool:
        """Takes in the far pairs V could close to the clearance within the horizon; True when any."""
        k = self.far[self.lower[self.far] - self.clearance < self.reach(V)[self.far] * tau + MARGIN_M]
        if not k.size:
            return False
        self._add(k)
        return True

    def _add(self, which: Index) -> None:
        extra = self.model.distances(self.q, self.frames, self.geometry, which)
        rates = self.model.rates(extra, self.L)
        D = self.D
        self.D = Distances(np.concatenate([D.d, extra.d]), np.concatenate([D.c_A, extra.c_A]),
                           np.concatenate([D.c_B, extra.c_B]), np.concatenate([D.n, extra.n]),
                           D.names + extra.names, np.concatenate([D.index, extra.index]))
        self.A = np.concatenate([self.A, rates])
        self.gap = self.D.d - self.clearance
        self.far = np.setdiff1d(self.far, which)


def rows(model: CollisionModel, q: Array, J_pinv: Array, twists: tuple[Array, ...], tau: float,
         ) -> CollisionRows:
    """The pairs that the twists (the asked one, the last output) could bring within reach of the
    damper or the halt, with their distances and rates; the rest only bounded."""
    frames = model.frames(q)
    g = model.geometry(frames)
    L = model.link_jacobians(frames, J_pinv)
    spheres = model.sphere_jacobians(g, L)
    lower, reach = model.screen(g, spheres, np.array(twists))
    reach *= tau
    c = model.clearance_m
    near = lower - c < np.maximum(reach, HALT_FRACTION * c) + MARGIN_M
    which, far = _nonzero(near), _nonzero(~near)
    D = model.distances(q, frames, g, which)
    A = model.rates(D, L)
    return CollisionRows(D, A, D.d - c, c, model, q, L, frames, g, lower, spheres, far)


def halt(r: CollisionRows, V: Array) -> int | None:
    """The pair that stops motion V: touching (any motion), or closed by V within the halt band."""
    if not V.any():
        return None
    touching = _nonzero(r.D.d <= 0.0)
    if touching.size:
        return int(touching[np.argmin(r.D.d[touching])])
    rate = r.closing(V)
    near = _nonzero((r.gap < HALT_FRACTION * r.clearance) & (rate < -CLOSING_M_S))
    return int(near[np.argmin(r.gap[near])]) if near.size else None


def allowed(r: CollisionRows, tau: float) -> Array:
    """The speed (m/s) at which each pair may close: (d − clearance)/τ, zero at or inside it."""
    return np.maximum(r.gap, 0.0) / tau


def project(r: CollisionRows, V: Array, tau: float) -> tuple[Array, int | None]:
    """V with the closing component of each pair that closes too fast taken out (the most violated
    first, one pass), and the pair that acted most (None when none did)."""
    b = allowed(r, tau)
    excess = -b - r.closing(V)  # > 0: closes faster than allowed
    order = _nonzero(excess > 0.0)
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
    bad = _nonzero((r.D.d + rate * tick < r.clearance - _TOL_M) & (rate < -CLOSING_M_S))
    return int(bad[np.argmin(r.gap[bad])]) if bad.size else None

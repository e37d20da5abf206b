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

from vservo.servo.collision.compiled import kernel
from vservo.servo.collision.model import CollisionModel, Distances, Frames, Geometry, Index

Array = NDArray[np.float64]
HALT_FRACTION = 0.5  # motion closing a pair nearer than (1 + this) × clearance is stopped
CLOSING_M_S = 1e-6  # a pair closing slower than this (rounding) is not closing
_TOL_M = 1e-9
MARGIN_M = 1e-3  # pairs this much beyond any twist's reach are still measured (rounding of the bounds)


def _vector(V: Array) -> Array:
    """V as the one layout the kernels are compiled for (C-ordered float64)."""
    return np.ascontiguousarray(V, dtype=np.float64)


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
    far: Index  # indices of the pairs not in D

    def describe(self, k: int) -> str:
        return f"{self.D.describe(k)} (clearance {self.clearance * 1e3:g} mm)"

    def reach(self, V: Array) -> Array:
        """Per pair, the fastest V can close it (m/s)."""
        return self.model.reach(self.geometry, self.L, V)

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
    lower, reach = model.screen(g, L, np.array(twists))
    reach *= tau
    c = model.clearance_m
    near = lower - c < np.maximum(reach, HALT_FRACTION * c) + MARGIN_M
    which, far = _nonzero(near), _nonzero(~near)
    D = model.distances(q, frames, g, which)
    A = model.rates(D, L)
    return CollisionRows(D, A, D.d - c, c, model, q, L, frames, g, lower, far)


def halt(r: CollisionRows, V: Array) -> int | None:
    """The pair that stops motion V: touching (any motion), or closed by V within the halt band."""
    if not V.any():
        return None
    k = _halt(r.D.d, r.gap, r.A, _vector(V), float(HALT_FRACTION * r.clearance))
    return k if k >= 0 else None


def project(r: CollisionRows, V: Array, tau: float) -> tuple[Array, int | None]:
    """V with the closing component of each pair that closes too fast taken out (the most violated
    first, one pass), and the pair that acted most (None when none did)."""
    out = np.array(V, dtype=np.float64)  # a C-ordered copy
    k = _project(r.gap, r.A, out, float(tau))
    return (out, k) if k >= 0 else (V, None)


def uniform_scale(r: CollisionRows, V: Array, tau: float) -> float:
    """The largest s in [0, 1] with every pair of s·V closing no faster than allowed."""
    return float(_uniform_scale(r.gap, r.A, _vector(V), float(tau)))


def violation(r: CollisionRows, V: Array, tick: float) -> int | None:
    """The pair V brings inside the clearance within one tick (the output the arm cannot brake in time)."""
    k = _violation(r.D.d, r.gap, r.A, _vector(V), float(tick), float(r.clearance))
    return k if k >= 0 else None


def warm() -> None:
    """Every kernel of this stage run once, so that none compiles on a control tick."""
    d, A, V = np.ones(1), np.ones((1, 6)), np.zeros(6)
    _halt(d, d, A, V, 1.0)
    _project(d, A, V.copy(), 1.0)
    _uniform_scale(d, A, V, 1.0)
    _violation(d, d, A, V, 1.0, 1.0)


# ---------------------------------------------------------------- compiled, over the measured pairs
# (rows of gap = d − clearance and of A, ḋ = A @ V); a pair index, or −1 for none
@kernel
def _closing(A: Array, V: Array, k: int) -> float:
    return A[k, 0] * V[0] + A[k, 1] * V[1] + A[k, 2] * V[2] + A[k, 3] * V[3] + A[k, 4] * V[4] + A[k, 5] * V[5]


@kernel
def _halt(d: Array, gap: Array, A: Array, V: Array, band: float) -> int:
    """The nearest touching pair, else the nearest pair V closes within the band above the clearance."""
    best = -1
    for k in range(len(d)):
        if d[k] <= 0.0 and (best < 0 or d[k] < d[best]):
            best = k
    if best >= 0:
        return best
    for k in range(len(d)):
        if gap[k] < band and _closing(A, V, k) < -CLOSING_M_S and (best < 0 or gap[k] < gap[best]):
            best = k
    return best


@kernel
def _project(gap: Array, A: Array, out: Array, tau: float) -> int:
    """Projects `out` (in place) onto a_k·V ≥ −max(gap_k, 0)/τ for each pair that V breaks, the most
    broken first; the most broken pair."""
    P = len(gap)
    b, excess = np.empty(P), np.empty(P)
    for k in range(P):
        b[k] = max(gap[k], 0.0) / tau
        excess[k] = -b[k] - _closing(A, out, k)  # > 0: closes faster than allowed
    order = np.argsort(-excess, kind="mergesort")
    if P == 0 or not excess[order[0]] > 0.0:
        return -1
    for k in order:
        if not excess[k] > 0.0:
            break
        aa = A[k, 0] ** 2 + A[k, 1] ** 2 + A[k, 2] ** 2 + A[k, 3] ** 2 + A[k, 4] ** 2 + A[k, 5] ** 2
        short = -b[k] - _closing(A, out, k)
        if aa > 0.0 and short > 0.0:
            for j in range(6):
                out[j] += (short / aa) * A[k, j]
    return order[0]


@kernel
def _uniform_scale(gap: Array, A: Array, V: Array, tau: float) -> float:
    s = 1.0
    for k in range(len(gap)):
        rate, b = _closing(A, V, k), max(gap[k], 0.0) / tau
        if rate < -b:
            s = min(s, b / -rate)
    return max(0.0, s)


@kernel
def _violation(d: Array, gap: Array, A: Array, V: Array, tick: float, clearance: float) -> int:
    """The nearest pair V brings inside the clearance within one tick."""
    best = -1
    for k in range(len(d)):
        rate = _closing(A, V, k)
        inside = d[k] + rate * tick < clearance - _TOL_M and rate < -CLOSING_M_S
        if inside and (best < 0 or gap[k] < gap[best]):
            best = k
    return best

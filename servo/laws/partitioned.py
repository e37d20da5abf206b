"""Corke & Hutchinson's partitioned IBVS with the image-boundary potential (000_95bdf1f8cc59db75.txt,
Sec. V–VI): ω_z from the angle of the longest segment, T_z from σ = √area, the other four axes by IBVS on
the remaining error (eq. 10)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vservo.servo.features import (
    longest_segment,
    point_interaction_px,
    segment_angle,
    segment_length,
    sqrt_area,
    wrap_angle,
)
from vservo.servo.laws.base import Goal, LawOutput, Observation
from vservo.servo.laws.common import GainLaw
from vservo.servo.linalg import pinv_solve

Array = NDArray[np.float64]

XY_AXES = [0, 1, 3, 4]  # T_x, T_y, ω_x, ω_y: columns {1, 2, 4, 5} of J, eq. (9)
Z_AXES = [2, 5]  # T_z, ω_z: columns {3, 6}
_TWO_PI = 2 * np.pi


def boundary_force(margins_px: Array, eta: float, rho0: float) -> float:
    """Σ F over the points within ρ0 of the image edge, F = η (1/ρ − 1/ρ0) / ρ². 000 eqs. (12)–(14).
    A point on or beyond the edge counts as ρ = 0.5 px (the largest force the discrete image allows)."""
    rho = [max(m, 0.5) if m == m else m for m in np.asarray(margins_px, dtype=float).ravel().tolist()]
    return float(sum(eta * (1.0 / r - 1.0 / rho0) / (r * r) for r in rho if r <= rho0))


class PartitionedIBVS(GainLaw):
    """Partitioned IBVS. Gains are dimensionless rates (1/s): ω_z = γ_ωz (θ_ij − θ*_ij) (θ̇ = −ω_z in
    OpenCV's frame), and T_z = γ_Tz Z̄ (σ* − σ − F)/σ, i.e. the paper's γ_Tz of eq. (11) with the factor
    Z̄/σ that makes σ converge exponentially at rate γ_Tz whatever the target size and distance.
    With the potential, T_z is smoothed (μ, eq. 15) and clipped asymmetrically (eq. 16): the camera may
    approach at most at `approach_rate`·Z̄ and retreat at most at `retreat_rate`·Z̄ per second.

    Internal state (cleared by reset()): the segment pair, the previous θ error (so that an error near
    ±π keeps its sign instead of flipping with noise) and the smoothed T_z."""

    name = "partitioned"

    def __init__(self, gain: float = 0.5, gain_wz: float | None = None, gain_tz: float | None = None,
                 rotation_direction: str = "shortest", potential: bool = True, eta: float = 5e6,
                 rho0: float = 50.0, mu: float | None = None, approach_rate: float = 0.3,
                 retreat_rate: float = 2.0, pair_hysteresis: float = 1.05, rcond: float = 1e-3,
                 max_linear: float | None = None, max_angular: float | None = None) -> None:
        super().__init__(gain, max_linear, max_angular)
        wrap_angle(0.0, rotation_direction)  # validates the name
        self.name = "partitioned" if potential else "partitioned-nopotential"
        self.gain_wz = float(gain_wz if gain_wz is not None else gain)
        self.gain_tz = float(gain_tz if gain_tz is not None else gain)
        self.rotation_direction = rotation_direction
        self.potential = potential
        self.eta, self.rho0 = float(eta), float(rho0)
        self.mu = float(mu if mu is not None else (0.8 if potential else 0.0))
        self.approach_rate, self.retreat_rate = float(approach_rate), float(retreat_rate)
        self.pair_hysteresis = float(pair_hysteresis)
        self.rcond = float(rcond)
        self.reset()

    def reset(self) -> None:
        self.pair: tuple[int, int] | None = None
        self.prev_theta_error: float | None = None
        self.tz_smoothed = 0.0

    def _pair(self, uv: Array) -> tuple[int, int]:
        best = longest_segment(uv)
        current = segment_length(uv, self.pair) if self.pair is not None else 0.0
        if self.pair is None or segment_length(uv, best) > self.pair_hysteresis * current:
            self.pair = best
        return self.pair

    def _theta_error(self, uv: Array, uv_star: Array) -> float:
        pair = self._pair(uv)
        e = wrap_angle(segment_angle(uv, pair) - segment_angle(uv_star, pair), self.rotation_direction)
        if self.rotation_direction == "shortest" and self.prev_theta_error is not None:
            # continuity across the ±π fold: take the 2π-equivalent nearest the last error
            prev = self.prev_theta_error
            e = min((e - _TWO_PI, e, e + _TWO_PI), key=lambda c: abs(c - prev))  # the first of ties
        self.prev_theta_error = e
        return e

    def _tz(self, sigma: float, sigma_star: float, force: float, Z_mean: float) -> float:
        raw = self.gain_tz * Z_mean * (sigma_star - sigma - force) / max(sigma, 1e-9)
        if not self.potential:
            return raw  # eq. (11)
        self.tz_smoothed = self.mu * self.tz_smoothed + (1 - self.mu) * raw  # eq. (15)
        return min(max(self.tz_smoothed, -self.retreat_rate * Z_mean), self.approach_rate * Z_mean)

    def step(self, observation: Observation, goal: Goal) -> LawOutput:
        pv = self.views(observation, goal)
        theta_err = self._theta_error(pv.uv, pv.uv_star)
        sigma, sigma_star = sqrt_area(pv.uv), pv.goal.sqrt_area
        force = 0.0
        if self.potential:
            margins = observation.camera.border_margin(observation.points_px)
            force = boundary_force(margins, self.eta, self.rho0)
        Z_mean = float(np.add.reduce(pv.Z)) / pv.Z.shape[0]  # np.mean(Z)
        r_z = np.array([self._tz(sigma, sigma_star, force, Z_mean), self.gain_wz * theta_err])
        J = point_interaction_px(pv.xy, pv.Z, observation.camera)
        f_dot = -self.gain * (pv.uv - pv.uv_star).ravel()
        # eq. (10). Directions of J_xy below rcond·σ_max (the T_x/ω_y, T_y/ω_x ambiguity of a small,
        # distant target) are dropped: the residual's radial part under a large ω_z otherwise drives them
        # unstably (chaumette-conundrum with the full pseudo-inverse: 5 m of sideways drift).
        r_xy = pinv_solve(J[:, XY_AXES], f_dot - J[:, Z_AXES] @ r_z, self.rcond)[0]
        V = np.zeros(6)
        V[XY_AXES], V[Z_AXES] = r_xy, r_z
        return self.output(V, pv.error_px, theta_error=theta_err, sigma=sigma, sigma_star=sigma_star,
                           boundary_force=force)

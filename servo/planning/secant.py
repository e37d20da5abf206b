"""A secant estimate of the tracking law's model: the camera's intrinsics and the depth scale, from the
image displacements the camera's own motion makes.

The tracking law of 002_26c9a03aa09f40ed.txt (§VI, eq. (33)) feeds L̂⁺ ∂s*/∂t forward with L̂ built from
the estimated intrinsics Â and the depths Ẑ* = ρ* d̂* (eq. (21)). With Â and d̂* wrong the true image
moves by L L̂⁺ ∂s*/∂t, not by ∂s*/∂t, and only the proportional term −λ e catches up, with a lag
∝ image speed / λ.

L̂ is a function of five numbers: θ = (f_x, f_y, c_x, c_y, log a), the pixel interaction matrix of the
pinhole point (001_fe7eab1d737ac024.txt eqs. (2)–(3)) at pixels s with the intrinsics (f, c) and the
depths a·Ẑ. Over each window of `window` ticks the measured image displacement δs and the model's
prediction h(θ) = Σ L̂_θ(s̄_i, Ẑ_i) T_c,i Δt_i (s̄_i the midpoint of the tick's measured pixels) are
compared, and θ takes an extended-Kalman step: the residual weighted by the prior covariance of θ and
the pixel noise of the two measurements δs is made of (σ = NOISE_PX each). Starting from the law's own
Â and a = 1, θ is learned in the directions the camera's motion excites, a noisy window moves it by
its information only, and a window whose residual the noise cannot explain (an outlier corner, a twist
the safety filter held back) is not used at all (the gate). `rate` β ∈ [0, 1] scales each step (0: off,
the paper's L̂)."""

from __future__ import annotations

import math
import typing

import numpy as np
from numpy.typing import NDArray

from vservo.servo.features import point_interaction

Array = NDArray[np.float64]

NOISE_PX = 0.5  # σ of a measured corner (px), per coordinate: the pixel noise the filter expects
# prior σ of θ in units of the law's focal length f̂ (f_x, f_y, c_x, c_y) and of log a: a calibration
# 50 % off in the focal lengths or a principal point half a focal length away, d̂* a factor e off
PRIOR_SIGMA = np.array([0.5, 0.5, 0.5, 0.5, 1.0])
DRIFT_SIGMA_PER_S = np.array([1e-3, 1e-3, 1e-3, 1e-3, 1e-2])  # random walk of θ (same units) per √s
GATE_CHI2_PER_DOF = 9.0  # a window's normalised residual above this (per coordinate) is not used
_STEP = 1e-6  # finite-difference step of the Jacobian, in the units of PRIOR_SIGMA


def model_matrix(theta: Array, points_px: Array, depths: Array) -> Array:
    """(2N, 6) pixel interaction matrix of points (N, 2) at depths a·Ẑ (N,) with the intrinsics of θ."""
    fx, fy, cx, cy, log_a = (float(v) for v in theta)
    p = np.asarray(points_px, dtype=float)
    xy = np.column_stack([(p[:, 0] - cx) / fx, (p[:, 1] - cy) / fy])
    return point_interaction(xy, math.exp(log_a) * np.asarray(depths, dtype=float), (fx, fy))


class ModelEstimate:
    """θ of the tracking law's L̂ and its covariance; `rate` β ∈ [0, 1] (0: θ stays the law's own)."""

    def __init__(self, rate: float, window: int) -> None:
        self.rate, self.window = float(rate), int(window)
        self.theta: Array | None = None  # set from the law's camera by start()
        self.used = self.gated = 0  # windows that updated θ, and windows the gate refused
        self._open: list[tuple[Array, Array, Array, float]] = []  # (s, Ẑ, T_c, Δt) of the open window
        self._anchor: Array | None = None  # measured pixels at the start of the open window
        self._last: tuple[Array, float] | None = None  # the last observation (s, t)
        self._pending: tuple[Array, Array] | None = None  # (T_c, Ẑ) sent after it

    def start(self, fx: float, fy: float, cx: float, cy: float) -> None:
        """θ from the law's intrinsics and a = 1, with the prior covariance (a new run)."""
        self.theta = np.array([fx, fy, cx, cy, 0.0])
        self._scale = np.array([fx, fy, fx, fy, 1.0])  # θ's units: f̂ for the intrinsics, 1 for log a
        self.P = np.diag((PRIOR_SIGMA * self._scale) ** 2)
        # bounds: focal lengths 0.2–5 times the law's, the principal point within 5 f̂, a within e^±5
        self._low = np.array([0.2 * fx, 0.2 * fy, cx - 5 * fx, cy - 5 * fy, -5.0])
        self._high = np.array([5 * fx, 5 * fy, cx + 5 * fx, cy + 5 * fy, 5.0])
        self.used = self.gated = 0
        self.restart()

    def restart(self) -> None:
        """Drop the open window (a new plan, a jump of the clock); θ and its covariance are kept."""
        self._open, self._anchor, self._last, self._pending = [], None, None, None

    @property
    def active(self) -> bool:
        return self.rate > 0.0 and self.theta is not None

    def model(self, points_px: Array, depths: Array, fallback: Array) -> Array:
        """L̂_θ at the desired points, or `fallback` (the paper's L̂) while off."""
        theta = self.theta
        return model_matrix(theta, points_px, depths) if self.rate > 0.0 and theta is not None else fallback

    def observe(self, s: Array, t: float) -> None:
        """The measured pixels s (N, 2) at time t; the twist sent since the last observation moved the
        camera for the time between them. A full window updates θ; the next one starts here."""
        if not self.active:
            return
        s = np.asarray(s, dtype=float)
        if self._last is not None and self._pending is not None and t > self._last[1]:
            V, Z = self._pending
            self._open.append(((self._last[0] + s) / 2, Z, V, t - self._last[1]))
        self._pending = None
        self._last = (s.copy(), t)
        if self._anchor is not None and len(self._open) >= self.window:
            self._update(s.ravel() - self._anchor)
            self._anchor = None
        if self._anchor is None:
            self._anchor, self._open = s.ravel().copy(), []

    def commanded(self, V: Array, depths: Array) -> None:
        """The twist T_c sent after the last observation, and the depths Ẑ of the law's L̂ that tick."""
        if self.active:
            self._pending = (np.asarray(V, dtype=float).copy(), np.asarray(depths, dtype=float).copy())

    def _predict(self, theta: Array) -> Array:
        return typing.cast(Array, sum(model_matrix(theta, s, Z) @ V * dt for s, Z, V, dt in self._open))

    def _update(self, ds: Array) -> None:
        """One extended-Kalman step of θ on the window's displacement ds (2N,)."""
        theta, P = self.theta, self.P
        assert theta is not None  # only an active estimate updates
        h = self._predict(theta)
        H = np.column_stack([(self._predict(theta + e) - h) / e[k]
                             for k, e in enumerate(np.eye(5) * _STEP * self._scale)])
        R = 2.0 * NOISE_PX**2 * np.eye(ds.size)  # two measured endpoints per coordinate
        S = H @ P @ H.T + R
        nu = ds - h
        if float(nu @ np.linalg.solve(S, nu)) > GATE_CHI2_PER_DOF * ds.size:
            self.gated += 1
            return
        K = P @ H.T @ np.linalg.inv(S)
        self.theta = np.clip(theta + self.rate * (K @ nu), self._low, self._high)
        I_KH = np.eye(5) - self.rate * (K @ H)
        dt = sum(d for *_, d in self._open)
        drift = np.diag((DRIFT_SIGMA_PER_S * self._scale) ** 2 * dt)
        self.P = I_KH @ P @ I_KH.T + self.rate**2 * (K @ R @ K.T) + drift
        self.used += 1

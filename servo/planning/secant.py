"""A secant (Broyden) correction of the tracking law's interaction matrix.

The tracking law of 002_26c9a03aa09f40ed.txt (§VI, eq. (33)) feeds L̂⁺ ∂s*/∂t forward, with L̂ built from
the estimated intrinsics Â and the estimated d̂* (eq. (21)). With Â and d̂* wrong the true image moves by
L L̂⁺ ∂s*/∂t, not ∂s*/∂t, and only the proportional term −λ e catches up, with a lag ∝ speed / λ: on
mezouar-planar-large with 20 % intrinsics error and d̂* = 0.2 m the measured tracking error grows to ~100 px
at λ = 0.5 (the plan itself is within 2.4 px of an image path the true camera can make).

Here the law keeps an additive correction Δ of the model: over each window of `window` ticks, the measured
image displacement δs and the model's prediction ∫ (L̂ + Δ) T_c dt are compared, and Δ takes the rank-one
secant step  Δ ← Δ + β (δs − ∫(L̂ + Δ) T_c dt) rᵀ / rᵀr,  r = ∫ T_c dt  (Broyden's "good" update; β = 1
makes the newest displacement exact along r). Only the directions the camera moved in are learned. The
finite difference amplifies pixel noise by 1/(window·dt): a longer window trades noise for a later model."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


class SecantCorrection:
    """Δ (2N × 6) with L̂ + Δ the tracking law's model; `rate` β ∈ [0, 1] (0: Δ stays 0)."""

    def __init__(self, rate: float, window: int) -> None:
        self.rate, self.window = float(rate), int(window)
        self.reset()

    def reset(self) -> None:
        """Forget Δ and the open window (a new plan)."""
        self.delta: Array | None = None
        self._anchor: Array | None = None  # measured pixels (2N,) at the start of the window
        self._r = np.zeros(6)  # ∫ T_c dt over the window
        self._predicted = np.zeros(0)  # ∫ L̂ T_c dt over the window
        self._ticks = 0
        self._t = 0.0  # time of the last observation
        self._pending: tuple[Array, Array] | None = None  # (T_c, L̂ T_c) sent after it

    def model(self, L: Array) -> Array:
        """L̂ + Δ."""
        return L if self.delta is None else L + self.delta

    def observe(self, s: Array, t: float) -> None:
        """The measured pixels s (2N,) at time t: the twist sent since the last observation is integrated
        over the time between them; a full window updates Δ and the next window starts here."""
        if self.rate <= 0.0:
            return
        if self._pending is not None and self._anchor is not None and t > self._t:
            V, LV = self._pending
            self._r = self._r + V * (t - self._t)
            self._predicted = self._predicted + LV * (t - self._t)
            self._ticks += 1
        self._pending = None
        self._t = t
        if self._anchor is not None and self._ticks >= self.window:
            nr = float(self._r @ self._r)
            if nr > 1e-18:
                if self.delta is None:
                    self.delta = np.zeros((s.size, 6))
                miss = (s - self._anchor) - self._predicted - self.delta @ self._r
                self.delta += self.rate * np.outer(miss, self._r) / nr
            self._anchor = None
        if self._anchor is None:
            self._anchor, self._r, self._predicted, self._ticks = s.copy(), np.zeros(6), np.zeros_like(s), 0

    def commanded(self, V: Array, L: Array) -> None:
        """The twist T_c sent after the last observation, with L̂ (not Δ) of that tick."""
        if self.rate > 0.0:
            self._pending = (np.asarray(V, dtype=float).copy(), L @ V)

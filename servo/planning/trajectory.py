"""C² image trajectories (002_26c9a03aa09f40ed.txt §V): natural cubic splines through the planned
waypoints at a constant Δt = T (the timing law), s(t) = A_k t³ + B_k t² + C_k t + D_k on each interval
(eq. (32)), with ∂s*/∂t for the tracking law's feed-forward (§VI). Depths (Z or ρ d̂*) are splined the
same way."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline

from vservo.servo.planning.planner import Plan

Array = NDArray[np.float64]


class ImageTrajectory:
    """s*(t), ∂s*/∂t and Z*(t) of a plan; before 0 and after the end they hold the end values (zero
    velocity)."""

    def __init__(self, plan: Plan) -> None:
        K, N = plan.points_px.shape[:2]
        self.n_points = N
        self.duration = float(plan.t[-1])
        self.final = (plan.points_px[-1].copy(), plan.depths_m[-1].copy())
        self.first = (plan.points_px[0].copy(), plan.depths_m[0].copy())
        data = np.hstack([plan.points_px.reshape(K, 2 * N), plan.depths_m])
        self.T = float(plan.t[1] - plan.t[0]) if K > 1 else 1.0
        self.spline = CubicSpline(plan.t, data, bc_type="natural") if K > 1 else None
        # coefficients (4, K−1, 3N), highest power first: eq. (32) on each interval, local time
        self.c = self.spline.c if self.spline is not None else None

    def at(self, t: float) -> tuple[Array, Array, Array]:
        """(s* (N, 2), ∂s*/∂t (N, 2), Z* (N,)) at time t (s from the start of the plan)."""
        N = self.n_points
        if self.c is None or t >= self.duration:
            return self.final[0], np.zeros((N, 2)), self.final[1]
        if t <= 0:
            t = 0.0
        i = min(int(t / self.T), self.c.shape[1] - 1)  # constant Δt: the interval by division
        tau = t - i * self.T
        a, b, c, d = self.c[0, i], self.c[1, i], self.c[2, i], self.c[3, i]
        value = ((a * tau + b) * tau + c) * tau + d
        slope = (3 * a * tau + 2 * b) * tau + c
        return value[: 2 * N].reshape(N, 2), slope[: 2 * N].reshape(N, 2), value[2 * N:]

"""Cervera, del Pobil, Berry & Martinet's IBVS with 3-D features (001_fe7eab1d737ac024.txt): features
linear in the points, s_i = A p_i with L = [−A, A[p_i]×] (2D+depth, stereo disparity, 3-D points), and
the object pose in the frame F_p."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError
from vservo.servo.features import (
    depth2d_matrix,
    disparity_feature,
    disparity_matrix,
    linear_point_interaction,
    points_3d,
    pose_in_fp,
    stereo_pixels,
)
from vservo.servo.laws.base import Goal, LawOutput, Observation
from vservo.servo.laws.common import GainLaw
from vservo.servo.linalg import pinv_solve
from vservo.servo.se3 import adjoint, skew
from vservo.servo.stereo import X_LM, check_match, rectified_baseline

Array = NDArray[np.float64]


class LinearPointLaw(GainLaw):
    """V_C = −λ L⁺ (s − s*) with s_i = A p_i and L = [−A, A[p_i]×] at the current points
    (001 eqs. (5), (15), (16), (36)). Subclasses say what A is and how s is measured."""

    def matrix(self, camera: PinholeCamera) -> Array:
        raise NotImplementedError

    def feature(self, p_C: Array, camera: PinholeCamera) -> Array:
        """s (N, 3) of points p_C (N, 3); by default A p_i."""
        return p_C @ self.matrix(camera).T

    def parameters(self) -> tuple[float, ...]:
        """The law's numbers A and s depend on besides the camera (the goal cache's key for s*, A)."""
        return ()

    def step(self, observation: Observation, goal: Goal) -> LawOutput:
        pv = self.views(observation, goal)
        cam = observation.camera
        p = points_3d(pv.xy, pv.Z)
        # A and s* depend on the goal, the camera and the parameters only: computed once for them
        A = pv.goal.derived(("A", *self.parameters()), lambda: self.matrix(cam))
        s_star = pv.goal.derived(("s*", *self.parameters()),
                                 lambda: self.feature(points_3d(pv.xy_star, pv.Z_star), cam))
        e = (self.feature(p, cam) - s_star).ravel()
        L = linear_point_interaction(A, p)
        V = -self.gain * pinv_solve(L, e)[0]
        return self.output(V, pv.error_px, feature_error=float(np.linalg.norm(e)))


class Depth2D(LinearPointLaw):
    """s_i = (u_i Z_i, v_i Z_i, Z_i) = A p_i with A the intrinsic matrix. 001 eqs. (4)–(6)."""

    name = "depth2d"

    def matrix(self, camera: PinholeCamera) -> Array:
        return depth2d_matrix(camera)


class Points3D(LinearPointLaw):
    """s_i = p_i, A = I. 001 eqs. (16)–(20)."""

    name = "points3d"

    def matrix(self, camera: PinholeCamera) -> Array:
        return np.eye(3)


class Disparity(LinearPointLaw):
    """Stereo feature s_i = ((u_l + u_r), (v_l + v_r), 1)/(u_l − u_r) of a parallel rig with baseline b
    centred on C (001 eqs. (12)–(15)). With a real (rectified) pair in the observation the feature comes
    from the two measured views, b from their calibration, and the rig frame M sits midway between the
    cameras, so the twist is moved to the left camera C: V_C = Ad(X_CM) V_M. With a mono camera and depth
    the law renders the rig's two views from the measured points (a virtual rig centred on C)."""

    name = "disparity"

    def __init__(self, gain: float = 0.5, baseline_m: float = 0.118, max_linear: float | None = None,
                 max_angular: float | None = None) -> None:
        super().__init__(gain, max_linear, max_angular)
        if baseline_m <= 0:
            raise InputError(f"disparity: baseline_m must be positive, got {baseline_m}")
        self.baseline_m = float(baseline_m)

    def matrix(self, camera: PinholeCamera) -> Array:
        return disparity_matrix(camera, self.baseline_m)

    def parameters(self) -> tuple[float, ...]:
        return (self.baseline_m,)

    def feature(self, p_C: Array, camera: PinholeCamera) -> Array:
        return disparity_feature(*stereo_pixels(p_C, camera, self.baseline_m))

    def step(self, observation: Observation, goal: Goal) -> LawOutput:
        st = observation.stereo
        if st is None:
            return super().step(observation, goal)
        cam = observation.camera
        b = rectified_baseline(st.X_RL, cam, st.camera)
        check_match(observation.points_px, st, cam)  # eq. (12) divides by the disparity
        pv = self.views(observation, goal)
        A = disparity_matrix(cam, b)  # 001 eq. (14)
        s = disparity_feature(pv.uv, st.camera.undistort_pixels(st.points_px))  # eq. (12), measured
        half = np.array([b / 2.0, 0.0, 0.0])
        s_star = (points_3d(pv.xy_star, pv.Z_star) - half) @ A.T  # the goal's points in M, eq. (13)
        e = (s - s_star).ravel()
        L = linear_point_interaction(A, np.linalg.solve(A, s.T).T)  # eq. (15): p_i = A⁻¹ s_i
        V_M = -self.gain * pinv_solve(L, e)[0]
        V = adjoint(X_LM(b)) @ V_M
        return self.output(V, pv.error_px, feature_error=float(np.linalg.norm(e)), baseline_m=b)


class PoseFp(GainLaw):
    """Object pose in F_p (ᶜT_p = ᵈT_o), s* = 0; the three-step law of 001 Sec. 3.5:
    R(uθ) = ᵈR_oᵀ ᶜR_o (eq. 32), v = −λ(ᵈp_o − ᶜp_o − [ᶜp_o]× ᵈR_o uθ), ω = λ ᵈR_o uθ (eq. 31).
    The object origin then moves on a straight line in the camera frame (eq. 26)."""

    name = "pose"

    def step(self, observation: Observation, goal: Goal) -> LawOutput:
        X_CT, X_DT = observation.X_CT, goal.X_DT
        if X_CT is None or X_DT is None:
            raise InputError("pose law needs the target pose in the observation (X_CT) and the goal (X_DT)")
        s = pose_in_fp(X_CT, X_DT)  # eqs. (22)–(24)
        R_DT, p_CT, p_DT = X_DT[:3, :3], X_CT[:3, 3], X_DT[:3, 3]
        w = R_DT @ s[3:]
        V = -self.gain * np.concatenate([p_DT - p_CT - skew(p_CT) @ w, -w])
        err = self.pixel_error(observation, goal)
        return self.output(V, err, position_error_m=float(np.linalg.norm(s[:3])),
                           rotation_error_rad=float(np.linalg.norm(s[3:])))

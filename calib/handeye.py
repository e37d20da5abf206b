"""Hand-eye calibration from robot poses X_BE and images of a known target (docs/facts/calibration-notes.md,
"Hand-eye"). Eye-in-hand (`mount` "hand"): X_EC (camera in the flange frame) and X_BT (target in the
base frame), p_C = X_EC⁻¹ · X_BE⁻¹ · X_BT · p_T. Eye-to-hand (`mount` "fixed"): the same two unknown
rigid transforms with the roles swapped, X_BC (the fixed camera in the base) and X_EM (the target on the
flange), p_C = X_BC⁻¹ · X_BE · X_EM · p_M; the results keep the eye-in-hand slots (`X_EC` holds X_BC,
`X_BT` holds X_EM) and name them by `X_BC` and `X_EM`.

OpenCV's closed forms (Tsai, Park, Horaud, Andreff, Daniilidis) give seeds from per-view PnP poses;
the refinement then minimises reprojection error while modelling robot pose errors
(errors-in-variables): every measured pose gets a correction δᵢ, X_BE,true = X_BE,meas · exp(δᵢ),
with a Gaussian prior whose σ is the robot's spec. Trusting the robot poses instead makes the estimate
worse than the closed forms at 0.2 mm robot noise (calibration-notes).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import scipy.optimize
from numpy.typing import NDArray

from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError
from vservo.servo.se3 import (
    exp_se3,
    inv,
    log_so3,
    make_pose,
    pose_from_rotvec,
    pose_to_rotvec,
    transform_points,
)

Array = NDArray[np.float64]

SEED_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI, "park": cv2.CALIB_HAND_EYE_PARK, "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF, "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}


@dataclass
class HandEyeData:
    """n views of a rigid target with m known points p_T (m, 3)."""

    X_BE: Array  # (n, 4, 4) robot poses as measured
    uv: Array  # (n, m, 2) pixels; NaN where a point was not seen
    board: Array  # (m, 3)
    camera: PinholeCamera
    mount: str = "hand"  # "fixed": the camera on a stand, the target on the flange

    def __post_init__(self) -> None:
        if self.mount not in ("hand", "fixed"):
            raise InputError(f"hand-eye mount must be hand or fixed, got {self.mount!r}")
        self.X_BE = np.asarray(self.X_BE, float)
        self.X_EB = np.array([inv(X) for X in self.X_BE])

    @property
    def visible(self) -> NDArray[np.bool_]:
        return np.all(np.isfinite(self.uv), axis=2)


@dataclass
class NoiseModel:
    sigma_px: float = 0.2
    sigma_t_m: float = 2e-4  # robot translation noise per axis
    sigma_r_rad: float = 2e-4  # robot rotation noise per axis


@dataclass
class HandEyeResult:
    X_EC: Array
    X_BT: Array
    cov: Array  # (6, 6) of X_EC as (θu, t), from the Gauss–Newton information at the estimate
    residuals_px: Array  # (n, m, 2), NaN where not seen
    robot_corrections: Array  # (n, 6) δᵢ (v, ω)
    seeds: dict[str, dict] = field(default_factory=dict)  # closed forms: X_EC and reprojection RMS
    cov_target: Array | None = None  # (6, 6) of X_BT (a fixed camera's X_EM) as (θu, t)
    mount: str = "hand"

    @property
    def X_BC(self) -> Array:
        """A fixed camera's pose in the base (the X_EC slot)."""
        return self.X_EC

    @property
    def X_EM(self) -> Array:
        """A fixed camera's target on the flange (the X_BT slot)."""
        return self.X_BT

    @property
    def rms_px(self) -> float:
        r = self.residuals_px[np.all(np.isfinite(self.residuals_px), axis=2)]
        return float(np.sqrt(np.mean(np.sum(r * r, axis=1))))

    def std(self) -> dict[str, float]:
        s = np.sqrt(np.diag(self.cov))
        return dict(zip(("rx", "ry", "rz", "tx", "ty", "tz"), s.tolist(), strict=True))


def rotation_diversity_deg(X_BE: Array) -> float:
    """RMS rotation (°) of the relative motions R_iᵀR_j along their second principal direction: a
    hand-eye rotation is determined only by motions about at least two different axes."""
    n = len(X_BE)
    a = [log_so3(X_BE[i][:3, :3].T @ X_BE[j][:3, :3]) for i in range(n) for j in range(i + 1, n)]
    if len(a) < 2:
        return 0.0
    s = np.linalg.svd(np.array(a), compute_uv=False)
    return float(np.rad2deg(s[1] / np.sqrt(len(a))))


def check_rotation_diversity(X_BE: Array, min_deg: float = 3.0, min_poses: int = 6) -> float:
    if len(X_BE) < min_poses:
        raise InputError(f"hand-eye needs at least {min_poses} robot poses, got {len(X_BE)}")
    d = rotation_diversity_deg(X_BE)
    if d < min_deg:
        raise InputError(
            f"hand-eye motions lack rotation diversity: {d:.1f}° about a second axis "
            f"(need ≥ {min_deg:.0f}°); add poses tilted about two different axes")
    return d


def pnp(data: HandEyeData) -> list[Array]:
    """Per-view X_CT from the target points (IPPE for a planar target, then LM refinement)."""
    cam, out = data.camera, []
    dist = np.asarray(cam.dist, float)
    planar = np.linalg.svd(data.board - data.board.mean(0), compute_uv=False)[2] < 1e-9
    for uv, vis in zip(data.uv, data.visible, strict=True):
        obj, img = data.board[vis].astype(np.float64), uv[vis].astype(np.float64)
        if len(obj) < 4:
            raise InputError("a hand-eye view sees fewer than 4 target points")
        flag = cv2.SOLVEPNP_IPPE if planar else cv2.SOLVEPNP_ITERATIVE
        ok, rv, tv = cv2.solvePnP(obj, img, cam.K, dist, flags=flag)
        if not ok:
            raise InputError("PnP failed on a hand-eye view")
        rv, tv = cv2.solvePnPRefineLM(obj, img, cam.K, dist, rv, tv)
        out.append(pose_from_rotvec(tv.ravel(), rv.ravel()))
    return out


def average_pose(Xs: list[Array]) -> Array:
    """Chordal mean rotation (SVD projection of the mean matrix) and mean translation."""
    U, _, Vt = np.linalg.svd(np.mean([X[:3, :3] for X in Xs], axis=0))
    R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    return make_pose(R, np.mean([X[:3, 3] for X in Xs], axis=0))


def target_in_base(X_BE: Array, X_EC: Array, X_CT: list[Array]) -> Array:
    """X_BT from every view, averaged (a fixed camera's X_EM: X_BE is then X_EB and X_EC X_BC)."""
    return average_pose([Xb @ X_EC @ Xc for Xb, Xc in zip(X_BE, X_CT, strict=True)])


def closed_form_seeds(X_BE: Array, X_CT: list[Array]) -> dict[str, Array]:
    """X_EC from each of OpenCV's closed forms (its "cam2gripper" is X_EC, "gripper2base" X_BE). Given
    the inverse robot poses X_EB ("base2gripper"), the same forms return a fixed camera's X_BC
    ("cam2base"), as OpenCV's calibrateHandEye documents for eye-to-hand."""
    out = {}
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # a method that fails is skipped here
    try:
        for name, method in SEED_METHODS.items():
            try:
                R, t = cv2.calibrateHandEye([X[:3, :3] for X in X_BE], [X[:3, 3] for X in X_BE],
                                            [X[:3, :3] for X in X_CT], [X[:3, 3] for X in X_CT],
                                            method=method)
            except cv2.error:  # e.g. "Rotation normalization issue": that method has no answer here
                continue
            if np.all(np.isfinite(R)) and np.all(np.isfinite(t)):
                out[name] = make_pose(R, t.ravel())
    finally:
        cv2.utils.logging.setLogLevel(level)
    return out


def pack(X_EC: Array, X_BT: Array, deltas: Array) -> Array:
    return np.concatenate([*pose_to_rotvec(X_EC)[::-1], *pose_to_rotvec(X_BT)[::-1], deltas.ravel()])


def unpack(params: Array, n: int) -> tuple[Array, Array, Array]:
    X_EC = pose_from_rotvec(params[3:6], params[0:3])
    X_BT = pose_from_rotvec(params[9:12], params[6:9])
    return X_EC, X_BT, params[12:].reshape(n, 6)


def predict(data: HandEyeData, X_EC: Array, X_BT: Array, deltas: Array) -> Array:
    """Pixels (n, m, 2) of the target points, robot poses corrected by δᵢ (a fixed camera: X_EC is X_BC
    and X_BT is X_EM)."""
    if data.mount == "fixed":  # X_CM = X_BC⁻¹ · X_BE exp(δ) · X_EM
        X_CB = inv(X_EC)
        p_C = [transform_points(X_CB @ X_BE @ exp_se3(d) @ X_BT, data.board)
               for X_BE, d in zip(data.X_BE, deltas, strict=True)]
        return data.camera.project(np.vstack(p_C)).reshape(len(data.X_BE), -1, 2)
    X_ETs = data.X_EB @ X_BT
    X_CE = inv(X_EC)
    # X_CT = X_CE · (X_BE exp(δ))⁻¹ · X_BT = X_CE · exp(−δ) · X_EB · X_BT
    p_C = [transform_points(X_CE @ exp_se3(-d) @ X_ET, data.board)
           for X_ET, d in zip(X_ETs, deltas, strict=True)]
    return data.camera.project(np.vstack(p_C)).reshape(len(data.X_BE), -1, 2)


def residuals(params: Array, data: HandEyeData, noise: NoiseModel, model_robot: bool = True) -> Array:
    """Whitened residuals: reprojection / σ_px on the seen points, then the priors δᵢ / σ_robot."""
    n = len(data.X_BE)
    X_EC, X_BT, deltas = unpack(params, n)
    r = ((predict(data, X_EC, X_BT, deltas) - data.uv) / noise.sigma_px)[data.visible].ravel()
    if not model_robot:
        return r
    w = np.array([noise.sigma_t_m] * 3 + [noise.sigma_r_rad] * 3)
    return np.concatenate([r, (deltas / w).ravel()])


def grouped_jacobian(params: Array, data: HandEyeData, noise: NoiseModel, model_robot: bool = True) -> Array:
    """Forward-difference Jacobian of `residuals` in 19 evaluations instead of 13 + 6n: the 12 global
    parameters one by one, then δᵢ[k] for all views at once (view i's rows see only δᵢ); the prior rows
    are linear (1/σ on the diagonal)."""
    n = len(data.X_BE)
    counts = 2 * data.visible.sum(axis=1)
    n_img = int(counts.sum())
    p = params.size if model_robot else 12
    full = params if model_robot else np.concatenate([params, np.zeros(6 * n)])
    f0 = residuals(full, data, noise, model_robot)
    J = np.zeros((f0.size, p))
    h = 1e-7 * np.maximum(np.abs(full), 1e-2)
    for j in range(12):
        x = full.copy()
        x[j] += h[j]
        J[:, j] = (residuals(x, data, noise, model_robot) - f0) / h[j]
    if not model_robot:
        return J
    view_of_row = np.repeat(np.arange(n), counts)
    for k in range(6):
        x = full.copy()
        cols = 12 + 6 * np.arange(n) + k
        x[cols] += h[cols]
        d = (residuals(x, data, noise) - f0)[:n_img]
        J[np.arange(n_img), cols[view_of_row]] = d / h[cols][view_of_row]
    w = np.array([noise.sigma_t_m] * 3 + [noise.sigma_r_rad] * 3)
    J[n_img + np.arange(6 * n), 12 + np.arange(6 * n)] = 1.0 / np.tile(w, n)
    return J


def refine(data: HandEyeData, X_EC0: Array, X_BT0: Array, noise: NoiseModel,
           model_robot: bool = True) -> tuple[Array, Array, Array, Array]:
    """(X_EC, X_BT, δ (n, 6), covariance of all parameters) minimising the whitened residuals."""
    n = len(data.X_BE)
    x0 = pack(X_EC0, X_BT0, np.zeros((n, 6)))
    if not model_robot:
        x0 = x0[:12]

    def fun(p: Array) -> Array:
        return residuals(p if model_robot else np.concatenate([p, np.zeros(6 * n)]), data, noise, model_robot)

    sol = scipy.optimize.least_squares(fun, x0, jac=lambda p: grouped_jacobian(p, data, noise, model_robot),
                                       method="lm", x_scale="jac", xtol=1e-10, ftol=1e-10, gtol=1e-10)
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac)
    except np.linalg.LinAlgError:  # the views do not determine every parameter: the gate refuses it
        cov = np.full((sol.x.size, sol.x.size), np.inf)
    x = sol.x if model_robot else np.concatenate([sol.x, np.zeros(6 * n)])
    X_EC, X_BT, deltas = unpack(x, n)
    return X_EC, X_BT, deltas, cov


def calibrate_handeye(data: HandEyeData, noise: NoiseModel | None = None, model_robot: bool = True,
                      min_diversity_deg: float = 3.0) -> HandEyeResult:
    """Refuse weak motion sets, seed with the best closed form, refine with robot pose errors."""
    noise = noise or NoiseModel()
    check_rotation_diversity(data.X_BE, min_diversity_deg)
    X_CT = pnp(data)
    seeds = {}
    zero = np.zeros((len(data.X_BE), 6))
    robot = data.X_EB if data.mount == "fixed" else data.X_BE  # OpenCV's eye-to-hand: base2gripper
    for name, X_EC in closed_form_seeds(robot, X_CT).items():
        X_BT = target_in_base(robot, X_EC, X_CT)
        r = (predict(data, X_EC, X_BT, zero) - data.uv)[data.visible]
        seeds[name] = {"X_EC": X_EC, "X_BT": X_BT, "rms_px": float(np.sqrt(np.mean(np.sum(r * r, axis=1))))}
    if not seeds:
        raise InputError("every closed-form hand-eye method failed: not enough informative motions")
    best = min(seeds.values(), key=lambda s: s["rms_px"])
    X_EC, X_BT, deltas, cov = refine(data, best["X_EC"], best["X_BT"], noise, model_robot)
    res = predict(data, X_EC, X_BT, deltas) - data.uv
    return HandEyeResult(X_EC, X_BT, cov[:6, :6], res, deltas, seeds, cov[6:12, 6:12], data.mount)


def handeye_crb(data: HandEyeData, X_EC: Array, X_BT: Array, noise: NoiseModel) -> Array:
    """Cramér–Rao bound (6, 6) of X_EC as (θu, t) in the errors-in-variables model, at the true
    poses (data.X_BE exact, δ = 0): F = JᵀJ of the whitened residuals, bound = (F⁻¹)[:6, :6]."""
    n = len(data.X_BE)
    x = pack(X_EC, X_BT, np.zeros((n, 6)))
    h = 1e-7 * np.maximum(np.abs(x), 1e-2)
    cols = []
    for j in range(x.size):
        xp, xm = x.copy(), x.copy()
        xp[j] += h[j]
        xm[j] -= h[j]
        cols.append((residuals(xp, data, noise) - residuals(xm, data, noise)) / (2 * h[j]))
    J = np.stack(cols, axis=1)
    return np.linalg.inv(J.T @ J)[:6, :6]

"""Calibration figures: speed per method, efficiency against the Cramér–Rao bound, the Table III
reproduction (000_95bdf1f8cc59db75.txt) and hand-eye efficiency with and without modelling robot errors.

    .venv/bin/python bench/bench_calib.py [--trials 300] [--calibrations 20] [--handeye-trials 100]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vservo.calib.crb import crb, efficiency
from vservo.calib.dlt import calibrate_dlt
from vservo.calib.eigen import DIVISION, calibrate_eigen
from vservo.calib.handeye import HandEyeData, NoiseModel, calibrate_handeye, handeye_crb
from vservo.calib.handeye_sim import X_BT_TRUE, X_EC_TRUE, synthetic
from vservo.calib.lattice import Lattice, default_view, grid_points, observe
from vservo.calib.montecarlo import outlier_efficiency
from vservo.calib.nonlinear import DEFAULT_MODEL, calibrate_nonlinear
from vservo.calib.projection import pack, project
from vservo.calib.stereo import make_targets, table3_metrics, table3_rig
from vservo.servo.camera import PinholeCamera
from vservo.servo.se3 import exp_se3, inv, pose_to_rotvec

CAM = PinholeCamera(1400.0, 1402.0, 651.5, 501.5, 1280, 1024, (-0.17, 0.07, 1e-3, -5e-4, 0.0))
SIGMA = 0.2


def fmt(names, values) -> str:
    return "  ".join(f"{n} {v:.3f}" for n, v in zip(names, values, strict=True))


def speed() -> None:
    X = grid_points()
    uv, _ = observe(CAM, default_view(), X, SIGMA, np.random.default_rng(0))
    lat = Lattice(X, uv, 1280, 1024)
    print("speed, 405-point lattice (ms per calibration, median of 5):")
    methods = {"linear": calibrate_dlt, "eigen": calibrate_eigen, "nonlinear": calibrate_nonlinear}
    for name, f in methods.items():
        ts = []
        for _ in range(5):
            t = time.perf_counter()
            f(lat)
            ts.append(time.perf_counter() - t)
        print(f"  {name:10s} {1e3 * np.median(ts):7.1f}")


def efficiency_figures(M: int) -> None:
    X = grid_points((8, 8, 4))
    X_CW = default_view()
    rng = np.random.default_rng(1)
    n = DEFAULT_MODEL.n_intrinsics
    theta = pack(DEFAULT_MODEL, CAM, X_CW)
    uv0, _ = observe(CAM, X_CW, X)
    B = crb(DEFAULT_MODEL, theta, X, SIGMA)
    est = np.array([calibrate_nonlinear(Lattice(X, uv0 + SIGMA * rng.standard_normal(uv0.shape), 1280, 1024))
                    .theta for _ in range(M)])
    r, maha = efficiency(est[:, :n], theta[:n], B[:n, :n])
    print(f"efficiency, {len(X)} points, σ = {SIGMA} px, M = {M} "
          f"(±{100 / np.sqrt(2 * M):.0f} % sampling error):")
    print(f"  nonlinear / CRB: {fmt(DEFAULT_MODEL.intrinsic_names, r)}; Mahalanobis²/p {maha:.3f}")
    cam = PinholeCamera(CAM.fx, CAM.fy, CAM.cx, CAM.cy, 1280, 1024)
    th = pack(DIVISION, cam, X_CW, -8.7e-8)
    uvd = project(DIVISION, th, X)
    Bd = crb(DIVISION, th, X, SIGMA)
    est = np.array([calibrate_eigen(Lattice(X, uvd + SIGMA * rng.standard_normal(uvd.shape), 1280, 1024))
                    .theta for _ in range(M)])
    r, _ = efficiency(est[:, :5], th[:5], Bd[:5, :5])
    print(f"  eigen / CRB (division-model data): {fmt(DIVISION.intrinsic_names, r)}")
    ours, theirs = outlier_efficiency(CAM, X_CW, X, SIGMA, 0.02, M, rng)
    names = DEFAULT_MODEL.intrinsic_names
    print(f"  2 % outliers, robust / CRB: {fmt(names, ours)}")
    print(f"  2 % outliers, cv2 / CRB:    {fmt(names, theirs)}")


def table3(calibrations: int) -> None:
    rig = table3_rig()
    X = grid_points()
    rng = np.random.default_rng(3)
    targets = make_targets(rng)
    methods = {"linear": calibrate_dlt, "eigen": calibrate_eigen, "nonlinear": calibrate_nonlinear}
    rows = {m: [] for m in methods}
    noisy = {m: [] for m in methods}
    for _ in range(calibrations):
        lats = [Lattice(X, observe(c, x, X, SIGMA, rng)[0], 1280, 1024)
                for c, x in zip(rig.cameras, rig.X_CW, strict=True)]
        for m, f in methods.items():
            cal = tuple(f(lat) for lat in lats)
            rows[m].append(table3_metrics(rig, cal, targets))
            noisy[m].extend(table3_metrics(rig, cal, targets, SIGMA, rng) for _ in range(10))
    print(f"Table III on a synthetic stereo pair ({calibrations} calibrations; µm, δN ×1e-4):")
    for label, data in (("calibration only", rows), ("with 0.2 px measurement noise", noisy)):
        print(f"  {label}:")
        print("    " + " ".join(f"{k:>9s}" for k in ("", "δX", "δY", "δZ", "δD", "δN", "δL")))
        for m, v in data.items():
            mean = {k: np.mean([r[k] for r in v]) for k in v[0]}
            vals = [1e6 * mean[k] for k in ("dX", "dY", "dZ", "dD")] + [1e4 * mean["dN"], 1e6 * mean["dL"]]
            print(f"    {m:>9s} " + " ".join(f"{x:9.2f}" for x in vals))
    print("  paper (µm): linear δD 82.62 δL 53.12; nonlinear 27.43 / 11.62; proposed 28.07 / 10.97")


def handeye(M: int) -> None:
    noise = NoiseModel(SIGMA, 2e-4, 2e-4)
    _, exact = synthetic(15, np.random.default_rng(1), noise)
    B = handeye_crb(exact, X_EC_TRUE, X_BT_TRUE, noise)
    truth = np.concatenate(pose_to_rotvec(X_EC_TRUE)[::-1])
    rng = np.random.default_rng(5)
    w = np.array([noise.sigma_t_m] * 3 + [noise.sigma_r_rad] * 3)
    errs: dict[str, list] = {"errors-in-variables": [], "trusting the robot": [], "best closed form": []}
    t = time.perf_counter()
    for _ in range(M):
        X_meas = np.array([Xb @ inv(exp_se3(w * rng.standard_normal(6))) for Xb in exact.X_BE])
        uv = exact.uv + SIGMA * rng.standard_normal(exact.uv.shape)
        d = HandEyeData(X_meas, uv, exact.board, exact.camera)
        r = calibrate_handeye(d, noise)
        errs["errors-in-variables"].append(np.concatenate(pose_to_rotvec(r.X_EC)[::-1]) - truth)
        r2 = calibrate_handeye(d, noise, model_robot=False)
        errs["trusting the robot"].append(np.concatenate(pose_to_rotvec(r2.X_EC)[::-1]) - truth)
        best = min(r.seeds.values(), key=lambda s: s["rms_px"])
        errs["best closed form"].append(np.concatenate(pose_to_rotvec(best["X_EC"])[::-1]) - truth)
    dt = (time.perf_counter() - t) / M
    print(f"hand-eye, 15 poses, σ = {SIGMA} px, robot 0.2 mm / 0.2 mrad per axis, M = {M} "
          f"({dt:.2f} s per trial):")
    for k, v in errs.items():
        ratio = np.sqrt(np.mean(np.square(v), axis=0) / np.diag(B))
        print(f"  {k:22s} / CRB: {fmt(('rx', 'ry', 'rz', 'tx', 'ty', 'tz'), ratio)}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=300)
    p.add_argument("--calibrations", type=int, default=20)
    p.add_argument("--handeye-trials", type=int, default=100)
    a = p.parse_args()
    speed()
    efficiency_figures(a.trials)
    table3(a.calibrations)
    handeye(a.handeye_trials)


if __name__ == "__main__":
    main()

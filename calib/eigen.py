"""Linear calibration with lens distortion and no initial guess, the source's "Proposed" column
(000_95bdf1f8cc59db75.txt, Table III and conclusion; Shih, Hung & Lin 1993 [10]; Nelson 1976 [7]).

Division model about a distortion centre c, u_u − c = (u_d − c)/(1 + λ r_d²). Writing the undistorted
point homogeneously as (a, b, 1 + λ r²) with (a, b) = u_d − c, the cross product with P X gives two
equations per point that are linear in p = vec(P) for fixed λ:  (A + λ B) p = 0  (calibration-notes,
"Linear with distortion"). The candidates for λ are the finite real eigenvalues of
(AᵀA) p = −λ (AᵀB) p; the one with the smallest σ_min(A + λB) is polished by Newton steps on
σ_min²(A + λB) using eigenvalue derivatives (Nelson). c is then re-centred on the recovered principal
point and the whole linear solve repeated.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from vservo.calib.dlt import camera_from_K, check_non_coplanar, decompose, homogeneous, normalising_transform
from vservo.calib.lattice import Lattice
from vservo.calib.projection import Model, division_undistort, pack
from vservo.calib.result import IntrinsicsResult, make_result
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError

Array = NDArray[np.float64]

DIVISION = Model("division")


def system(Xn: Array, ad: Array) -> tuple[Array, Array]:
    """A and B (2N, 12) for normalised world points Xn and centred, scaled distorted pixels ad."""
    Xh = homogeneous(Xn)
    z = np.zeros_like(Xh)
    a, b = ad[:, :1], ad[:, 1:2]
    r2 = a**2 + b**2
    # b (p3·X) − (1 + λr²)(p2·X) = 0 ;  (1 + λr²)(p1·X) − a (p3·X) = 0
    A = np.vstack([np.hstack([z, -Xh, b * Xh]), np.hstack([Xh, z, -a * Xh])])
    B = np.vstack([np.hstack([z, -r2 * Xh, z]), np.hstack([r2 * Xh, z, z])])
    return A, B


class Pencil:
    """M(λ) = (A + λB)ᵀ(A + λB) = AᵀA + λ(AᵀB + BᵀA) + λ²BᵀB, kept as 12×12 blocks."""

    def __init__(self, A: Array, B: Array) -> None:
        self.AtA, self.AtB, self.BtB = A.T @ A, A.T @ B, B.T @ B
        self.S = self.AtB + self.AtB.T

    def M(self, lam: float) -> Array:
        return self.AtA + lam * self.S + lam**2 * self.BtB

    def smallest(self, lam: float) -> tuple[float, Array]:
        """σ_min²(A + λB) and its right singular vector."""
        mu, V = np.linalg.eigh(self.M(lam))
        return float(mu[0]), V[:, 0]

    def candidates(self) -> Array:
        """Finite real λ of (AᵀA) p = −λ (AᵀB) p."""
        w = scipy.linalg.eig(self.AtA, -self.AtB, right=False)
        finite = np.isfinite(w) & (np.abs(w.imag) <= 1e-9 * np.maximum(1.0, np.abs(w.real)))
        return np.unique(w.real[finite])

    def derivatives(self, lam: float) -> tuple[float, float]:
        """μ'(λ) = vᵀM'v and μ''(λ) = vᵀM''v + 2 Σₖ (vₖᵀM'v)² / (μ − μₖ) for μ = λ_min(M(λ))
        (Nelson's eigenvector derivatives)."""
        mu, V = np.linalg.eigh(self.M(lam))
        v = V[:, 0]
        dM = self.S + 2 * lam * self.BtB
        c = V[:, 1:].T @ dM @ v
        return float(v @ dM @ v), float(2 * v @ self.BtB @ v + 2 * np.sum(c**2 / (mu[0] - mu[1:])))

    def newton(self, lam: float, steps: int = 8) -> float:
        """Minimise μ(λ) by Newton steps from a candidate λ."""
        for _ in range(steps):
            d1, d2 = self.derivatives(lam)
            if d2 <= 0:
                break
            step = d1 / d2
            lam -= step
            if abs(step) <= 1e-15 * max(1.0, abs(lam)):
                break
        return lam


def solve_once(X_W: Array, uv_d: Array, c: Array) -> tuple[Array, float]:
    """P (3, 4) of the undistorted camera and λ (per px²) for distortion centre c."""
    Tw = normalising_transform(X_W)
    Xn = (homogeneous(X_W) @ Tw.T)[:, :3]
    ad = uv_d - c
    s = np.sqrt(2.0) / np.sqrt(np.mean(np.sum(ad**2, axis=1)))  # scale only: the model is radial about c
    pencil = Pencil(*system(Xn, s * ad))
    cands = pencil.candidates()
    if cands.size == 0:
        raise InputError("the linear distortion solve found no real eigenvalue: check the lattice file")
    best = min(cands, key=lambda lam: pencil.smallest(lam)[0])
    lam_n = pencil.newton(float(best))
    _, p = pencil.smallest(lam_n)
    Tsc = np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])
    P = np.linalg.inv(Tsc) @ p.reshape(3, 4) @ Tw
    return P, lam_n * s**2  # λ' r'² = λ r² with r' = s r


def calibrate_eigen(lattice: Lattice, max_iterations: int = 60, tol_px: float = 1e-8) -> IntrinsicsResult:
    """The linear method with distortion: no initial guess (the first centre is the image centre;
    re-centring stops when the principal point moves less than tol_px)."""
    check_non_coplanar(lattice.X_W)
    c = np.array([(lattice.width - 1) / 2.0, (lattice.height - 1) / 2.0])
    iterations = 0
    while iterations < max_iterations:
        iterations += 1
        P, lam = solve_once(lattice.X_W, lattice.uv, c)
        K, X_CW = decompose(P)
        c_new = K[:2, 2].copy()
        moved = float(np.linalg.norm(c_new - c))
        c = c_new
        if moved < tol_px:
            break
    theta = pack(DIVISION, camera_from_K(K, lattice.width, lattice.height), X_CW, lam)
    return make_result("eigen", DIVISION, theta, lattice, skew=float(K[0, 1]), iterations=iterations)


def division_as_opencv(camera: PinholeCamera, lam: float, samples: int = 40) -> tuple[float, ...]:
    """OpenCV (k1, k2, 0, 0, k3) fitted by least squares to the division model over the image, so a
    daemon that knows only OpenCV's model can use the eigen method's result."""
    u, v = np.meshgrid(np.linspace(0, camera.width - 1, samples), np.linspace(0, camera.height - 1, samples))
    uv_d = np.stack([u.ravel(), v.ravel()], axis=1)
    uv_u = division_undistort(uv_d, (camera.cx, camera.cy), lam)
    xu = (uv_u - [camera.cx, camera.cy]) / [camera.fx, camera.fy]
    xd = (uv_d - [camera.cx, camera.cy]) / [camera.fx, camera.fy]
    r2 = np.sum(xu**2, axis=1)
    # x_d = x_u (1 + k1 r² + k2 r⁴ + k3 r⁶): linear in k
    G = np.stack([(xu * (r2**k)[:, None]).ravel() for k in (1, 2, 3)], axis=1)
    k, *_ = np.linalg.lstsq(G, (xd - xu).ravel(), rcond=None)
    return (float(k[0]), float(k[1]), 0.0, 0.0, float(k[2]))

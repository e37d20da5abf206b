"""The collision model's compiled kernels over all its shapes and pairs at one configuration (the tables
they read are CollisionModel's; the maths is in servo/collision/model.py's docstring).

Frames: X (8, 3, 4) holds [R_Bi | o_Bi] of DH frames 0..6 and the base frame again as frame 7 (for the
obstacles); L (8, 6, 6) the links' twist Jacobians, link i's twist (v_i, ω_i) = L[i] @ u with v_i the
velocity of the link's point at B's origin (m/s, rad/s).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from vservo.servo.collision import distance as dist
from vservo.servo.collision.compiled import kernel

Array = NDArray[np.float64]
Ints = NDArray[np.intp]
# pair kinds, the order the model groups its pairs in (the second shape is the plane or the box)
CAPSULE_CAPSULE, CAPSULE_PLANE, CAPSULE_BOX, BOX_PLANE, BOX_BOX = range(5)


@kernel
def place(X: Array, pt_link: Ints, pt_loc: Array, box_link: Ints, box_R: Array, points: Array,
          axes: Array) -> None:
    """points[p] = X[pt_link[p]] @ pt_loc[p] (homogeneous local points: the capsules' ends, then the
    bounding spheres' centres) and axes[b] = R[box_link[b]] @ box_R[b] (the boxes' axes in B)."""
    for p in range(len(pt_link)):
        F, h = X[pt_link[p]], pt_loc[p]
        for i in range(3):
            points[p, i] = F[i, 0] * h[0] + F[i, 1] * h[1] + F[i, 2] * h[2] + F[i, 3] * h[3]
    for b in range(len(box_link)):
        F = X[box_link[b]]
        for i in range(3):
            for j in range(3):
                axes[b, i, j] = F[i, 0] * box_R[b, 0, j] + F[i, 1] * box_R[b, 1, j] + F[i, 2] * box_R[b, 2, j]


@kernel
def link_jacobians(cols: Array, rows: Array, L: Array) -> None:
    """L[i] = Σ_{j<i} cols[j] ⊗ rows[j] for the links 1..6 (link i moves with joints 0..i−1; cols[j] is
    joint j's twist column (o × z, z), rows[j] row j of what maps u to q̇: I or J⁺); L[0] (the base)
    and L[7] (the cell's frame) zero."""
    L[0] = 0.0
    L[7] = 0.0
    for i in range(1, 7):
        for r in range(6):
            for c in range(6):
                L[i, r, c] = L[i - 1, r, c] + cols[i - 1, r] * rows[i - 1, c]


@kernel
def screen(centres: Array, L: Array, U: Array, link: Ints, sph_r: Array, A: Ints, B: Ints,
           plane_normal: Array, is_plane: NDArray[np.bool_], r_A: Array, r_AB: Array, lower: Array,
           reach: Array) -> None:
    """Per pair: its distance's lower bound from the shapes' bounding spheres (centres (S, 3), radii
    sph_r; exact against a plane: the sphere's height over it) into `lower` (when it has one row per
    pair), and into `reach` the fastest any twist u of U (T, 6) closes it (m/s): the relative speed of
    the two spheres' centres plus each one's turn rate times its radius. That is a convex function of u,
    so it bounds every twist between those of U too."""
    S, T = len(centres), len(U)
    vel, spin = np.empty((T, S, 3)), np.empty((T, S))
    w = np.empty(6)
    for s in range(S):
        Ls, c = L[link[s]], centres[s]
        for t in range(T):
            for r in range(6):
                w[r] = (Ls[r, 0] * U[t, 0] + Ls[r, 1] * U[t, 1] + Ls[r, 2] * U[t, 2] + Ls[r, 3] * U[t, 3]
                        + Ls[r, 4] * U[t, 4] + Ls[r, 5] * U[t, 5])
            # the centre's velocity v + ω × c
            vel[t, s, 0] = w[0] + w[4] * c[2] - w[5] * c[1]
            vel[t, s, 1] = w[1] + w[5] * c[0] - w[3] * c[2]
            vel[t, s, 2] = w[2] + w[3] * c[1] - w[4] * c[0]
            spin[t, s] = math.sqrt(w[3] * w[3] + w[4] * w[4] + w[5] * w[5]) * sph_r[s]
    with_lower = len(lower) == len(A)
    for k in range(len(A)):
        a, b = A[k], B[k]
        if with_lower:
            ca, cb, n = centres[a], centres[b], plane_normal[k]
            g0, g1, g2 = ca[0] - cb[0], ca[1] - cb[1], ca[2] - cb[2]
            lower[k] = (g0 * n[0] + g1 * n[1] + g2 * n[2] - r_A[k] if is_plane[k]
                        else math.sqrt(g0 * g0 + g1 * g1 + g2 * g2) - r_AB[k])
        fastest = -math.inf
        for t in range(T):
            v0, v1, v2 = vel[t, a, 0] - vel[t, b, 0], vel[t, a, 1] - vel[t, b, 1], vel[t, a, 2] - vel[t, b, 2]
            fastest = max(fastest, math.sqrt(v0 * v0 + v1 * v1 + v2 * v2) + spin[t, a] + spin[t, b])
        reach[k] = fastest


@kernel
def pair_distances(which: Ints, kind: Ints, row_A: Ints, row_B: Ints, ends: Array, centres: Array,
                   axes: Array, half: Array, plane_point: Array, plane_normal: Array, radii: Array,
                   d: Array, c_A: Array, c_B: Array, n: Array) -> None:
    """For the pairs `which`, in order: distance less the radii (m), closest points c_A, c_B and the
    unit n from A's to B's (zero where they coincide; against a plane, its normal reversed: from the
    plane toward A). Shapes by their rows in the model's tables: capsule ends (Nc, 2, 3), boxes
    (centres, axes, half sizes), planes (points, unit normals)."""
    for m in range(len(which)):
        k = which[m]
        ra, rb, kd = row_A[k], row_B[k], kind[k]
        if kd == CAPSULE_CAPSULE:
            r = dist.segment_segment_one(ends[ra, 0], ends[ra, 1], ends[rb, 0], ends[rb, 1], c_A[m], c_B[m])
        elif kd == CAPSULE_PLANE:
            r = dist.segment_plane_one(ends[ra, 0], ends[ra, 1], plane_point[rb], plane_normal[rb], c_A[m],
                                       c_B[m])
        elif kd == CAPSULE_BOX:
            r = dist.segment_box_one(ends[ra, 0], ends[ra, 1], centres[rb], axes[rb], half[rb], c_A[m],
                                     c_B[m])
        elif kd == BOX_PLANE:
            r = dist.box_plane_one(centres[ra], axes[ra], half[ra], plane_point[rb], plane_normal[rb], c_A[m],
                                   c_B[m])
        else:
            r = dist.box_box_one(centres[ra], axes[ra], half[ra], centres[rb], axes[rb], half[rb], c_A[m],
                                 c_B[m])
        for i in range(3):
            if kd in (CAPSULE_PLANE, BOX_PLANE):
                n[m, i] = -plane_normal[rb, i]
            else:
                n[m, i] = (c_B[m, i] - c_A[m, i]) / r if r > 1e-12 else 0.0
        d[m] = r - radii[k]


@kernel
def rates(links_A: Ints, links_B: Ints, L: Array, c_B: Array, n: Array, out: Array) -> None:
    """out[m] (6,): ḋ = out[m] @ u for pair m on links links_A[m], links_B[m]: n·(P_B − P_A) with the
    point Jacobian at c_B of B's twist relative to A's, dL = L_B − L_A: n·(Δv + Δω × c_B) =
    n·Δv − (n × c_B)·Δω."""
    for m in range(len(links_A)):
        LA, LB, c, u = L[links_A[m]], L[links_B[m]], c_B[m], n[m]
        x0, x1, x2 = u[1] * c[2] - u[2] * c[1], u[2] * c[0] - u[0] * c[2], u[0] * c[1] - u[1] * c[0]
        for j in range(6):
            out[m, j] = (u[0] * (LB[0, j] - LA[0, j]) + u[1] * (LB[1, j] - LA[1, j])
                         + u[2] * (LB[2, j] - LA[2, j]) - x0 * (LB[3, j] - LA[3, j])
                         - x1 * (LB[4, j] - LA[4, j]) - x2 * (LB[5, j] - LA[5, j]))

"""Where the camera is mounted, and what a law's camera twist then asks of the arm.

Eye-in-hand (`hand`): the camera C rides on the flange at X_EC; the law's V_C is the camera's own twist
and the target is static (daemon/pipeline.py `camera_twist_to_speedl`).

Eye-to-hand (`fixed`): the camera stands still at X_BC in the base B and watches a marker M carried by
the tool at X_EM on the flange. A static camera seeing the marker move with the tool's twist V_M (its
spatial twist expressed in C at C's origin) sees ṡ = −L · V_M, where L is the same interaction matrix
the eye-in-hand law uses (Chaumette & Hutchinson, "Visual servo control, Part II: advanced
approaches", IEEE Robotics & Automation Magazine 14(1), 2007, section "Eye-in-hand and eye-to-hand
systems controlled in the joint space": ṡ = −L_s ᶜV_F ᶠJ(q) q̇; ViSP's `vpServo::EYETOHAND_L_cVe_eJe`,
L = −L_s ᶜV_e ᵉJ_e). The relative pose X_CT evolves as Ẋ_CT = −[V_C]^ X_CT when the camera moves with
V_C and as [V_M]^ X_CT when the object moves with V_M, so every law whose command depends only on what
the camera sees (image points, depths, X_CT) has its eye-to-hand form V_M = −V_C: the arm then moves the
tool so that the marker's view changes exactly as the camera's own motion would have changed the view of
a static target. The spatial twist Ad(X_BC) V_M is re-expressed for speedL (velocity of the TCP point P,
angular velocity, both in base axes): v_P = v_B + ω × p_BP.

The safety filter, the watchdogs and the stop reasons act on that speedL twist of the TCP in B,
whichever camera made it.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.servo.se3 import adjoint, inv, skew

Array = NDArray[np.float64]
Mount = Literal["hand", "fixed"]
MOUNTS: tuple[str, ...] = ("hand", "fixed")


def fixed_camera_twist_to_speedl(V_C: ArrayLike, X_BP: ArrayLike, X_BC: ArrayLike,
                                 Ad_BC: Array | None = None) -> Array:
    """The speedL twist (TCP velocity, angular velocity; base axes) that moves the tool's marker as the
    law's camera twist V_C (v, ω in C at C's origin) would have moved a static target's view, for a
    camera fixed at X_BC: V_M = −V_C (the tool's spatial twist in C), V_B = Ad(X_BC) V_M at B's origin,
    then the velocity of the TCP point at p_BP. (`Ad_BC`: adjoint(X_BC) when the caller has it.)"""
    Ad = adjoint(X_BC) if Ad_BC is None else Ad_BC
    V_s = Ad @ -np.asarray(V_C, dtype=float)
    w = V_s[3:]
    return np.concatenate([V_s[:3] + np.cross(w, np.asarray(X_BP, dtype=float)[:3, 3]), w])


def speedl_to_fixed_camera_twist(V_B: ArrayLike, X_BP: ArrayLike, X_BC: ArrayLike,
                                 Ad_CB: Array | None = None) -> Array:
    """The inverse of fixed_camera_twist_to_speedl: the camera twist a static target's view would have
    needed to change as the fixed camera sees the tool's marker change under the speedL twist V_B.
    (`Ad_CB`: adjoint(X_BC⁻¹) when the caller has it.)"""
    V_B = np.asarray(V_B, dtype=float)
    w = V_B[3:]
    V_s = np.concatenate([V_B[:3] - np.cross(w, np.asarray(X_BP, dtype=float)[:3, 3]), w])
    Ad = adjoint(inv(X_BC)) if Ad_CB is None else Ad_CB
    return -(Ad @ V_s)


def eye_to_hand_interaction(L: ArrayLike, X_BC: ArrayLike, X_BP: ArrayLike) -> Array:
    """The (k, 6) matrix J with ṡ = J V_B for a speedL twist V_B of the TCP P (base axes) seen by the
    camera fixed at X_BC, from the (k, 6) interaction matrix L of the features (ṡ = L V_C for a moving
    camera): J = −L · Ad(X_CB) · S(p_BP), S re-expressing the TCP twist at B's origin (the form of
    Chaumette & Hutchinson 2007 Part II, ṡ = −L_s ᶜV_F ᶠJ q̇, with ᶠJ q̇ the speedL twist)."""
    S = np.eye(6)
    S[:3, 3:] = skew(np.asarray(X_BP, dtype=float)[:3, 3])  # at B's origin: v_B = v_P + p_BP × ω
    return -np.asarray(L, dtype=float) @ adjoint(inv(X_BC)) @ S

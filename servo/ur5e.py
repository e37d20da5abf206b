"""The UR5e (vservo's default arm): a thin alias of `kinematics.MODELS["ur5e"]` for the callers that
name the UR5e directly (tests, the MuJoCo demo arm). New code takes a `URModel` instead."""

from __future__ import annotations

import numpy as np

from vservo.servo.kinematics import get_model

UR5E = get_model("ur5e")
DH_D = np.asarray(UR5E.d)
DH_A = np.asarray(UR5E.a)
DH_ALPHA = np.asarray(UR5E.alpha)
Q_MIN = UR5E.q_lo
Q_MAX = UR5E.q_hi
QD_MAX = UR5E.qd_cap

joint_frames = UR5E.joint_frames
fk = UR5E.fk
jacobian = UR5E.jacobian
ik = UR5E.ik
manipulability_condition = UR5E.manipulability_condition

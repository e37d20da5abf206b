"""Position-based visual servoing, for comparison: the camera moves on a straight line to the desired
pose. With X_CD = X_CT X_DTᵀ (the desired camera pose seen from the current one), e = (ᶜt_d, θu) and
V_C = λ (ᶜt_d, θu): then ᵈṫ_c = −λ ᵈt_c (Chaumette & Hutchinson's PBVS; the baseline the papers compare
to, 001 Sec. 4.3)."""

from __future__ import annotations

import numpy as np

from vservo.servo.errors import InputError
from vservo.servo.laws.base import Goal, LawOutput, Observation
from vservo.servo.laws.common import GainLaw
from vservo.servo.se3 import inv, log_so3


class PBVS(GainLaw):
    name = "pbvs"

    def step(self, observation: Observation, goal: Goal) -> LawOutput:
        if observation.X_CT is None or goal.X_DT is None:
            raise InputError("pbvs needs the target pose in the observation (X_CT) and the goal (X_DT)")
        X_CD = observation.X_CT @ inv(goal.X_DT)
        t, theta_u = X_CD[:3, 3], log_so3(X_CD[:3, :3])
        V = self.gain * np.concatenate([t, theta_u])
        return self.output(V, self.pixel_error(observation, goal), position_error_m=float(np.linalg.norm(t)),
                           rotation_error_rad=float(np.linalg.norm(theta_u)))

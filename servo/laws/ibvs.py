"""Classic image-based visual servoing on point features: V_C = −λ L⁺ (s − s*).
000_95bdf1f8cc59db75.txt eqs. (1)–(3); 001_fe7eab1d737ac024.txt eqs. (2)–(3), (36)."""

from __future__ import annotations

from vservo.servo.features import INTERACTION_AT, interaction_at, point_interaction_px
from vservo.servo.laws.base import Goal, LawOutput, Observation
from vservo.servo.laws.common import GainLaw
from vservo.servo.linalg import condition, pinv_solve


class ClassicIBVS(GainLaw):
    """Pixel-error IBVS with the interaction matrix at the current or desired features, or their mean."""

    def __init__(self, gain: float = 0.5, interaction: str = "current", max_linear: float | None = None,
                 max_angular: float | None = None) -> None:
        self.name = {"current": "ibvs", "desired": "ibvs-desired", "mean": "ibvs-mean"}.get(interaction, "")
        if interaction not in INTERACTION_AT:
            raise ValueError(f"interaction must be one of {INTERACTION_AT}, got {interaction!r}")
        super().__init__(gain, max_linear, max_angular)
        self.interaction = interaction

    def step(self, observation: Observation, goal: Goal) -> LawOutput:
        pv = self.views(observation, goal)
        at = self.interaction
        L_current = None if at == "desired" else point_interaction_px(pv.xy, pv.Z, observation.camera)
        L = interaction_at(L_current, None if at == "current" else pv.goal.L_px, at)  # L_px: built once
        x, sv = pinv_solve(L, (pv.uv - pv.uv_star).ravel())  # one SVD: L⁺e and cond(L)
        return self.output(-self.gain * x, pv.error_px, condition=condition(sv))

"""A plan checked against the cell's safety limits before the arm moves: along the planned joint
path, the TCP stays in the workspace box, every joint stays `joint_margin_rad` inside its limits and the
Jacobian's condition number stays below `singularity_stop` (the safety filter's measures, so that the
filter would not have to stop the arm on the way). A violation raises PlanningError naming the waypoint."""

from __future__ import annotations

import numpy as np

from vservo.servo.planning.planner import Plan, PlanningError, RobotKinematics, beyond_limit
from vservo.servo.safety.limits import SafetyLimits


def check_plan(plan: Plan, robot: RobotKinematics, limits: SafetyLimits) -> None:
    """Raises PlanningError (reason `workspace`, `joint-limit` or `singularity`) at the first waypoint of
    `plan.q` the limits refuse; a plan without a joint path cannot be checked and is refused too."""
    if plan.q is None:
        raise PlanningError("the plan has no joint path to check against the safety limits",
                            reason="unchecked")
    lo, hi = limits.q_lo + limits.joint_margin_rad, limits.q_hi - limits.joint_margin_rad
    for k, q in enumerate(plan.q):
        p = robot.fk(q)[:3, 3]
        if np.any(p < limits.lower_box) or np.any(p > limits.upper_box):
            raise PlanningError(f"plan refused: waypoint {k} puts the TCP at {np.round(p, 3).tolist()} m, "
                                "outside the workspace box", reason="workspace")
        out = (q < lo) | (q > hi)
        if np.any(out):
            j = int(np.argmax(out))
            where = beyond_limit(float(q[j]), float(limits.q_lo[j]), float(limits.q_hi[j]))
            margin = np.rad2deg(limits.joint_margin_rad)
            raise PlanningError(f"plan refused: waypoint {k} puts joint q{j + 1} within the {margin:.1f}° "
                                f"safety margin of its limits: {where}",
                                reason="joint-limit")
        cond = float(np.linalg.cond(robot.jacobian(q)))
        if cond >= limits.singularity_stop:
            raise PlanningError(f"plan refused: waypoint {k} is near a singularity (condition {cond:.1f} ≥ "
                                f"{limits.singularity_stop:g})", reason="singularity")

"""The `planned` law: the planner of 002_26c9a03aa09f40ed.txt and its tracking law (§VI).

At its first step the law plans from the first observation (known target: the tag poses; unknown
target: the homography between the first and the goal image), unless a plan was installed before it
(the daemon plans in a worker, daemon/plan_worker.py), then tracks the C² image trajectory
s*(t) with T_c = −λ e + L̂⁺ ∂s*/∂t, e = L̂⁺ (s − s*(t)) and L̂ at the current desired point (eq. (33)
and following). After the end of the trajectory it is classic IBVS on the final goal (s* = goal,
∂s*/∂t = 0), with the same model: L̂, with the intrinsics and depth scale of the secant estimate
(servo/planning/secant.py) when it is on, which goes on learning. A plan that cannot be made, or that
the safety limits (given with the robot kinematics) refuse along its joint path, raises PlanningError
before any twist is returned."""

from __future__ import annotations

from typing import Any

import numpy as np

from vservo.servo.errors import InputError
from vservo.servo.features import ideal_pixels, point_interaction_px
from vservo.servo.laws.base import Goal, LawOutput, Observation, rms_error_px
from vservo.servo.laws.common import GainLaw
from vservo.servo.linalg import pinv_svd
from vservo.servo.planning.check import check_plan
from vservo.servo.planning.planner import (
    Plan,
    PlannerConfig,
    PlanningError,
    RobotKinematics,
    plan_known,
    plan_unknown,
)
from vservo.servo.planning.secant import ModelEstimate
from vservo.servo.planning.trajectory import ImageTrajectory
from vservo.servo.safety.limits import SafetyLimits
from vservo.servo.se3 import inv, transform_points


class PlannedIBVS(GainLaw):
    name = "planned"

    def __init__(self, gain: float = 0.5, max_linear: float | None = None, max_angular: float | None = None,
                 robot: RobotKinematics | None = None, config: PlannerConfig | None = None,
                 limits: SafetyLimits | None = None, max_clock_step_s: float = 0.1, **planner: Any) -> None:
        super().__init__(gain, max_linear, max_angular)
        if not max_clock_step_s > 0:
            raise InputError(f"planned: max_clock_step_s must be positive, got {max_clock_step_s}")
        # the plan's clock advances by the time between steps, but by at most this (the command timeout,
        # after which the command channel has stopped the arm): a longer gap is a stall (a late frame, a
        # hold, a loaded machine) during which the arm did not follow the plan, so the plan waits for it
        self.max_clock_step_s = float(max_clock_step_s)
        if config is not None and planner:
            raise InputError("planned: give either a PlannerConfig or planner keys, not both")
        self.config = config or PlannerConfig(**planner)
        if limits is not None and robot is None:
            raise InputError("planned: checking the plan against safety limits needs the robot kinematics")
        self.robot = robot
        self.limits = limits
        self.reset()

    def reset(self) -> None:
        self.plan: Plan | None = None
        self.trajectory: ImageTrajectory | None = None
        self.t0 = 0.0  # the plan's start, moved later by each stall: τ = t − t0
        self._t_last: float | None = None  # observation time of the last step
        self.replans = 0
        self.model = ModelEstimate(self.config.secant_rate, self.config.secant_window)

    def make_plan(self, obs: Observation, goal: Goal) -> Plan:
        """The plan from this observation to the goal, checked against the safety limits when given
        (plan_from); pure, so that it can run in a worker. Raises PlanningError (InputError for an
        observation it cannot plan from)."""
        return plan_from(self.config, self.robot, self.limits, obs, goal)

    def install(self, plan: Plan, t: float) -> None:
        """Switches to `plan` (made by make_plan), its trajectory starting at time t (τ = 0)."""
        self.plan = plan
        self.trajectory = ImageTrajectory(plan)
        self.t0 = self._t_last = t
        self.model.restart()  # a new plan: its first window starts with it; θ is kept

    def plan_due(self, observation: Observation, goal: Goal) -> bool:
        """A (re-)plan is needed at this observation: there is no plan yet, or the tracking error is over
        `replan_threshold_px` while tracking (counted as a re-plan). Raises PlanningError (reason
        `tracking`) when `max_replans` re-plans have been made. Does not advance the plan's clock."""
        if self.plan is None or self.trajectory is None:
            return True
        threshold = self.config.replan_threshold_px
        tau = self._tau(observation.t)
        if threshold <= 0 or tau >= self.trajectory.duration:
            return False
        _, uv = ideal_pixels(observation.points_px, observation.camera)
        err = float(np.max(np.linalg.norm(uv - self.trajectory.at(tau)[0], axis=1)))
        if err <= threshold:
            return False
        if self.replans >= self.config.max_replans:
            raise PlanningError(f"tracking error {err:.1f} px over {threshold:g} px after "
                                f"{self.replans} re-plans", reason="tracking")
        self.replans += 1
        return True

    @property
    def plan_time_s(self) -> float:
        """τ of the last step: the time along the trajectory s*(τ)."""
        return (self._t_last if self._t_last is not None else self.t0) - self.t0

    def _stall(self, t: float) -> float:
        """How much of the time since the last step was a stall: beyond max_clock_step_s."""
        return 0.0 if self._t_last is None else max(t - self._t_last - self.max_clock_step_s, 0.0)

    def _tau(self, t: float) -> float:
        """τ of a step at time t (without taking the step)."""
        return t - (self.t0 + self._stall(t))

    def _advance_clock(self, t: float) -> None:
        """τ advances by min(t − t_last, max_clock_step_s): the plan waits through a stall instead of
        running ahead of an arm that was held (the tracking error would be the stall's, re-plans follow).
        The start moves by the excess, so τ = t − t0 stays exact between stalls."""
        self.t0 += self._stall(t)
        self._t_last = t

    def _desired(self, t: float, goal: Goal, cam: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        assert self.trajectory is not None
        s_star, ds_star, Z_star = self.trajectory.at(t)
        tracking = t < self.trajectory.duration
        if not tracking:  # classic IBVS on the final goal (its ideal pixels: undistorted once)
            s_star = self.goal_cache.views(goal, cam).uv
        return s_star, ds_star, Z_star, tracking

    def step(self, observation: Observation, goal: Goal) -> LawOutput:
        cam = observation.camera
        # planned here, inside the step, when nobody planned ahead (the scenario runner); the daemon's
        # pipeline plans in a worker and installs the plan at a tick boundary (daemon/pipeline.py)
        if self.plan_due(observation, goal):
            self.install(self.make_plan(observation, goal), observation.t)
        self._advance_clock(observation.t)
        assert self.plan is not None  # installed above or earlier
        _, uv = ideal_pixels(observation.points_px, cam)
        s_star, ds_star, Z_star, tracking = self._desired(observation.t - self.t0, goal, cam)
        err = float(np.max(np.linalg.norm(uv - s_star, axis=1)))
        L = point_interaction_px(cam.pixels_to_normalized(s_star, undistort=False), Z_star, cam)
        # the secant estimate of L̂'s intrinsics and depth scale (servo/planning/secant.py; β = 0: off),
        # along the plan and after it
        if self.model.theta is None:
            self.model.start(cam.fx, cam.fy, cam.cx, cam.cy)
        self.model.observe(uv, observation.t)
        L_model = self.model.model(s_star, Z_star, L)
        L_pinv = pinv_svd(L_model)[0]  # np.linalg.pinv, bit for bit
        e = L_pinv @ (uv - s_star).ravel()
        V = -self.gain * e + L_pinv @ ds_star.ravel()  # eq. (33) with ∂e/∂t = −L̂⁺ ∂s*/∂t
        rms = rms_error_px(uv, self.goal_cache.views(goal, cam).uv)
        out = self.output(V, rms, tracking_error_px=err if tracking else 0.0, tracking=float(tracking),
                          replans=float(self.replans), plan_time_s=self.plan_time_s,
                          plan_margin_px=self.plan.min_margin_px)
        self.model.commanded(out.V_C, Z_star)  # the twist actually sent (after the law's speed caps)
        return out


def plan_from(config: PlannerConfig, robot: RobotKinematics | None, limits: SafetyLimits | None,
              obs: Observation, goal: Goal) -> Plan:
    """The plan from an observation to the goal (known or unknown target, by config), its joint path
    checked against the safety limits when they are given (servo/planning/check.py). Pure, and of
    picklable arguments: a worker process runs it (daemon/plan_worker.py)."""
    cam = obs.camera
    q0 = obs.q if robot is not None else None
    if robot is not None and q0 is None:
        raise InputError("planned: joint planning needs the joint angles in the observation")
    _, uv = ideal_pixels(obs.points_px, cam)
    xy_s, uv_s = ideal_pixels(goal.points_px, cam)
    if config.target == "known":
        if obs.X_CT is None or goal.X_DT is None or goal.depths_m is None:
            raise InputError("planned (known target) needs the tag pose and the goal depths")
        points_T = transform_points(inv(goal.X_DT), _points_from_depths(xy_s, goal.depths_m))
        plan = plan_known(cam, obs.X_CT, goal.X_DT, points_T, config, robot, q0)
    else:
        plan = plan_unknown(cam, uv, uv_s, config, robot, q0)
    if limits is not None and robot is not None:
        check_plan(plan, robot, limits)
    return plan


def plan_record(plan: Plan, replans: int, robot: RobotKinematics | None) -> dict[str, Any]:
    """A plan for a recording (drivers/recording/channels.py PLAN): waypoint times, planned pixels
    (K, N, 2) and depths, the planned camera path in the desired frame D (metres: Υ's translation times
    d̂* for an unknown target) and, with a robot, the joint path and the camera path in the base frame.
    Pure: the plan worker builds it beside the plan (daemon/plan_worker.py)."""
    message: dict[str, Any] = {
        "target": plan.target, "t": plan.t, "points_px": plan.points_px, "depths_m": plan.depths_m,
        "camera_in_desired_m": plan.upsilon[:, :3] * plan.scale_m, "theta_u_rad": plan.upsilon[:, 3:],
        "min_margin_px": plan.min_margin_px, "replans": replans,
    }
    if plan.q is not None and robot is not None:
        message["q"] = plan.q
        message["camera_in_base_m"] = np.array([robot.camera_pose(q)[:3, 3] for q in plan.q])
    return message


def _points_from_depths(xy: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Points (N, 3) in the camera frame from normalised coordinates and depths."""
    return np.column_stack([xy * Z[:, None], Z])

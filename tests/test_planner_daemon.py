"""The `planned` law in the daemon's loop (issue 11, item 2) without hardware: the real Pipeline and
ServoLoop between the scripted detector, the clock camera and the recording robot of test_loop_safety.
The plan is made and checked before the first tick; a plan the safety limits refuse ends the run in one
line with the arm never commanded to move."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests.test_loop_safety import (
    RATE,
    TAG,
    X_EC,
    X_TD,
    BoundaryRobot,
    ClockCamera,
    ScriptedDetector,
)
from vservo.daemon.command_channel import CommandChannel
from vservo.daemon.loop import LoopGuards, ServoLoop
from vservo.daemon.pipeline import Pipeline, PipelineSettings
from vservo.daemon.state_machine import State, StateMachine
from vservo.servo import ur5e
from vservo.servo.laws.planned import PlannedIBVS
from vservo.servo.planning.planner import RobotKinematics
from vservo.servo.safety import SafetyFilter, SafetyLimits

_SIM_YAML = Path(__file__).resolve().parents[1] / "config" / "sim.yaml"


class StoppingRobot(BoundaryRobot):
    """Ends the run (the loop's stop event) after `moves` moving twists, so that a test does not depend
    on how long the plan took to come."""

    def __init__(self, moves: int) -> None:
        super().__init__()
        self.moves, self.stop_event = moves, threading.Event()

    def command_twist(self, V_B, accel) -> bool:
        ok = super().command_twist(V_B, accel)
        if self.moving_twists() >= self.moves:
            self.stop_event.set()
        return ok


def _run(limits: SafetyLimits, moves: int = 5, tap=None, robot: BoundaryRobot | None = None, **planner):
    """The loop with `planned` on a still scene: it ends on a refusal, or after `moves` moving twists (the
    60 s limit is a safety net only)."""
    robot = robot or StoppingRobot(moves)
    keys = {"target": "known", "margin_px": 5.0, "influence_px": 20.0, "waypoints": 100,
            "period_s": 1.0 / RATE, **planner}
    law = PlannedIBVS(1.0, robot=RobotKinematics(ur5e.fk, ur5e.jacobian, limits.q_lo, limits.q_hi, X_EC),
                      limits=limits, **keys)
    settings = PipelineSettings(tag_id=0, tag_size_m=TAG, X_EC=X_EC, X_TD=X_TD, converge_px=0.01,
                                converge_frames=3, tag_lost_timeout_s=0.3, max_frame_age_s=3.0 / RATE,
                                max_frame_interval_s=4.0 / RATE)
    pipeline = Pipeline(ScriptedDetector(), law, SafetyFilter(limits), settings)
    channel = CommandChannel(robot, command_timeout_s=0.1, stop_decel=2.0, brake_s=0.05)
    channel.start()
    sm = StateMachine()
    sm.transition(State.CONNECTING, "test")
    sm.transition(State.READY, "test")
    loop = ServoLoop(ClockCamera(), robot, pipeline, channel, accel=0.5, max_duration_s=60.0,
                     frame_timeout_s=1.0, sm=sm, guards=LoopGuards.for_rate(RATE), tap=tap,
                     stop_event=robot.stop_event)

    def run():
        try:
            return loop.run()
        finally:
            pipeline.close()

    return run, law, robot, sm, channel


def test_a_plan_refused_by_the_safety_limits_stops_the_run_before_any_motion() -> None:
    limits = SafetyLimits(period_s=1.0 / RATE, max_dt_s=0.1, workspace_max_m=(0.85, 0.85, 0.2))
    run, _, robot, sm, channel = _run(limits)
    try:
        summary = run()  # a summary with the reason, never an exception
    finally:
        channel.close()
    assert not summary.converged and summary.stop_reason == "plan-refused:workspace", summary
    assert summary.stop_message.startswith("plan refused: waypoint") and "\n" not in summary.stop_message
    assert robot.moving_twists() == 0
    # nothing is broken and nothing moved: the run held while the plan was made (plan-pending) and ends
    # holding (another goal may be tried), no fault latched
    assert sm.state is State.HOLDING and [t.code for t in sm.history][-1] == "plan-pending"
    assert summary.extra["holds"] == ["plan-pending", "plan-refused:workspace"]


def test_an_accepted_plan_is_made_before_the_first_tick_and_tracked() -> None:
    limits = SafetyLimits(period_s=1.0 / RATE, max_dt_s=0.1)
    run, law, robot, _, channel = _run(limits)
    planned_at_first_step: list[bool] = []
    step = law.step

    seen: list[np.ndarray] = []

    def spy(observation, goal):
        if not planned_at_first_step:
            planned_at_first_step.append(law.plan is not None)
        seen.append(observation.camera.border_margin(observation.points_px))
        return step(observation, goal)

    law.step = spy
    try:
        summary = run()
    finally:
        channel.close()
    assert planned_at_first_step == [True]  # planned by the loop's prepare, not inside a tick
    # the summary reports the executed margin (of the detected corners) beside the planned one
    assert summary.extra["plan_margin_px"] == pytest.approx(law.plan.min_margin_px, abs=1e-3)
    assert summary.extra["min_border_margin_px"] == pytest.approx(float(np.min(seen)), abs=1e-3)
    assert law.plan is not None and law.plan.q is not None
    assert robot.moving_twists() > 0
    first = next(V for name, V in robot.calls if name == "speedL" and np.any(V))
    assert np.all(np.isfinite(first))


class ReplanRobot(StoppingRobot):
    """Ends the run a few moving twists after the second plan was switched in (the tap tells it)."""

    def __init__(self) -> None:
        super().__init__(moves=10**9)
        self.ticks: list[tuple[float, str | None, bool]] = []  # (host time, plan event, moving twist sent)
        self.switches, self.moves_after = 0, 0

    def tap(self, channel, t, message) -> None:
        from vservo.drivers.recording import channels as ch

        if channel == ch.TICK:
            self.ticks.append((time.monotonic(), message.get("plan"), False))
            self.switches += message.get("plan") == "switched"
        elif channel == ch.TWIST_CMD and np.any(message):
            self.ticks[-1] = (*self.ticks[-1][:2], True)
            self.moves_after += self.switches >= 2
            if self.moves_after >= 5:
                self.stop_event.set()


def test_a_slow_replan_mid_run_holds_the_arm_and_never_trips_the_command_timeout() -> None:
    """The scene stands still, so the tracking error grows past replan_threshold_px while the arm follows
    the first plan: the law asks for a re-plan, which takes seconds (10000 waypoints). It is made in the
    planner's process while the arm holds (plan-pending, zero twists), switched in at a tick boundary, and
    tracked after: no command-timeout (made inside the tick before, it latched the moving arm's last twist
    until the keep-alive stopped it after 100 ms)."""
    limits = SafetyLimits(period_s=1.0 / RATE, max_dt_s=0.1)
    robot = ReplanRobot()
    run, law, _, _, channel = _run(limits, tap=robot.tap, robot=robot, waypoints=10_000, period_s=0.002,
                                  replan_threshold_px=3.0, max_replans=1)
    try:
        summary = run()
    finally:
        channel.close()
    assert summary.stop_reason == "stop-requested", summary
    assert "command-timeout" not in summary.extra["holds"] and channel.timeouts == 0, summary.extra
    assert summary.extra["holds"].count("plan-pending") == 2 and law.replans == 1
    events = [(k, e) for k, (_, e, _) in enumerate(robot.ticks) if e]
    assert [e for _, e in events] == ["requested", "switched", "requested", "switched"], events
    (_, _), (first, _), (again, _), (second, _) = events
    assert any(moving for _, _, moving in robot.ticks[first + 1:again])  # it tracked the first plan
    assert not any(moving for _, _, moving in robot.ticks[again:second + 1])  # held while re-planning
    assert robot.ticks[second][0] - robot.ticks[again][0] > 0.1  # longer than the command timeout


def test_the_plan_is_recorded_with_its_annotations_and_plotted(tmp_path) -> None:
    """Issue 11: the plan goes into the recording (planned image paths, their Foxglove annotations, the
    planned camera path) of a real MCAP file written by the real loop, and `vservo plot` draws it."""
    from vservo.daemon.app.plots import PLAN_PLOT, plot_run
    from vservo.drivers.recording import channels as ch
    from vservo.drivers.recording.reader import read_recording
    from vservo.drivers.recording.recorder import Recorder

    limits = SafetyLimits(period_s=1.0 / RATE, max_dt_s=0.1)
    path = tmp_path / "planned.mcap"
    with Recorder(path, image_encoding="raw") as rec:
        run, law, _, _, channel = _run(limits, tap=rec.write)
        try:
            run()
        finally:
            channel.close()
    recording = read_recording(path)
    (plan,) = recording.values(ch.PLAN)  # made once, before the first tick
    assert np.array_equal(np.asarray(plan["points_px"]), law.plan.points_px)
    assert np.array_equal(np.asarray(plan["q"]), law.plan.q)
    X_BC = np.array([law.robot.camera_pose(q) for q in law.plan.q])
    assert np.allclose(np.asarray(plan["camera_in_base_m"]), X_BC[:, :3, 3], atol=1e-12)
    # the planned camera path in D: its last waypoint is the goal, its first the start
    assert np.allclose(np.asarray(plan["camera_in_desired_m"])[-1], 0.0)
    from mcap.reader import make_reader

    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    (annotations,) = [c for c in summary.channels.values() if c.topic == ch.PLAN + ch.ANNOTATIONS]
    assert summary.schemas[annotations.schema_id].name == "foxglove.ImageAnnotations"
    assert summary.statistics.channel_message_counts[annotations.id] == 1
    files = plot_run(recording, tmp_path / "plots")
    assert files[-1].name == PLAN_PLOT and files[-1].stat().st_size > 10_000


def test_the_loops_thread_never_encodes_the_plan(tmp_path, monkeypatch) -> None:
    """A plan of thousands of waypoints is 0.1–0.5 s of JSON encoding, a stall of the loop's thread (and
    of every thread of its interpreter: the link child braked on a silent parent). The plan worker's
    process encodes it: in the loop's process nothing encodes a message holding a plan, yet the file
    has the plan, equal to the law's."""
    from vservo.drivers.recording import channels as ch
    from vservo.drivers.recording import codec
    from vservo.drivers.recording.reader import read_recording
    from vservo.drivers.recording.recorder import Recorder

    encoded_here: list[str] = []
    dumps = codec.dumps

    def watched(message, *args, **kwargs):
        if isinstance(message, dict) and "points_px" in message:
            encoded_here.append(threading.current_thread().name)
        return dumps(message, *args, **kwargs)

    monkeypatch.setattr(codec, "dumps", watched)
    limits = SafetyLimits(period_s=1.0 / RATE, max_dt_s=0.1)
    path = tmp_path / "planned.mcap"
    with Recorder(path, image_encoding="raw") as rec:
        run, law, _, _, channel = _run(limits, tap=rec.write, waypoints=2000)
        try:
            run()
        finally:
            channel.close()
    assert encoded_here == []
    (plan,) = read_recording(path).values(ch.PLAN)
    assert len(plan["t"]) == len(law.plan.t) > 2000
    assert np.array_equal(np.asarray(plan["points_px"]), law.plan.points_px)


# --- the planner: the config's `planner:` section is PlannerConfig itself ------------------------------


def test_planner_section_defaults_are_the_planners_own() -> None:
    """One class: the config's section, the scenarios' (with their own two keys) and the law's."""
    import typing

    from vservo.daemon.config import Config
    from vservo.servo.planning.planner import PlannerConfig
    from vservo.servo.schema import file_fields
    from vservo.sim_backends.scenario import ScenarioPlanner

    assert typing.get_type_hints(Config)["planner"] is PlannerConfig and Config().planner == PlannerConfig()
    assert issubclass(ScenarioPlanner, PlannerConfig)
    assert set(file_fields(ScenarioPlanner)) - set(file_fields(PlannerConfig)) == {"calibration_cases",
                                                                                   "noise_px"}
    assert "joint_margin_deg" in file_fields(PlannerConfig)  # degrees in files, radians in the class


def test_planner_section_is_validated_at_load_one_line_per_error(tmp_path) -> None:
    from tests.test_config import _errors

    lines = _errors(tmp_path, "law: {name: planned}\nplanner:\n  waypoints: 2.5\n  targt: known\n"
                    "  margin_px: -3\n  secant_rate: 1.5\n  target: maybe\n")
    for needle in ("planner.waypoints: expected an integer", "planner.targt: unknown key",
                   "planner.margin_px: must be >= 0", "planner.secant_rate: must be <= 1",
                   "planner.target: 'maybe' is not one of known, unknown"):
        assert sum(needle in line for line in lines) == 1, (needle, lines)
    assert len(lines) == 5, lines
    (line,) = _errors(tmp_path, "law: {name: planned, params: {margin_px: 5}}\n")
    assert "law.params.margin_px" in line and "planner.margin_px" in line


def test_the_daemon_builds_planned_from_the_planner_section() -> None:
    from vservo.daemon.app.cell import law_from_config
    from vservo.daemon.config import load_config
    from vservo.servo.planning.planner import PlannerConfig

    config = load_config(_SIM_YAML, ["law.name=planned", "planner.margin_px=7", "planner.target=known",
                                     "planner.joint_margin_deg=3", "planner.max_replans=1"])
    law = law_from_config(config)
    assert law.config == PlannerConfig(margin_px=7.0, target="known", joint_margin_rad=np.deg2rad(3.0),
                                       max_replans=1)
    assert law.robot is not None and law.limits is not None  # the plan is checked against the limits



def test_the_warm_up_tick_of_a_planned_cell_does_not_plan(caplog) -> None:
    """The cell's warm-up tick (daemon/app/cell.py warm_up) runs before the robot is connected, with a
    neutral robot state (q = 0): `planned` planned from it, a plan refused at the singularity of q = 0,
    and logged a PlanningError on every planned run. It is warmed up as classic IBVS now."""
    from vservo.daemon.app.cell import warm_up

    limits = SafetyLimits(period_s=1.0 / RATE, max_dt_s=0.1)
    law = PlannedIBVS(1.0, robot=RobotKinematics(ur5e.fk, ur5e.jacobian, limits.q_lo, limits.q_hi, X_EC),
                      limits=limits, target="known", waypoints=100, period_s=1.0 / RATE)
    settings = PipelineSettings(tag_id=0, tag_size_m=TAG, X_EC=X_EC, X_TD=X_TD, converge_px=0.01,
                                converge_frames=3, tag_lost_timeout_s=0.3)
    pipeline = Pipeline(ScriptedDetector(), law, SafetyFilter(limits), settings)
    planned = []
    make = law.make_plan
    law.make_plan = lambda *a: planned.append(a) or make(*a)
    with caplog.at_level("WARNING"):
        warm_up(pipeline, ClockCamera().read(1.0))
    assert not planned and law.plan is None
    assert not [r for r in caplog.records if "warm-up" in r.getMessage()], caplog.text



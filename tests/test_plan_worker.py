"""daemon/plan_worker.py: the planner's process makes the same plan as the law would in-process (bit for
bit on this machine: replay plans in-process and must decide as the run did), returns a refusal with its
reason, drops a superseded request, and the replay worker hands each plan over at its recorded tick."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from vservo.daemon.plan_worker import PlanRequest, PlanResult, ProcessPlanWorker, ReplayPlanWorker
from vservo.drivers.recording import codec
from vservo.servo.laws.base import Observation, goal_from_points
from vservo.servo.laws.planned import PlannedIBVS, plan_from, plan_record
from vservo.servo.se3 import inv, transform_points
from vservo.sim_backends.scenario import SCENARIO_DIR, load_scenario

pytestmark = pytest.mark.numerics  # compares plans bit for bit (both processes share the numeric environment)

WAIT_S = 120.0  # a generous bound on one plan of a loaded machine's spawned process: not a timing check


def _request(**planner) -> PlanRequest:
    sc = load_scenario(SCENARIO_DIR / "mezouar-planar-large.yaml")
    X_CT = inv(sc.X_TC_initial)
    p_C = transform_points(X_CT, sc.points_T)
    obs = Observation(sc.camera.project(p_C), sc.camera, p_C[:, 2], X_CT, t=0.0)
    law = PlannedIBVS(0.5, **{"waypoints": 100, "target": "known", **planner})
    return PlanRequest(law, obs, goal_from_points(sc.camera, inv(sc.X_TC_desired), sc.points_T))


def _wait(worker: ProcessPlanWorker) -> PlanResult:
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        result = worker.poll(0)
        if result is not None:
            return result
        time.sleep(0.01)
    raise AssertionError("no plan from the planner process")


@pytest.fixture(scope="module")
def worker():
    w = ProcessPlanWorker()
    w.start()
    yield w
    w.close()


def test_the_process_makes_the_plan_the_law_makes_in_process_bit_for_bit(worker) -> None:
    request = _request()
    worker.submit(request)
    result = _wait(worker)
    here = plan_from(*request.arguments())
    assert result.refusal is None
    for field in ("t", "upsilon", "points_px", "depths_m"):
        assert getattr(result.plan, field).tobytes() == getattr(here, field).tobytes(), field
    assert worker.poll(1) is None  # handed over once
    # with its recording, encoded there: the message the law's plan makes here
    assert result.record == codec.dumps(plan_record(here, request.law.replans, request.law.robot))


def test_a_plan_too_large_for_one_message_is_tracked_not_recorded(monkeypatch) -> None:
    """A plan whose message would pass codec.MAX_ITEMS values (about 26 000 waypoints) is handed over
    without its record, saying why; it is never a planner bug that ends the run."""
    request = _request()
    dumps = codec.dumps
    monkeypatch.setattr(codec, "dumps", lambda message: dumps(message, max_items=100))
    replay = ReplayPlanWorker([0])
    replay.submit(request)
    result = replay.poll(0)
    assert result.plan is not None and result.record is None
    assert result.unrecordable == "a message of more than 100 values"


def test_a_refusal_comes_back_with_its_reason_and_an_input_error_as_unplannable(worker) -> None:
    worker.submit(_request(margin_px=200.0))
    result = _wait(worker)
    assert result.plan is None and result.refusal.reason == "start-not-admissible"
    assert result.refusal.stop_reason.label == "plan-refused:start-not-admissible"
    request = _request(target="known")
    no_pose = dataclasses.replace(request, observation=dataclasses.replace(request.observation, X_CT=None))
    worker.submit(no_pose)
    result = _wait(worker)
    assert result.refusal.reason == "unplannable" and "needs the tag pose" in result.refusal.message


def test_a_superseded_request_is_dropped(worker) -> None:
    worker.submit(_request(margin_px=200.0))  # refused ...
    worker.submit(_request())  # ... but superseded before it was handed over: only this one counts
    result = _wait(worker)
    assert result.refusal is None and result.plan is not None
    worker.submit(_request())
    worker.cancel()  # a reset pipeline: nothing is handed over
    assert worker.poll(0) is None


def test_closing_stops_a_process_that_is_planning() -> None:
    w = ProcessPlanWorker()
    w.submit(_request(waypoints=100_000))  # a minute of planning
    proc = w._proc
    w.close()
    assert proc is not None and not proc.is_alive()


def test_replay_hands_each_plan_over_at_the_recorded_tick_only() -> None:
    replay = ReplayPlanWorker([7])
    request = _request()
    replay.submit(request)
    assert replay.poll(5) is None and replay.poll(6) is None
    plan = replay.poll(7).plan
    assert plan.points_px.tobytes() == plan_from(*request.arguments()).points_px.tobytes()
    assert replay.poll(8) is None
    replay.submit(request)  # a second request the run never got an answer to (it ended first)
    assert all(replay.poll(k) is None for k in range(8, 20))
    assert np.all(np.isfinite(plan.points_px))

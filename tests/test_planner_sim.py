"""The planner of 002_26c9a03aa09f40ed.txt end to end on the simulated cell (issue 11, item 4): MuJoCo frames
-> AprilTag detector -> `planned` -> safety filter -> real ur-rtde client -> UR controller emulator, from a
start where classic IBVS fails (a 160° turn about the optical axis). Judged by the final camera pose from
the emulator's joints, by every recorded frame (all four corners detected, inside the image) and by every
recorded robot state (joints inside their limits, TCP inside the workspace box)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.test_closed_loop import REPO, final_camera_error
from vservo.daemon.app.cell import make_limits
from vservo.daemon.app.run import run_once
from vservo.daemon.config import load_config
from vservo.drivers.recording import channels as ch
from vservo.drivers.recording.reader import read_recording

pytestmark = pytest.mark.sim

# 160° about the optical axis of the goal view, 6 cm off: every corner stays ≥ 100 px inside the image
# at the start (the planner's 20 px margin admits it), and classic IBVS retreats until the filter stops it
START = ("[0.03,-0.02,0.05]", "[0,0,160]")


def _config(law: str, host: str):
    return load_config(REPO / "config" / "sim.yaml", [
        f"robot.host={host}", f"law.name={law}", f"sim.start_offset.translation_m={START[0]}",
        f"sim.start_offset.rotation_uthetadeg={START[1]}", "loop.max_duration_s=60",
    ])


def test_planned_converges_where_ibvs_fails_with_every_corner_in_view_and_inside_the_limits(tmp_path):
    ibvs = run_once(_config("ibvs", "127.0.0.105"))
    assert not ibvs.converged and ibvs.final_error_px > 50.0, ibvs

    config = _config("planned", "127.0.0.106")
    summary = run_once(config, record=str(tmp_path / "planned.mcap"))
    assert summary.converged and summary.law == "planned", summary
    dist_m, angle_rad = final_camera_error(config, np.asarray(summary.final_q))
    assert dist_m < 0.005 and np.rad2deg(angle_rad) < 1.0
    assert not any(h.startswith("safety:") for h in summary.to_json()["extra"]["holds"])

    recording = read_recording(tmp_path / "planned.mcap")
    (plan,) = recording.values(ch.PLAN)  # no re-plan was needed
    assert plan["min_margin_px"] >= config.planner.margin_px
    cam = recording.frames[0].camera
    ticks = recording.ticks()
    assert len(ticks) >= summary.iterations
    for tick in ticks:
        tag = tick.get(ch.DETECTIONS).find(config.target.tag_id)
        assert tag is not None, f"frame {tick.frame.seq}: the tag was not detected"
        assert np.min(cam.border_margin(tag.corners)) > 0.0
    limits = make_limits(config)
    states = recording.values(ch.ROBOT_STATE)
    q = np.array([s.q for s in states])
    assert np.all(q >= limits.q_lo) and np.all(q <= limits.q_hi)
    p = np.array([s.X_BE[:3, 3] for s in states])
    assert np.all(p >= limits.lower_box) and np.all(p <= limits.upper_box)


def test_vservo_run_json_prints_the_summary_of_a_refused_plan_and_exits_1():
    """The shipped start offset puts a corner 6.7 px from the image edge, inside the planner's 20 px
    margin: the plan is refused before anything moves. `vservo run --json` prints the summary with the
    reason on stdout (it printed nothing: the refusal was raised as an error) and exits 1."""
    import json
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-m", "vservo", "run", "--config", str(REPO / "config" / "sim.yaml"), "--json",
         "--set", "robot.host=127.0.0.107", "--set", "law.name=planned"],
        cwd=REPO, capture_output=True, text=True, timeout=180)
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr, proc.stderr[-2000:]
    assert proc.returncode == 1, proc.stderr[-2000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["stop_reason"] == "plan-refused:start-not-admissible", summary
    assert "outside the acceptable set" in summary["stop_message"]
    assert summary["extra"]["final_state"] == "holding" and summary["law"] == "planned"
    # held while the planner looked at the first view, then refused: the arm never moved
    assert summary["extra"]["holds"] == ["plan-pending", "plan-refused:start-not-admissible"], summary


def test_a_slow_plan_holds_the_arm_never_trips_the_command_timeout_and_replays(tmp_path):
    """Planning takes several command timeouts (5000 waypoints: about 2 s here). It runs in the planner's
    process while the arm holds (`plan-pending`), the plan is switched in at a tick boundary and recorded
    while the arm is still at rest, and tracking starts after it: no `command-timeout` hold
    (before, the plan's recording after the first moving command took over 100 ms and tripped it). The
    recording says at which tick the plan came (`/vservo/tick` "plan"), so `vservo replay` switches it in
    at the same tick and reproduces every command."""
    from vservo.daemon.app.replay import replay

    config = load_config(REPO / "config" / "sim.yaml", [
        "robot.host=127.0.0.108", "law.name=planned", f"sim.start_offset.translation_m={START[0]}",
        f"sim.start_offset.rotation_uthetadeg={START[1]}", "loop.max_duration_s=120",
        "planner.waypoints=5000", "planner.period_s=0.005",
    ])
    path = tmp_path / "slow-plan.mcap"
    summary = run_once(config, record=str(path))
    holds = summary.to_json()["extra"]["holds"]
    assert summary.converged, summary
    assert holds[0] == "plan-pending", holds
    recording = read_recording(path)
    ticks = recording.ticks()
    events = [(k, t.get(ch.TICK)["plan"]) for k, t in enumerate(ticks) if "plan" in t.get(ch.TICK)]
    assert [e for _, e in events] == ["requested", "switched"], events
    (asked, _), (switched, _) = events
    # no command timeout while the plan was made, switched in and recorded, nor in the first second of
    # tracking it (where the plan's recording once stalled the loop); a machine loaded beyond its cores
    # may still time a command out later, which is the watchdog doing its job
    first_second = ticks[min(switched + round(config.camera.rate_hz), len(ticks) - 1)].get(ch.TICK)["now"]
    timeouts = [e.t for e in recording.of(ch.STATE) if e.value["reason"].startswith("command-timeout")]
    assert not [t for t in timeouts if t <= first_second], (timeouts, first_second, holds)
    assert switched > asked + 1  # several ticks held while it was made
    twists = [np.asarray(t.get(ch.TWIST_CMD)) for t in ticks]
    assert not np.any(twists[: switched + 1]) and np.any(twists[switched + 1:])  # at rest until it came
    (plan,) = recording.values(ch.PLAN)
    assert len(plan["t"]) > 5000
    report = replay(recording)
    assert report.commands_match and report.raw_match and report.replay_stop == "converged", report

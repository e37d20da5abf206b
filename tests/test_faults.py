"""The fault-injection suite (issue 4, item 7) on the emulator and the rendered camera, with the robot
behind the supervised child-process link as `vservo serve` runs it: every fault ends in standstill —
judged from the emulator's own joint speeds, not from the daemon — within two frame periods plus the RTDE
watchdog period plus the braking time from the speed the arm had, in the state and with the reason the
fault calls for. One emulator and one suite run for the module (~55 s), a 15 s soak (~20 s)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from vservo.daemon.config import load_config
from vservo.sim_backends.harness.faults.suite import (
    FAULT_NAMES,
    SUITE_OVERRIDES,
    FaultSuite,
    SpeedProbe,
    suite_on,
)
from vservo.sim_backends.ur_emulator.link import EmulatorLink

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.70"
pytestmark = pytest.mark.sim

# fault -> (final state, reasons the run may end with)
EXPECTED = {
    "camera-stall": ("fault", {"camera-stall"}),
    "frame-drop": ("holding", {"frame-interval"}),
    "tag-occluded": ("holding", {"tag-lost"}),
    "corner-outlier": ("holding", {"detection-outlier"}),
    "nan-depth": ("holding", {"depth-invalid"}),
    "robot-stream-frozen": ("fault", {"robot-link-stuck", "robot-state-stale"}),
    # a lost link must be reported as one: the controller's refusal of a client that silently reconnected
    # ("control-script-not-running", "robot-refused-command") is the defect the supervised link prevents
    "sockets-dropped": ("fault", {"robot-link-lost"}),
    "protective-stop": ("fault", {"protective-stop"}),
    "e-stop": ("fault", {"emergency-stop"}),
    # every tick overruns, and a slow tick also delays the next frame: the frame-interval rule (three late
    # frames) may end the run before five overruns in a row do; the overrun rule must have held it first
    "loop-overrun": ("holding", {"loop-overrun", "frame-interval"}),
}
HELD_BY = {"loop-overrun": "loop-overrun"}  # the rule the fault is named for held the arm, whatever ended it


def emulator_twist_speed(state: dict) -> float:
    """max(|v|, |ω|) of the TCP twist the emulator itself computes (not our kinematics)."""
    V = np.asarray(state["tcp_twist"], dtype=float)
    return max(float(np.linalg.norm(V[:3])), float(np.linalg.norm(V[3:])))


def rest_after(samples: list[tuple[float, float, float]], t: float, hold_s: float = 0.2) -> float | None:
    """The first time after t every joint is at rest and stays so for hold_s (None if never)."""
    after = [(ts, qd) for ts, qd, _ in samples if ts >= t]
    for i, (ts, qd) in enumerate(after):
        if qd > 1e-9 or after[-1][0] < ts + hold_s:
            continue
        window = itertools.takewhile(lambda sample, end=ts + hold_s: sample[0] <= end, after[i:])
        if max(q for _, q in window) <= 1e-9:
            return ts
    return None


@pytest.fixture(scope="module")
def results():
    with suite_on(HOST, REPO / "config" / "sim.yaml") as suite:
        # the test's own record of the arm, sampled apart from the suite's probe, with the emulator's twist
        with SpeedProbe(EmulatorLink(HOST), period_s=0.005, speed=emulator_twist_speed) as trace:
            by_name = {r.fault: r for r in suite.run()}
        yield by_name, suite, trace


@pytest.mark.parametrize("fault", FAULT_NAMES)
def test_fault_ends_in_standstill_within_the_bound(results, fault):
    """Judged on the test's own trace of the emulator (its joint speeds and its own TCP twist), against
    the bound the issue states: two frame periods + the RTDE watchdog period + braking from the speed the
    arm had, at the stop deceleration (speedStop(a) ramps |v| and |ω| down at a: ur_emulator/motion.py)."""
    by_name, suite, trace = results
    r = by_name[fault]
    assert not r.reason.startswith("run ended before the fault"), r
    config = suite.config
    v0 = trace.speed_before(r.t_fault)
    assert v0 > 0.02, (v0, r)  # the fault hit a moving arm
    rest = rest_after(trace.samples, r.t_fault)
    assert rest is not None, r  # standstill, and it stayed at rest
    bound_s = 2.0 / config.camera.rate_hz + 1.0 / config.robot.watchdog_hz + v0 / config.robot.stop_decel_m_s2
    assert rest - r.t_fault <= bound_s, (rest - r.t_fault, bound_s, r)
    # the bound on the reaction: braking as hard as a stop within 2 frame periods + watchdog period
    assert r.reaction_ms is not None and r.reaction_ms <= suite.reaction_bound_s * 1e3, r


@pytest.mark.parametrize("fault", sorted(EXPECTED))
def test_fault_final_state_and_reason(results, fault):
    r = results[0][fault]
    state, reasons = EXPECTED[fault]
    assert r.final_state == state, r
    assert r.end_reason in reasons, r
    if fault in HELD_BY:
        assert HELD_BY[fault] in r.reasons, r


def test_kill_9_of_vservo_serve_is_stopped_by_its_robot_link_child(results):
    r = results[0]["daemon-kill"]
    assert r.final_state == "killed"
    # the link child saw its parent die and stopped the program through the dashboard, before the
    # 100 ms RTDE watchdog would have
    assert r.reason == "controller: dashboard stop", r


def test_kill_9_of_vservo_run_is_stopped_by_its_robot_link_child(results):
    """`vservo run` holds its robot behind the supervised link too (issue 9 item 1): killed, its link
    child stops the program through the dashboard, before the 100 ms RTDE watchdog would have."""
    _, suite, _ = results
    r = FaultSuite(suite.config, suite.overrides, supervised=False).run_one("daemon-kill")
    assert r.standstill and r.within_bound, r
    assert r.reason == "controller: dashboard stop", r


def test_a_short_soak_of_random_goals_stays_within_every_limit():
    """`vservo bench soak` for 15 s (the 30-minute run is a benchmark): zero limit violations in the
    independent audit, and the audit did look at every commanded tick."""
    from vservo.sim_backends.harness.soak import soak

    config = load_config(REPO / "config" / "sim.yaml", [*SUITE_OVERRIDES[:2], "robot.host=127.0.0.72"])
    figures = soak(config, minutes=0.25, seed=1)
    assert figures["runs"] >= 2 and figures["converged"] >= 1, figures
    assert figures["ticks"] > 100, figures
    assert figures["limit_violations"] == 0, figures
    # the filter works at its limits: the audit's worst accel ratio reaches 1 (it is not vacuous)
    assert figures["worst_ratio_to_limit"]["linear-accel"] > 0.9, figures


def test_a_run_that_ended_before_its_fault_is_never_a_pass() -> None:
    """A run that converged or lost its tag before the injection tested nothing: at rest, within any
    bound, and still a failure of the suite (`vservo bench faults` exits 1 on it)."""
    from vservo.sim_backends.harness.faults.suite import EARLY_END, FaultResult

    def result(ended_early: bool) -> FaultResult:
        return FaultResult("camera-stall", stop_latency_ms=0.0, final_state="converged",
                           reason=f"{EARLY_END}: tag-lost" if ended_early else "frame-stale", standstill=True,
                           bound_ms=240.0, speed_at_fault=0.0, within_bound=True, ended_early=ended_early)

    assert result(ended_early=False).ok and result(ended_early=False).to_json()["ok"]
    assert not result(ended_early=True).ok and not result(ended_early=True).to_json()["ok"]

"""The fault-injection suite (issue 4, item 7) on the emulator and the rendered camera, with the robot
behind the supervised child-process link as `vservo serve` runs it: every fault ends in standstill —
judged from the emulator's own joint speeds, not from the daemon — within two frame periods plus the RTDE
watchdog period plus the braking time from the speed the arm had, in the state and with the reason the
fault calls for. One emulator and one suite run for the module (~55 s), a 15 s soak (~20 s)."""

from pathlib import Path

import pytest

from vservo.daemon.app.cell import sim_initial_q
from vservo.daemon.config import load_config
from vservo.sim_backends.harness.faults.suite import FAULT_NAMES, SUITE_OVERRIDES, FaultSuite
from vservo.sim_backends.ur_emulator.link import EmulatorProcess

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
    "sockets-dropped": ("fault", {"robot-link-lost", "control-script-not-running", "robot-refused-command"}),
    "protective-stop": ("fault", {"protective-stop"}),
    "e-stop": ("fault", {"emergency-stop"}),
    "loop-overrun": ("holding", {"loop-overrun"}),
}


@pytest.fixture(scope="module")
def results():
    overrides = [*SUITE_OVERRIDES, f"robot.host={HOST}", "sim.emulator.start=false"]
    config = load_config(REPO / "config" / "sim.yaml", overrides)
    with EmulatorProcess(HOST, initial_q=sim_initial_q(config, config.sim), unlock_delay=0.0):
        suite = FaultSuite(config, overrides)
        yield {r.fault: r for r in suite.run()}, suite


@pytest.mark.parametrize("fault", FAULT_NAMES)
def test_fault_ends_in_standstill_within_the_bound(results, fault):
    by_name, suite = results
    r = by_name[fault]
    assert not r.reason.startswith("run ended before the fault"), r
    assert r.speed_at_fault > 0.02, r  # the fault hit a moving arm
    assert r.standstill, r
    # two frame periods + the watchdog period, plus braking from speed_at_fault at the stop deceleration
    braking_ms = 1e3 * r.speed_at_fault / suite.config.robot.stop_decel_m_s2
    assert r.bound_ms == pytest.approx(2e3 / 30 + 1e3 / 10 + braking_ms, rel=1e-3)
    assert r.stop_latency_ms <= r.bound_ms, r
    # the bound on the reaction: braking as hard as a stop within 2 frame periods + watchdog period
    assert r.reaction_ms is not None and r.reaction_ms <= suite.reaction_bound_s * 1e3, r


@pytest.mark.parametrize("fault", sorted(EXPECTED))
def test_fault_final_state_and_reason(results, fault):
    r = results[0][fault]
    state, reasons = EXPECTED[fault]
    assert r.final_state == state, r
    assert r.end_reason in reasons, r


def test_kill_9_of_vservo_serve_is_stopped_by_its_robot_link_child(results):
    r = results[0]["daemon-kill"]
    assert r.final_state == "killed"
    # the link child saw its parent die and stopped the program through the dashboard, before the
    # 100 ms RTDE watchdog would have
    assert r.reason == "controller: dashboard stop", r


def test_kill_9_of_vservo_run_is_stopped_by_the_rtde_watchdog(results):
    """The in-process client of `vservo run` (no link child): the watchdog armed at connect stops it."""
    _, suite = results
    r = FaultSuite(suite.config, suite.overrides, supervised=False).run_one("daemon-kill")
    assert r.standstill and r.within_bound, r
    assert "RTDE watchdog" in r.reason, r
    assert r.stop_latency_ms >= 50.0, r  # 10 Hz: it trips 100 ms after the last kick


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

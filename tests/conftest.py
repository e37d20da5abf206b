"""Shared pytest fixtures.

UR controller emulators: each test module that needs one starts its own on a distinct 127.0.0.x so
modules can run in parallel (pytest-xdist, or several helpers at once). Addresses in use:
  127.0.0.2, .3, .4, .6  tests/test_ur_emulator.py (e-Series, side-by-side second, CB3, spare)
  127.0.0.5          tests/test_ur_robot_driver.py
  127.0.0.9          never served: the "unreachable robot" address
  127.0.0.41–.45     tests/test_closed_loop.py (one per start offset, then one per law)
  127.0.0.51         tests/test_calib_capture.py
  127.0.0.53, .54    tests/test_recording.py (record-then-replay, kill -9 of vservo run)
  127.0.0.59         tests/test_cli_bad_input.py (never served)
  127.0.0.60–.79     safety, service and fault-injection tests
  127.0.0.81–.85     tests/test_robot_models.py (model and TCP offset at connect)
  127.0.0.86, .87    tests/test_check_and_config.py (sim cell, silent robot)
  127.0.0.88         tests/test_serve_watchdog.py (watchdog pings during a reconnect)
  127.0.0.91         tests/test_closed_loop.py (the 120 Hz loop on the render process)
  127.0.0.92, .93    tests/test_render_process.py (.93 never served)
  127.0.0.96         tests/test_joint_mirror.py
  127.0.0.97         tests/test_child_command.py (the emulator started from a folder shadowing vservo)
  127.0.0.98         tests/test_wheel_install.py (the installed wheel's demo, inside and outside the checkout)
  127.0.0.101, .102  tests/test_full_disk.py (vservo run, vservo serve)
  127.0.0.103        tests/test_blockage.py (a UR3e beyond its reach)
  127.0.0.104        tests/test_recording_scene.py (the 3-D scene with a TCP offset, the layout's topics)
  127.0.0.105–.108   tests/test_planner_sim.py (ibvs and planned, a refused plan's summary, a slow plan)
  127.0.0.109        tests/test_shared_memory_full.py (a 1 MB /dev/shm)
  127.0.0.110        tests/test_emulator_watchdog.py (an emulator in the test's own process)
  127.0.0.111        tests/test_plots.py (a converged run with a TCP offset, plotted)
  127.0.0.112        tests/test_journal_logging.py (a sim run under journald)
  127.0.0.113        tests/test_live_view.py (a viewer joining a live run late)
  127.0.0.120        tests/test_collision_faults.py (the fault suite's collision cases)
  127.0.0.121        tests/test_check_and_config.py (vservo check of a start inside the clearance)
  127.0.0.130–.136   tests/test_eye_to_hand_sim.py (one per law on the fixed-camera cell; then ibvs-mean on
                     .130, the board on .131)
  127.0.0.137        tests/test_calib_fixed_sim.py (capture and hand-eye of the fixed camera)
  127.0.0.138        tests/test_eye_to_hand_sim.py (the relative task, vservo check, the fault suite)
  127.0.0.139        tests/test_recording.py (an eye-to-hand run recorded and replayed)
Pick a free address for a new module and add it here.

Property tests (hypothesis) draw the same examples on every run and machine (profile `ci`, the default),
so a verdict does not depend on the run; `pytest --hypothesis-profile explore` searches anew.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest
from hypothesis import settings

from vservo.sim_backends.ur_emulator.link import EmulatorProcess

settings.register_profile("ci", derandomize=True, database=None)
settings.register_profile("explore")
settings.load_profile("ci")


@pytest.fixture(scope="module")
def ur_emulator_factory() -> Iterator[Callable[..., EmulatorProcess]]:
    """`launch(host, profile="e-series", initial_q=None, unlock_delay=5.0)` starts an emulator process
    (waiting for READY) and stops it when the module's tests are done."""
    started: list[EmulatorProcess] = []

    def launch(host: str, **kw: object) -> EmulatorProcess:
        emu = EmulatorProcess(host, **kw).start()  # type: ignore[arg-type]
        started.append(emu)
        return emu

    yield launch
    for emu in started:
        emu.stop()


@pytest.fixture
def gate_margin(record_property: Callable[[str, object], None]) -> Callable[[str, float, float], None]:
    """`gate_margin(name, margin, at_least)` for a test of a quality gate: `margin` is the factor by which
    the case clears the gate's threshold on the side it must land (a case that must fail: its figure over
    the threshold; one that must pass: the threshold over its figure). Prints and records it (JUnit
    property `gate_margin:<name>`), and fails unless the case is decided by at least `at_least`, so that
    no other CPU's rounding can turn the outcome."""

    def check(name: str, margin: float, at_least: float) -> None:
        record_property(f"gate_margin:{name}", margin)
        print(f"gate margin {name}: {margin:.4g} (at least {at_least:g})")
        assert margin >= at_least, f"{name}: decided by a factor {margin:.4g} < {at_least:g}: not decisive"

    return check


@pytest.fixture
def replays_bit_for_bit() -> Callable[..., Any]:
    """`replays_bit_for_bit(path, summary)` for a run recorded on this machine: replay gives the same
    commands bit for bit, one per recorded frame, and notices a halved gain (the comparison can fail).
    Returns the recording's config."""

    def check(path: Any, summary: Any) -> Any:
        from dataclasses import replace

        from vservo.daemon.app.replay import recorded_config, replay
        from vservo.drivers.recording import read_recording

        rec = read_recording(path)
        report = replay(rec)
        assert report.comparison == "bitwise" and report.environment_differences == [], report
        assert report.commands == summary.iterations == report.frames, (summary, report)
        assert report.commands_match and report.raw_match and report.max_abs_diff == 0.0, report
        config = recorded_config(rec)
        other = replay(rec, replace(config, law=replace(config.law, gain=config.law.gain * 0.5)))
        # the law's twist differs at once; the safety filter's acceleration limit may hide it for a tick
        assert not other.raw_match and not other.commands_match and other.max_abs_diff > 0
        return config

    return check

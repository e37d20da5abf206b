"""`vservo bench perf --json` prints one object per stage with the documented keys; figures are printed,
never asserted (speed is not a test)."""

from __future__ import annotations

import json

import pytest

from vservo.daemon.cli import main
from vservo.servo.laws.registry import LAW_NAMES

KEYS = {"stage", "median_us", "p99_us", "ratio_to_numpy_ibvs"}


def _run(capsys, *args: str) -> list[dict]:
    assert main(["bench", "perf", "--json", "--no-cell", "--calls", "10", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_every_law_and_the_reference_have_median_p99_and_ratio(capsys):
    rows = _run(capsys, "--stage", "law")
    assert [r["stage"] for r in rows] == ["numpy-ibvs-reference", *(f"law:{n}" for n in LAW_NAMES),
                                         "law:ibvs:no-distortion"]
    for r in rows:
        assert set(r) >= KEYS
        assert 0 < r["median_us"] <= r["p99_us"] and r["ratio_to_numpy_ibvs"] > 0


def test_filter_pose_choice_and_pipeline_tick_stages(capsys):
    rows = {r["stage"]: r for r in _run(capsys, "--stage", "safety")}
    assert set(rows) == {"numpy-ibvs-reference", "safety:free-motion", "safety:near-singularity",
                         "safety:at-a-wall", "safety:collision", "safety:collision:near-table"}
    for name in ("safety:collision", "safety:collision:near-table"):  # a UR5e, tool, camera, 5 obstacles
        assert rows[name]["obstacles"] == 5 and rows[name]["ratio_to_filter_without"] > 0, rows[name]
    assert {r["stage"] for r in _run(capsys, "--stage", "pipeline-tick")} == {"numpy-ibvs-reference",
                                                                            "pipeline-tick"}


def test_the_planner_stages_time_a_plan_and_the_spline_evaluation(capsys):
    rows = {r["stage"]: r for r in _run(capsys, "--stage", "planner")}
    assert set(rows) == {"numpy-ibvs-reference", "planner:plan-known-N500", "planner:plan-unknown-N500",
                         "planner:spline-eval"}
    assert all(0 < r["median_us"] <= r["p99_us"] for r in rows.values())


def test_a_skipped_stage_says_why(capsys):
    rows = _run(capsys, "--stage", "e2e")
    e2e = next(r for r in rows if r["stage"] == "e2e:frame-to-speedL")
    assert e2e["median_us"] is None and e2e["skipped"] == "--no-cell"


@pytest.mark.parametrize("bad", [["--calls", "3"], ["--host", "10.0.0.1"]])
def test_bad_options_are_one_line_exit_2(capsys, bad):
    assert main(["bench", "perf", "--no-cell", *bad]) == 2
    assert capsys.readouterr().err.strip().startswith("vservo: error:")

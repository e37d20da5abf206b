"""Typed stop reasons (servo/stop_reason.py): every stop is a StopReason, nothing parses reason strings,
and the loop, the channel and the service call the Robot protocol instead of probing it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from vservo.servo.errors import HardwareError, InputError
from vservo.servo.safety.status import SafetyStatus
from vservo.servo.stop_reason import Outcome, StopCode, StopReason

REPO = Path(__file__).resolve().parents[1]
SERVICE_MODULES = ["daemon/loop.py", "daemon/command_channel.py", "daemon/serve.py", "daemon/pipeline.py",
                   "daemon/app/run.py", "daemon/api/control.py"]


def _calls(path: Path):
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Call):
            yield node


@pytest.mark.parametrize("module", SERVICE_MODULES)
def test_no_protocol_probing_with_getattr(module: str) -> None:
    probes = [n.lineno for n in _calls(REPO / module)
              if isinstance(n.func, ast.Name) and n.func.id == "getattr"]
    assert probes == [], f"{module}: getattr() at lines {probes}"


def _reason_string_ops(path: Path) -> list[int]:
    """Lines where a value named like a reason is taken apart as a string."""
    found = []
    for n in _calls(path):
        f = n.func
        if isinstance(f, ast.Attribute) and f.attr in ("startswith", "endswith", "split", "partition"):
            target = ast.unparse(f.value)
            if "reason" in target or "why" in target:
                found.append(n.lineno)
    return found


def test_no_code_parses_a_reason_string() -> None:
    offenders = {}
    for folder in ("daemon", "servo", "drivers", "sim_backends"):
        for path in (REPO / folder).rglob("*.py"):
            lines = _reason_string_ops(path)
            if lines:
                offenders[str(path.relative_to(REPO))] = lines
    assert offenders == {}


def test_every_stopping_safety_status_has_its_own_fault_or_hold_code() -> None:
    for status in SafetyStatus:
        if status.stops:
            reason = StopReason.from_safety(status, "x")
            assert reason.code.value == f"safety:{status.value}"
    assert StopReason.from_safety(SafetyStatus.ROBOT_NOT_READY).outcome is Outcome.FAULT
    assert StopReason.from_safety(SafetyStatus.SINGULARITY_HALT).outcome is Outcome.HOLD
    with pytest.raises(KeyError):  # a status that does not stop has no stop code: never a silent hold
        StopReason.from_safety(SafetyStatus.SPEED_CAPPED)


def test_labels_and_outcomes_of_errors() -> None:
    assert HardwareError("camera gone", reason="camera-stall").stop_reason.label == "hardware:camera-stall"
    assert HardwareError("camera gone", reason="camera-stall").stop_reason.outcome is Outcome.FAULT
    assert InputError("bad").stop_reason.code is StopCode.HARDWARE
    lost = HardwareError("link lost", reason="robot-link-lost").stop_reason
    assert lost.code is StopCode.ROBOT_LINK_LOST and lost.link_in_doubt
    # the robot link child's own frozen-stream latch is the loop's stale-state fault, link in doubt
    stale = HardwareError("stream frozen", reason="robot-state-stale").stop_reason
    assert stale.code is StopCode.ROBOT_STATE_STALE and stale.link_in_doubt and stale.outcome is Outcome.FAULT
    assert not StopReason(StopCode.TAG_LOST).link_in_doubt
    assert str(StopReason(StopCode.API_STOP, "operator stop")) == "api-stop: operator stop"
    assert {c.outcome for c in StopCode} == set(Outcome)


def test_a_refused_plan_is_its_own_code_and_no_fault() -> None:
    from vservo.servo.planning.planner import PlanningError

    why = PlanningError("no path keeps every point in view", reason="local-minimum").stop_reason
    assert why.code is StopCode.PLAN_REFUSED and why.label == "plan-refused:local-minimum"
    assert why.outcome is Outcome.HOLD

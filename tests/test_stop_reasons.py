"""Typed stop reasons (servo/stop_reason.py): every stop is a StopReason, nothing parses reason strings,
and the loop, the channel and the service call the Robot protocol instead of probing it."""

from __future__ import annotations

import ast
import re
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


# Names and expressions that hold a stop reason, a safety status or a text made from one. A value bound
# from such an expression (an assignment, a for or comprehension target) holds one too.
_REASONISH = re.compile(r"reason|\bwhy\b|\bstops\b|\bholds\b|\.label\b|stop_message|safety_status")
_STRING_OPS = ("split", "rsplit", "partition", "rpartition", "startswith", "endswith", "removeprefix",
               "removesuffix")


def _bound_names(target: ast.AST) -> list[str]:
    """The plain names a target binds (x, a tuple of them); not an attribute's or item's object."""
    if isinstance(target, ast.Name):
        return [target.id]
    if isinstance(target, ast.Tuple | ast.List | ast.Starred):
        inner = target.elts if not isinstance(target, ast.Starred) else [target.value]
        return [name for t in inner for name in _bound_names(t)]
    return []


def _reason_string_ops(path: Path) -> list[int]:
    """Lines where a stop reason (or a name bound from one, or an expression naming one) is taken apart
    as a string."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    tainted: set[str] = set()
    changed = True
    while changed:  # names bound from reasons, to a fixed point (a name bound from a tainted name)
        changed = False
        for node in ast.walk(tree):
            pairs: list[tuple[ast.AST, ast.AST]] = []
            if isinstance(node, ast.Assign):
                pairs = [(t, node.value) for t in node.targets]
            elif isinstance(node, ast.AnnAssign | ast.AugAssign) and node.value is not None:
                pairs = [(node.target, node.value)]
            elif isinstance(node, ast.For | ast.comprehension):
                pairs = [(node.target, node.iter)]
            for target, value in pairs:
                source = ast.unparse(value)
                if _REASONISH.search(source) or any(n.id in tainted for n in ast.walk(value)
                                                     if isinstance(n, ast.Name)):
                    new = set(_bound_names(target)) - tainted
                    if new:
                        tainted |= new
                        changed = True
    found = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) and n.func.attr in _STRING_OPS:
            receiver = n.func.value
            names = {x.id for x in ast.walk(receiver) if isinstance(x, ast.Name)}
            if _REASONISH.search(ast.unparse(receiver)) or names & tainted:
                found.append(n.lineno)
    return found


def test_no_code_parses_a_reason_string() -> None:
    offenders = {}
    for folder in ("daemon", "servo", "drivers", "sim_backends", "calib", "bench"):
        for path in (REPO / folder).rglob("*.py"):
            lines = _reason_string_ops(path)
            if lines:
                offenders[str(path.relative_to(REPO))] = lines
    assert offenders == {}


@pytest.mark.parametrize("code", [
    'target_holds = [h for h in holds if h.split(":")[0] in TARGET_HOLDS]',
    'for t, why in loop.stops:\n    kind = why.partition(":")[0]',
    'x = summary.stop_reason\nif x.startswith("safety"):\n    pass',
    'first = stops[0]\nname = first.split(":")[0]',
    'label = str(reason)\nhead, _, _ = label.partition(":")',
])
def test_the_parse_check_catches_a_split_of_any_reason(tmp_path, code: str) -> None:
    """The check above is no name match on 'reason': each of these takes a reason apart, through a
    comprehension, a loop, an attribute, an index or a str() of one, and each is caught."""
    path = tmp_path / "m.py"
    path.write_text(code + "\n")
    assert _reason_string_ops(path), code


def test_the_parse_check_leaves_other_strings_alone(tmp_path) -> None:
    path = tmp_path / "m.py"
    path.write_text('line = "a:b"\nkey, _, value = line.partition(":")\nparts = path.name.split(".")\n')
    assert _reason_string_ops(path) == []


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

"""One schema per kind of file, and the JSON Schema says what the loader does (servo/schema.py).

Every shipped config, scenario and board file loads and validates against its JSON Schema (jsonschema,
the reference validator). Then, key by key, values just inside and just outside each declared rule
(a bound, a length, a choice, a type) are put into the file: the schema and the loader must agree on
each, the loader judged by the line it writes for that key. Rules across keys (a workspace corner
below the other, a goal the camera faces) are the loader's alone: a value is only offered where it
keeps them."""

from __future__ import annotations

import copy
import dataclasses
import json
import subprocess
import sys
import types
import typing
from pathlib import Path

import jsonschema
import pytest
import yaml

from vservo.daemon.board_config import BoardConfig, read_board_file
from vservo.daemon.config import Config, config_from_dict
from vservo.daemon.config_tools import json_schema
from vservo.servo.errors import ConfigError, InputError
from vservo.servo.schema import file_fields
from vservo.sim_backends.scenario import SCENARIO_DIR, ScenarioFile, parse_scenario

REPO = Path(__file__).resolve().parents[1]
CONFIGS = [REPO / "config" / "sim.yaml", REPO / "config" / "cell-example.yaml"]
SCENARIOS = sorted(SCENARIO_DIR.glob("*.yaml"))
BOARDS = [REPO / "config" / "board_2x2.yaml"]


# keys whose edges break a rule across keys, which the loader checks and a JSON Schema does not express
ACROSS_KEYS = {
    "goal.camera_in_target.translation_m": "the goal in front of the tag, off its axis by 1 m at most",
    "goal.camera_in_target.rotation_uthetadeg": "the goal's angle at most 180° and facing the tag",
    "limits.horizon_s": "at least the control period and the braking time",
    "robot.q0_deg": "strictly inside the joint limits",
}


def _error_paths(errors) -> list[list]:
    """The paths of every error and of the alternatives an anyOf (an optional section) tried."""
    out = []
    for e in errors:
        out.append(list(e.absolute_path))
        out += _error_paths(e.context or [])
    return out


def _load(kind: str, data: dict) -> list[str]:
    """The loader's error lines for `data` of `kind` (empty when it loads)."""
    try:
        if kind == "config":
            config_from_dict(data, "f")
        elif kind == "scenario":
            parse_scenario(data, "f")
        else:
            path = Path("/tmp/_schema_board.yaml")  # read_board_file reads a path
            path.write_text(yaml.safe_dump(data))
            read_board_file(path)
    except (ConfigError, InputError) as exc:
        return [line.split(": ", 1)[1] for line in exc.message.splitlines()]
    return []


def _validator(kind: str) -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(json.loads(json.dumps(json_schema(kind))))


def _shipped(kind: str) -> list[Path]:
    return {"config": CONFIGS, "scenario": SCENARIOS, "board": BOARDS}[kind]


def _data(path: Path) -> dict:
    data = yaml.safe_load(path.read_text())
    target = data.get("target", {})
    if isinstance(target, dict) and isinstance(target.get("board"), str):  # a board file named by path
        target["board"] = yaml.safe_load((path.parent / target["board"]).read_text())
    return data


@pytest.mark.parametrize("kind", ["config", "scenario", "board"])
def test_every_shipped_file_loads_and_validates_against_its_schema(kind: str) -> None:
    validator = _validator(kind)
    for path in _shipped(kind):
        data = _data(path)
        assert _load(kind, data) == [], path
        assert list(validator.iter_errors(data)) == [], path


def _leaves(cls: type, data: dict, path: tuple = ()):
    """(key path, field, type) of every number, string, flag and vector a file of `cls` may give, under
    the sections `data` has (or whose defaults the class builds)."""
    hints = typing.get_type_hints(cls)
    for key, f in file_fields(cls).items():
        tp = hints[f.name]
        if typing.get_origin(tp) in (typing.Union, types.UnionType):
            tp = next(a for a in typing.get_args(tp) if a is not type(None))
        where = (*path, key)
        if dataclasses.is_dataclass(tp):
            if isinstance(data.get(key), dict):
                yield from _leaves(tp, data[key], where)
            continue
        if typing.get_origin(tp) is tuple and dataclasses.is_dataclass(typing.get_args(tp)[0]):
            items = data.get(key)
            if isinstance(items, list) and items and isinstance(items[0], dict):
                yield from _leaves(typing.get_args(tp)[0], items[0], (*where, 0))
            continue
        yield where, f, tp


def _candidates(f: dataclasses.Field, tp: object, current: object) -> list[tuple[object, bool]]:
    """(value, should it pass the key's own rules) just inside and just outside each rule."""
    m = f.metadata
    if typing.get_origin(tp) is tuple:
        n = m.get("length")
        item = typing.get_args(tp)[0]
        base = list(current) if isinstance(current, list) else [0.0] * (n if isinstance(n, int) else 3)
        out = [(base[:-1], False), ("x", False)] if isinstance(n, int) else [("x", False)]
        for value, ok in _candidates(dataclasses.field(metadata={**m, "length": None}), item, base[0]):
            out.append(([value, *base[1:]], ok))
        return out
    if typing.get_origin(tp) is typing.Literal:
        return [(typing.get_args(tp)[0], True), ("no-such-choice", False), (3, False)]
    if tp is bool:
        return [(True, True), ("yes", False)]
    if tp is str:
        choices = m.get("choices")
        return [(choices[0], True), ("no-such-choice", False), (3, False)] if choices else [(7, False)]
    if tp in (int, float):
        out: list[tuple[object, bool]] = [("x", False), (True, False), (2**60, False)]
        step = 1 if tp is int else 1e-6
        for name, inside, outside in (("ge", 0, -step), ("gt", step, 0), ("le", 0, step), ("lt", -step, 0)):
            bound = m.get(name)
            if bound is not None:
                out += [(bound + inside, True), (bound + outside, False)]
        if tp is int:
            out.append((1.5, False))
        return out
    return []


def _set(data: dict, path: tuple, value: object) -> dict:
    out = copy.deepcopy(data)
    node = out
    for key in path[:-1]:
        node = node.setdefault(key, {}) if isinstance(key, str) else node[key]
    node[path[-1]] = value
    return out


def _dotted(path: tuple) -> str:
    return "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in path).lstrip(".")


def _get(data: dict, path: tuple) -> object:
    node: object = data
    for key in path:
        if isinstance(key, int):
            node = node[key] if isinstance(node, list) and len(node) > key else None
        else:
            node = node.get(key) if isinstance(node, dict) else None
    return node


@pytest.mark.parametrize("kind", ["config", "scenario", "board"])
def test_the_schema_and_the_loader_agree_on_every_key(kind: str) -> None:
    cls = {"config": Config, "scenario": ScenarioFile, "board": BoardConfig}[kind]
    validator = _validator(kind)
    disagreements, checked = [], 0
    for path in _shipped(kind):
        base = _data(path)
        for where, f, tp in _leaves(cls, base):
            key = _dotted(where)
            for value, ok in _candidates(f, tp, _get(base, where)):
                data = _set(base, where, value)
                paths = _error_paths(validator.iter_errors(data))
                schema_ok = not any(p[:len(where)] == list(where) for p in paths)
                lines = _load(kind, data)
                loader_ok = not any(line.startswith((f"{key}:", f"{key}[")) for line in lines)
                if ok and key in ACROSS_KEYS:
                    continue  # an edge value that breaks a rule across keys (ACROSS_KEYS says which)
                if schema_ok != ok or loader_ok != ok:
                    disagreements.append((str(path.name), key, value, ok, schema_ok, loader_ok, lines[:1]))
                checked += 1
    assert checked > {"config": 300, "scenario": 60, "board": 15}[kind], checked
    assert disagreements == []


def test_config_schema_prints_each_kind(tmp_path) -> None:
    for kind in ("config", "scenario", "board"):
        proc = subprocess.run([sys.executable, "-m", "vservo", "config", "schema", "--of", kind],
                              capture_output=True, text=True, cwd=REPO, timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert json.loads(proc.stdout) == json.loads(json.dumps(json_schema(kind)))


def test_the_schema_lists_only_the_arms_the_loader_accepts() -> None:
    from vservo.servo.kinematics import MODELS, UNSUPPORTED

    models = json_schema("config")["properties"]["robot"]["properties"]["model"]["enum"]
    assert set(models) == set(MODELS) and not set(models) & set(UNSUPPORTED)
    for name in UNSUPPORTED:
        assert any("is not supported" in line for line in _load("config", {"robot": {"model": name}}))

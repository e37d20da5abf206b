"""`vservo config schema` and `vservo config show`: the config dataclasses (daemon/config.py) as a JSON
Schema for editors, and an effective config (file + --set + defaults) printed as YAML with each key's
unit. Units follow the key names (config units: metres, seconds, degrees)."""

from __future__ import annotations

from typing import Any

import yaml

from vservo.daemon.config import Config
from vservo.servo import schema
from vservo.servo.schema import key_unit


def unit_of(key: str) -> str | None:
    """The unit of a config key (by its name, as the file gives it)."""
    return key_unit(key)


def file_kinds() -> dict[str, tuple[type, str]]:
    """The kinds of file vservo reads through servo/schema.py: (settings class, title) by name."""
    from vservo.daemon.board_config import BoardConfig
    from vservo.sim_backends.scenario import ScenarioFile

    return {"config": (Config, "vservo cell config"), "scenario": (ScenarioFile, "vservo scenario"),
            "board": (BoardConfig, "vservo board of markers")}


def json_schema(kind: str = "config") -> dict:
    """JSON Schema (draft 2020-12) of a cell config (or a scenario, or a board file): types, bounds, vector
    lengths, choices, defaults, units and help texts in the file's terms (servo/schema.py); unknown keys
    are refused, as the loader does."""
    cls, title = file_kinds()[kind]
    return schema.json_schema(cls, title=title)


def effective(config: Config) -> dict:
    """The config as its file would give it: file keys, file units (degrees)."""
    return schema.file_values(config)


def show(config: Config) -> str:
    """The effective config as YAML, each leaf with its unit as a trailing comment, then the collision
    model the safety filter builds from it (as comments: the arm's capsules, the cell's shapes, the
    pairs it checks and those it does not)."""
    lines = [f"# effective config of {config.source} (defaults, file, --set)"]
    _emit(effective(config), 0, lines)
    lines.append(f"# collision model of the {config.robot.model} in this cell (docs/collision.md):")
    lines += [f"#   {line}" for line in collision_model_lines(config)]
    return "\n".join(lines) + "\n"


def collision_model_lines(config: Config) -> list[str]:
    """CollisionModel.describe() of the config's arm, cell and clearance."""
    from vservo.servo.collision.model import collision_model

    return collision_model(config.robot.model, config.cell, config.limits.clearance_m).describe()


def _scalar(value: Any) -> str:
    return yaml.safe_dump(value, default_flow_style=True, width=10**6).strip().removesuffix("\n...").strip()


def _emit(data: dict, indent: int, lines: list[str]) -> None:
    pad = "  " * indent
    for key, value in data.items():
        if isinstance(value, dict) and value:
            lines.append(f"{pad}{key}:")
            _emit(value, indent + 1, lines)
            continue
        unit = unit_of(key)
        text = _scalar(list(value) if isinstance(value, tuple) else value)
        lines.append(f"{pad}{key}: {text}" + (f"  # {unit}" if unit and value is not None else ""))

"""`vservo config schema` and `vservo config show`: the config dataclasses (daemon/config.py) as a JSON
Schema for editors, and an effective config (file + --set + defaults) printed as YAML with each key's
unit. Units follow the key names (config units: metres, seconds, degrees)."""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, Literal, get_args, get_origin, get_type_hints

import yaml

from vservo.daemon.config import Config

# key suffix -> unit, longest first
_UNITS = (("_deg_s2", "deg/s²"), ("_m_s2", "m/s²"), ("_deg_s", "deg/s"), ("_m_s", "m/s"),
          ("_uthetadeg", "deg (θu)"), ("_deg", "deg"), ("_hz", "Hz"), ("_px", "px"), ("_s", "s"), ("_m", "m"))


def unit_of(key: str) -> str | None:
    return next((unit for suffix, unit in _UNITS if key.endswith(suffix)), None)


def _schema_of(tp: Any, meta: typing.Mapping[str, Any], default: Any) -> dict:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        return {"anyOf": [_schema_of(args[0], meta, default), {"type": "null"}]}
    if origin is Literal:
        return {"enum": list(get_args(tp))}
    if dataclasses.is_dataclass(tp):
        return json_schema(tp)
    if origin is tuple:
        out: dict = {"type": "array", "items": _schema_of(get_args(tp)[0], meta, None)}
        if meta.get("length") is not None:
            out["minItems"] = out["maxItems"] = meta["length"]
        return out
    if origin is dict:
        return {"type": "object"}
    if tp is bool:
        return {"type": "boolean"}
    if tp in (int, float):
        out = {"type": "integer" if tp is int else "number"}
        for key, name in (("ge", "minimum"), ("gt", "exclusiveMinimum"), ("le", "maximum")):
            if meta.get(key) is not None:
                out[name] = meta[key]
        return out
    if tp is str:
        return {"type": "string"}
    raise TypeError(f"schema type {tp!r} is not supported")


def json_schema(cls: type = Config) -> dict:
    """JSON Schema (draft 2020-12) of a config dataclass: types, bounds, vector lengths, choices,
    defaults, units and help texts; unknown keys are refused, as the loader does."""
    hints = get_type_hints(cls)
    props: dict[str, dict] = {}
    for f in dataclasses.fields(cls):
        if f.name == "source":
            continue
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else dataclasses.MISSING)
        prop = _schema_of(hints[f.name], f.metadata, default)
        if default is not dataclasses.MISSING and not dataclasses.is_dataclass(default):
            prop["default"] = list(default) if isinstance(default, tuple) else default
        notes = [n for n in (f.metadata.get("help"), unit_of(f.name) and f"unit: {unit_of(f.name)}") if n]
        if notes:
            prop["description"] = "; ".join(notes)
        props[f.name] = prop
    out = {"type": "object", "properties": props, "additionalProperties": False}
    if cls is Config:
        out = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": "vservo cell config",
               **out}
    return out


def effective(config: Config) -> dict:
    data = dataclasses.asdict(config)
    data.pop("source", None)
    return data


def show(config: Config) -> str:
    """The effective config as YAML, each leaf with its unit as a trailing comment."""
    lines = [f"# effective config of {config.source} (defaults, file, --set)"]
    _emit(effective(config), 0, lines)
    return "\n".join(lines) + "\n"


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

"""A small typed loader for YAML configs: dataclasses describe the schema, `load_into` checks every key
and value and raises ConfigError naming the file and the dotted key. No silent defaults for unknown keys."""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

import yaml

from vservo.servo.errors import ConfigError

T = TypeVar("T")


def spec(*, length: int | None = None, ge: float | None = None, gt: float | None = None,
         le: float | None = None, default: Any = dataclasses.MISSING,
         default_factory: Any = dataclasses.MISSING, help: str = "") -> Any:
    """A dataclass field with validation metadata (vector length, bounds)."""
    meta = {"length": length, "ge": ge, "gt": gt, "le": le, "help": help}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def read_yaml(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}: not valid YAML{where}: {problem}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of sections at the top level")
    return data


def load_into(cls: type[T], data: Any, source: str, prefix: str = "") -> T:
    """Builds dataclass `cls` from `data`, validating recursively."""
    where = prefix or "(top level)"
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: {where}: expected a mapping, got {type(data).__name__}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        key = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise ConfigError(f"{source}: {key}: unknown key (expected one of: {', '.join(fields)})")
    values = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{source}: {key}: required key is missing")
            continue
        values[name] = _convert(hints[name], data[name], source, key, f.metadata)
    return cls(**values)


def _convert(tp: Any, value: Any, source: str, key: str, meta: typing.Mapping[str, Any]) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(args[0], value, source, key, meta)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise ConfigError(f"{source}: {key}: {value!r} is not one of {', '.join(map(str, choices))}")
        return value
    if dataclasses.is_dataclass(tp):
        return load_into(tp, value, source, key)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{source}: {key}: expected a list, got {value!r}")
        n = meta.get("length")
        if n is not None and len(value) != n:
            raise ConfigError(f"{source}: {key}: expected {n} values, got {len(value)}")
        item = get_args(tp)[0]
        return tuple(_convert(item, v, source, f"{key}[{i}]", meta) for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: {key}: expected a mapping, got {value!r}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{source}: {key}: expected true or false, got {value!r}")
        return value
    if tp in (int, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{source}: {key}: expected a number, got {value!r}")
        if tp is int and not float(value).is_integer():
            raise ConfigError(f"{source}: {key}: expected an integer, got {value!r}")
        number = tp(value)
        if not math.isfinite(number):
            raise ConfigError(f"{source}: {key}: must be finite, got {value!r}")
        _check_bounds(number, source, key, meta)
        return number
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{source}: {key}: expected a string, got {value!r}")
        return value
    raise TypeError(f"schema type {tp!r} for {key} is not supported")


def _check_bounds(number: float, source: str, key: str, meta: typing.Mapping[str, Any]) -> None:
    if meta.get("ge") is not None and number < meta["ge"]:
        raise ConfigError(f"{source}: {key}: must be >= {meta['ge']}, got {number}")
    if meta.get("gt") is not None and number <= meta["gt"]:
        raise ConfigError(f"{source}: {key}: must be > {meta['gt']}, got {number}")
    if meta.get("le") is not None and number > meta["le"]:
        raise ConfigError(f"{source}: {key}: must be <= {meta['le']}, got {number}")

"""A small typed loader for YAML configs: dataclasses describe the schema, `load_into` checks every key
and value and raises ConfigError naming the file and the dotted key. No silent defaults for unknown keys."""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from vservo.drivers import yaml_file
from vservo.servo.errors import ConfigError, excerpt, shown, shown_key

T = TypeVar("T")


def spec(*, length: int | None = None, ge: float | None = None, gt: float | None = None,
         le: float | None = None, default: Any = dataclasses.MISSING,
         default_factory: Any = dataclasses.MISSING, help: str = "") -> Any:
    """A dataclass field with validation metadata (vector length, bounds)."""
    meta = {"length": length, "ge": ge, "gt": gt, "le": le, "help": help}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def read_yaml(path: str | Path, what: str = "config file") -> dict:
    """A config (or calibration, or board) file as a mapping: bounded, UTF-8, no duplicate keys
    (drivers/yaml_file)."""
    data = yaml_file.read_yaml(path, what, error=ConfigError)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of sections at the top level")
    return data


def resolve_beside(name: str, config_path: Path) -> Path:
    """A file named in a config: `~` expanded, a relative path taken from the config file's folder."""
    path = Path(name).expanduser()
    return path if path.is_absolute() else (config_path.parent / path).resolve()


class _InvalidError(Exception):
    """One wrong value; load_into collects them so that a file's errors are reported all at once."""


def load_into(cls: type[T], data: Any, source: str, prefix: str = "") -> T:
    """Builds dataclass `cls` from `data`, validating recursively. Every wrong key or value of `data` is
    reported in one ConfigError, one line each: `<source>: <dotted key>: <what is wrong>`."""
    errors: list[str] = []
    try:
        result = _load(cls, data, source, prefix, errors)
    except _InvalidError as exc:
        errors.append(str(exc))
    if errors:
        raise ConfigError("\n".join(errors))
    return result


def _load(cls: type[T], data: Any, source: str, prefix: str, errors: list[str]) -> T:
    where = prefix or "(top level)"
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise _InvalidError(f"{source}: {where}: expected a mapping, got {type(data).__name__}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    errors += _unknown_key_errors(sorted(set(data) - set(fields), key=str), len(data), fields, source, prefix)
    values = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                errors.append(f"{source}: {key}: required key is missing")
            continue
        try:
            values[name] = _convert(hints[name], data[name], source, key, f.metadata, errors)
        except _InvalidError as exc:
            errors.append(str(exc))
    if errors:
        return None  # type: ignore[return-value]  # never built: load_into raises
    return cls(**values)


MAX_UNKNOWN_KEYS = 3  # reported one line each; more are counted


def _unknown_key_errors(unknown: list, n_keys: int, fields: typing.Iterable[str], source: str,
                        prefix: str) -> list[str]:
    """One line per unknown key, at most MAX_UNKNOWN_KEYS of them, keys quoted as short excerpts; a
    mapping none of whose keys is known (not this kind of file at all: a password file, say) in one line
    quoting only its first key."""
    where, expected = prefix or "(top level)", f"expected one of: {', '.join(fields)}"
    if len(unknown) > 1 and len(unknown) == n_keys:
        return [f"{source}: {where}: none of its {n_keys} keys is known ({expected}; the first: "
                f"{excerpt(unknown[0])})"]
    lines = [f"{source}: {_dotted(prefix, name)}: unknown key ({expected})"
             for name in unknown[:MAX_UNKNOWN_KEYS]]
    if len(unknown) > MAX_UNKNOWN_KEYS:
        more = len(unknown) - MAX_UNKNOWN_KEYS
        lines.append(f"{source}: {where}: and {more} more unknown key{'s' if more > 1 else ''}")
    return lines


def _dotted(prefix: str, name: object) -> str:
    return f"{prefix}.{shown_key(name)}" if prefix else shown_key(name)


def _convert(tp: Any, value: Any, source: str, key: str, meta: typing.Mapping[str, Any],
             errors: list[str]) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(args[0], value, source, key, meta, errors)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            names = ", ".join(map(str, choices))
            raise _InvalidError(f"{source}: {key}: {shown(value)} is not one of {names}")
        return value
    if dataclasses.is_dataclass(tp):
        return _load(tp, value, source, key, errors)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise _InvalidError(f"{source}: {key}: expected a list, got {shown(value)}")
        n = meta.get("length")
        if n is not None and len(value) != n:
            raise _InvalidError(f"{source}: {key}: expected {n} values, got {len(value)}")
        item = get_args(tp)[0]
        return tuple(_convert(item, v, source, f"{key}[{i}]", meta, errors) for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, dict):
            raise _InvalidError(f"{source}: {key}: expected a mapping, got {shown(value)}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise _InvalidError(f"{source}: {key}: expected true or false, got {shown(value)}")
        return value
    if tp in (int, float):
        number = _number(tp, value, source, key)
        _check_bounds(number, source, key, meta)
        return number
    if tp is str:
        if not isinstance(value, str):
            raise _InvalidError(f"{source}: {key}: expected a string, got {shown(value)}")
        return value
    raise TypeError(f"schema type {tp!r} for {key} is not supported")


MAX_MAGNITUDE = 2**53  # every integer up to it is exact as a float: bounds and SI conversions stay exact


def _number(tp: type, value: Any, source: str, key: str) -> int | float:
    """`value` as a finite `tp` (int or float) of magnitude at most MAX_MAGNITUDE (an int of 400 digits
    has no float; a float beyond 2**53 no longer counts units)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _InvalidError(f"{source}: {key}: expected a number, got {shown(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise _InvalidError(f"{source}: {key}: must be finite, got {shown(value)}")
    if abs(value) > MAX_MAGNITUDE:
        digits = f"{len(str(abs(value)))} digits" if isinstance(value, int) else shown(value)
        raise _InvalidError(f"{source}: {key}: out of range ({digits}; at most 2**53 in magnitude)")
    if tp is int and not float(value).is_integer():
        raise _InvalidError(f"{source}: {key}: expected an integer, got {shown(value)}")
    return tp(value)


def _check_bounds(number: float, source: str, key: str, meta: typing.Mapping[str, Any]) -> None:
    if meta.get("ge") is not None and number < meta["ge"]:
        raise _InvalidError(f"{source}: {key}: must be >= {meta['ge']}, got {number}")
    if meta.get("gt") is not None and number <= meta["gt"]:
        raise _InvalidError(f"{source}: {key}: must be > {meta['gt']}, got {number}")
    if meta.get("le") is not None and number > meta["le"]:
        raise _InvalidError(f"{source}: {key}: must be <= {meta['le']}, got {number}")

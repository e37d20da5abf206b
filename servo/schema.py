"""Settings declared once, on the dataclass that uses them: type, bounds, choices, the unit a file gives
them in and one line of meaning. `load` builds such a dataclass from a parsed file (a cell config, a
scenario, a board) and reports every wrong key and value at once, one line each (`<file>: <dotted
key>: <what is wrong>`); `json_schema` describes the same rules for editors.

Units. A field holds SI (m, s, rad); `setting(unit="deg")` (or "deg/s", "deg/s²", "mm") says the file
gives it in that unit, under the file key `key` (default: the field's name with its SI unit suffix
replaced, `joint_margin_rad` -> `joint_margin_deg`). Bounds and defaults in messages, `config show` and
the JSON Schema are in the file's unit; the loader converts on load.

Checks across fields live on the class: a `problems()` method yields (file key, what is wrong) pairs,
the key relative to the object ("" for the object itself). The loader runs it on every object it built,
and `validate(obj)` (called from `__post_init__`) makes direct construction check the same.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import types
import typing
from collections.abc import Callable, Iterator, Mapping
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from vservo.servo.errors import ConfigError, excerpt, shown, shown_key

T = TypeVar("T")

# file unit -> (field unit, factor: field value = file value × factor)
UNITS: dict[str, tuple[str, float]] = {
    "deg": ("rad", math.pi / 180.0), "deg/s": ("rad/s", math.pi / 180.0),
    "deg/s²": ("rad/s²", math.pi / 180.0), "mm": ("m", 1e-3),
}
_SUFFIX = {"deg": ("_rad", "_deg"), "deg/s": ("_rad_s", "_deg_s"), "deg/s²": ("_rad_s2", "_deg_s2"),
           "mm": ("_m", "_mm")}
# the unit a file key's suffix names, longest first (for keys without a declared unit)
_KEY_UNITS = (("_deg_s2", "deg/s²"), ("_m_s2", "m/s²"), ("_deg_s", "deg/s"), ("_m_s", "m/s"),
              ("_uthetadeg", "deg (θu)"), ("_deg", "deg"), ("_hz", "Hz"), ("_px", "px"), ("_mm", "mm"),
              ("_s", "s"), ("_m", "m"))


def key_unit(key: str) -> str | None:
    """The unit a file key names by its suffix (`max_linear_m_s` -> m/s), None for a plain number."""
    return next((unit for suffix, unit in _KEY_UNITS if key.endswith(suffix)), None)


def setting(*, default: Any = dataclasses.MISSING, default_factory: Any = dataclasses.MISSING,
            ge: float | None = None, gt: float | None = None, le: float | None = None,
            lt: float | None = None, length: int | tuple[int, int] | None = None,
            choices: tuple | None = None, refuse: Callable[[Any], str] | None = None,
            unit: str | None = None, key: str | None = None, help: str = "", file: bool = True,
            code_values: tuple = ()) -> Any:
    """A dataclass field with its rules. Bounds are in the file's unit. `length`: a vector's length, or a
    (min, max) count for a list. `choices`: the values a string may take; `refuse(value)` words the
    refusal of another one. `file=False`: set by code, not by files (absent from the schema).
    `code_values`: values code may set beyond the rules (math.inf: a limit switched off), files never."""
    if unit is not None and unit not in UNITS:
        raise ValueError(f"unit {unit!r} is not one of {', '.join(UNITS)}")
    meta = {"ge": ge, "gt": gt, "le": le, "lt": lt, "length": length, "choices": choices, "refuse": refuse,
            "unit": unit, "key": key, "help": help, "file": file, "code_values": code_values}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def file_key(f: dataclasses.Field) -> str:
    """The key a file gives field `f` under."""
    if f.metadata.get("key"):
        return f.metadata["key"]
    unit = f.metadata.get("unit")
    if unit is None:
        return f.name
    si, filed = _SUFFIX[unit]
    return f.name[: -len(si)] + filed if f.name.endswith(si) else f.name


def _factor(f: dataclasses.Field) -> float:
    unit = f.metadata.get("unit")
    return 1.0 if unit is None else UNITS[unit][1]


def file_fields(cls: type) -> dict[str, dataclasses.Field]:
    """The fields a file may give, by their file key."""
    return {file_key(f): f for f in dataclasses.fields(cls) if f.metadata.get("file", True)}


class SettingsError(ConfigError):
    """Values that break a class's rules: (dotted key, what is wrong) pairs; the message has one line each
    (the loader prefixes the file and the section)."""

    def __init__(self, problems: list[tuple[str, str]], source: str = "") -> None:
        self.problems = problems
        lead = f"{source}: " if source else ""
        super().__init__("\n".join(f"{lead}{k}: {m}" if k else f"{lead}{m}" for k, m in problems))


def validate(obj: object) -> None:
    """Checks a settings object made in code as the loader checks a file: each file field against its
    own rules (type, bounds, choices), then `obj.problems()`; SettingsError when anything is wrong. For
    `__post_init__`."""
    found = list(field_problems(obj))
    if not found and hasattr(obj, "problems"):
        found = list(obj.problems())
    if found:
        raise SettingsError(found)


def field_problems(obj: object) -> Iterator[tuple[str, str]]:
    """(file key, what is wrong) for each file field of `obj` that breaks its declared rules, its value
    taken back to the file's unit (nested settings objects check themselves)."""
    hints = get_type_hints(type(obj))
    for key, f in file_fields(type(obj)).items():
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value) or (isinstance(value, tuple) and value
                                               and dataclasses.is_dataclass(value[0])):
            continue
        if value in f.metadata.get("code_values", ()):
            continue
        try:
            # in the file's unit to 9 decimals: 1000 deg/s² there and back is 1000.0000000000001
            _convert(hints[f.name], _in_file_units(value, _factor(f)), "", key, f.metadata, 1.0, [])
        except _InvalidError as exc:
            yield key, str(exc)


def load(cls: type[T], data: Any, source: str, prefix: str = "", *, si: bool = False) -> T:
    """`cls` built from `data` (a parsed mapping), every wrong key and value reported in one ConfigError,
    one line each. `si`: `data` is what si_values wrote (field names, SI values: a recording's copy of
    the settings, read back bit for bit), not a file."""
    errors: list[str] = []
    result = _load(cls, data, source, prefix, errors, si)
    if errors:
        raise ConfigError("\n".join(errors))
    return result


def _join(prefix: str, key: str) -> str:
    if not key:
        return prefix
    if key.startswith("["):
        return prefix + key
    return f"{prefix}.{key}" if prefix else key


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
    lines = [f"{source}: {_join(prefix, shown_key(name))}: unknown key ({expected})"
             for name in unknown[:MAX_UNKNOWN_KEYS]]
    if len(unknown) > MAX_UNKNOWN_KEYS:
        more = len(unknown) - MAX_UNKNOWN_KEYS
        lines.append(f"{source}: {where}: and {more} more unknown key{'s' if more > 1 else ''}")
    return lines


class _InvalidError(Exception):
    """One wrong value (its key is added where it is caught)."""


def _load(cls: type[T], data: Any, source: str, prefix: str, errors: list[str], si: bool = False) -> T:
    where = prefix or "(top level)"
    if data is None:
        data = {}
    if not isinstance(data, dict):
        errors.append(f"{source}: {where}: expected a mapping, got {shown(data)}")
        return None  # type: ignore[return-value]
    hints = get_type_hints(cls)
    fields = {f.name: f for f in file_fields(cls).values()} if si else file_fields(cls)
    n_before = len(errors)
    unknown = sorted(set(data) - set(fields), key=str)
    errors += _unknown_key_errors(unknown, len(data), fields, source, prefix)
    if len(unknown) > 1 and len(unknown) == len(data):
        return None  # type: ignore[return-value]  # not this kind of file: its one line says so
    values = {}
    for key, f in fields.items():
        full = _join(prefix, key)
        if key not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                errors.append(f"{source}: {full}: required key is missing")
            continue
        try:
            values[f.name] = _convert(hints[f.name], data[key], source, full, f.metadata, _factor(f), errors,
                                      si)
        except _InvalidError as exc:
            errors.append(f"{source}: {full}: {exc}")
    if len(errors) > n_before:
        return None  # type: ignore[return-value]  # never returned: load raises
    try:
        obj = cls(**values)
    except SettingsError as exc:  # __post_init__'s validate
        errors.extend(f"{source}: {_join(prefix, k)}: {m}" if _join(prefix, k) else f"{source}: {m}"
                      for k, m in exc.problems)
        return None  # type: ignore[return-value]
    if hasattr(obj, "problems"):  # (a class that validates itself on init finds nothing more here)
        errors.extend(f"{source}: {_join(prefix, k) or where}: {m}" for k, m in obj.problems())
    return obj


def _convert(tp: Any, value: Any, source: str, key: str, meta: Mapping[str, Any], factor: float,
             errors: list[str], si: bool = False) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(args[0], value, source, key, meta, factor, errors, si)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices or isinstance(value, bool):
            raise _InvalidError(f"{shown(value)} is not one of {', '.join(map(str, choices))}")
        return value
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return _load(tp, value, source, key, errors, si)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise _InvalidError(f"expected a list, got {shown(value)}")
        n = meta.get("length")
        if isinstance(n, int) and len(value) != n:
            raise _InvalidError(f"expected {n} values, got {len(value)}")
        if isinstance(n, tuple) and not n[0] <= len(value) <= n[1]:
            raise _InvalidError(f"expected {n[0]} to {n[1]} items, got {len(value)}")
        item = get_args(tp)[0]
        item_meta = {**meta, "length": None} if not dataclasses.is_dataclass(item) else {}
        out = []
        for i, v in enumerate(value):
            try:
                out.append(_convert(item, v, source, f"{key}[{i}]", item_meta, factor, errors, si))
            except _InvalidError as exc:
                errors.append(f"{source}: {key}[{i}]: {exc}")
        return tuple(out)
    if origin is dict:
        if not isinstance(value, dict):
            raise _InvalidError(f"expected a mapping, got {shown(value)}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise _InvalidError(f"expected true or false, got {shown(value)}")
        return value
    if tp in (int, float):
        if tp is int or factor == 1.0:
            return _number(tp, value, meta)
        if si:  # an SI value: its bounds are the file's, in the file's unit
            _number(tp, _in_file_units(value, factor) if isinstance(value, float) else value, meta)
            return float(value)
        return _number(tp, value, meta) * factor
    if tp is str:
        if not isinstance(value, str):
            raise _InvalidError(f"expected a string, got {shown(value)}")
        allowed = meta.get("choices")
        if allowed and value not in allowed:
            refuse = meta.get("refuse")
            raise _InvalidError(refuse(value) if refuse
                                else f"{shown(value)} is not one of {', '.join(allowed)}")
        return value
    raise TypeError(f"schema type {tp!r} for {key} is not supported")


MAX_MAGNITUDE = 2**53  # every integer up to it is exact as a float: bounds and SI conversions stay exact


def _number(tp: type, value: Any, meta: Mapping[str, Any]) -> Any:
    """`value` as a finite `tp` (int or float) of magnitude at most MAX_MAGNITUDE (an int of 400 digits
    has no float; a float beyond 2**53 no longer counts units), within its bounds (file units)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _InvalidError(f"expected a number, got {shown(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise _InvalidError(f"must be finite, got {shown(value)}")
    if abs(value) > MAX_MAGNITUDE:
        digits = f"{len(str(abs(value)))} digits" if isinstance(value, int) else shown(value)
        raise _InvalidError(f"out of range ({digits}; at most 2**53 in magnitude)")
    if tp is int and not float(value).is_integer():
        raise _InvalidError(f"expected an integer, got {shown(value)}")
    number = tp(value)
    checks = (("ge", ">=", operator.ge), ("gt", ">", operator.gt), ("le", "<=", operator.le),
              ("lt", "<", operator.lt))
    for name, op, holds in checks:
        bound = meta.get(name)
        if bound is not None and not holds(number, bound):
            raise _InvalidError(f"must be {op} {bound}, got {number}")
    return number


# ------------------------------------------------------------------------------------------ JSON Schema
def _in_file_units(value: Any, factor: float) -> Any:
    """A field's value in the file's unit, to 9 decimals (what a person reads, and what bounds compare:
    a unit there and back is off by an ulp)."""
    if isinstance(value, tuple | list):
        return [_in_file_units(v, factor) for v in value]
    if isinstance(value, float) and factor != 1.0:
        return round(value / factor, 9)
    return value


def _schema_of(tp: Any, meta: Mapping[str, Any]) -> dict:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        return {"anyOf": [_schema_of(args[0], meta), {"type": "null"}]}
    if origin is Literal:
        return {"enum": list(get_args(tp))}
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return json_schema(tp)
    if origin is tuple:
        item = get_args(tp)[0]
        out: dict = {"type": "array",
                     "items": _schema_of(item, {**meta, "length": None} if not dataclasses.is_dataclass(item)
                                         else {})}
        n = meta.get("length")
        if isinstance(n, int):
            out["minItems"] = out["maxItems"] = n
        elif isinstance(n, tuple):
            out["minItems"], out["maxItems"] = n
        return out
    if origin is dict:
        return {"type": "object"}
    if tp is bool:
        return {"type": "boolean"}
    if tp in (int, float):
        out = {"type": "integer" if tp is int else "number"}
        for key, name in (("ge", "minimum"), ("gt", "exclusiveMinimum"), ("le", "maximum"),
                          ("lt", "exclusiveMaximum")):
            if meta.get(key) is not None:
                out[name] = meta[key]
        if "minimum" not in out and "exclusiveMinimum" not in out:
            out["minimum"] = -MAX_MAGNITUDE
        if "maximum" not in out and "exclusiveMaximum" not in out:
            out["maximum"] = MAX_MAGNITUDE
        return out
    if tp is str:
        return {"type": "string", **({"enum": list(meta["choices"])} if meta.get("choices") else {})}
    raise TypeError(f"schema type {tp!r} is not supported")


def json_schema(cls: type, title: str | None = None) -> dict:
    """JSON Schema (draft 2020-12) of a settings dataclass: types, bounds, lengths, choices, defaults and
    units in the file's terms, each key's meaning; unknown keys are refused, as the loader does. A class
    may add rules across its fields with a `json_schema_extra()` classmethod."""
    hints = get_type_hints(cls)
    props: dict[str, dict] = {}
    required = []
    for key, f in file_fields(cls).items():
        prop = _schema_of(hints[f.name], f.metadata)
        if f.default is not dataclasses.MISSING and not dataclasses.is_dataclass(f.default):
            prop["default"] = _in_file_units(f.default, _factor(f))
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            required.append(key)
        unit = f.metadata.get("unit") or key_unit(key)
        notes = [n for n in (f.metadata.get("help"), unit and f"unit: {unit}") if n]
        if notes:
            prop["description"] = "; ".join(notes)
        props[key] = prop
    out: dict = {"type": "object", "properties": props, "additionalProperties": False}
    if required:
        out["required"] = required
    if hasattr(cls, "json_schema_extra"):
        out.update(cls.json_schema_extra())
    if title is not None:
        out = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, **out}
    return out


def si_values(obj: object) -> dict:
    """A settings object as `load(..., si=True)` reads it back bit for bit: field names, SI values."""
    out: dict[str, Any] = {}
    for f in file_fields(type(obj)).values():
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = si_values(value)
        elif isinstance(value, tuple) and value and dataclasses.is_dataclass(value[0]):
            out[f.name] = [si_values(v) for v in value]
        else:
            out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def file_values(obj: object) -> dict:
    """A settings object as its file would give it: file keys, file units (for `config show`)."""
    out: dict[str, Any] = {}
    for key, f in file_fields(type(obj)).items():
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out[key] = file_values(value)
        elif isinstance(value, tuple) and value and dataclasses.is_dataclass(value[0]):
            out[key] = [file_values(v) for v in value]
        else:
            out[key] = _in_file_units(value, _factor(f))
    return out


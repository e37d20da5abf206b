"""`--set section.key=value` overrides applied to the raw config mapping before validation; values are
parsed as YAML (`--set sim.start_offset.translation_m=[0.05,0,0]`). A mapping merges into the section it
replaces (`--set 'limits={max_linear_m_s: 0.1}'` keeps the file's other limits)."""

from __future__ import annotations

import argparse
import copy

from vservo.drivers.yaml_file import parse_yaml
from vservo.servo.errors import ConfigError


def apply_overrides(data: dict, assignments: list[str], source: str) -> dict:
    data = copy.deepcopy(data)
    for item in assignments:
        if "=" not in item:
            raise ConfigError(f"{source}: --set {item!r}: expected KEY=VALUE")
        key, raw = item.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise ConfigError(f"{source}: --set {item!r}: empty key")
        value = parse_yaml(raw, f"{source}: --set {key.strip()}", error=ConfigError)
        node = data
        for i, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            if not isinstance(child, dict):
                raise ConfigError(f"{source}: --set {'.'.join(parts[: i + 1])}: is not a section")
            node = child
        if isinstance(node.get(parts[-1]), dict) and value is None:
            raise ConfigError(f"{source}: --set {key.strip()}: a section cannot be set to null (it would "
                              "drop every key the file gives it); set its keys instead")
        node[parts[-1]] = _merged(node.get(parts[-1]), value)
    return data


def _merged(old: object, new: object) -> object:
    """`new` over `old`: mappings merge key by key (recursively), anything else replaces."""
    if not isinstance(old, dict) or not isinstance(new, dict):
        return new
    return {**old, **{k: _merged(old.get(k), v) for k, v in new.items()}}


def add_set_argument(parser: argparse.ArgumentParser) -> None:
    """The `--set KEY=VALUE` option every command that loads a config takes (into `args.overrides`)."""
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set law.gain=0.8 (repeatable)")

"""The one YAML reader for the files a user gives us (cell configs, calibration files, scenarios) and for
`--set` values: bounded and strict, every refusal one line naming the file.

- the file must be at most `max_bytes` long (read no further) and UTF-8 (a BOM is allowed);
- a key given twice in one mapping is an error naming both lines (PyYAML keeps the last one silently);
- aliases may not expand the document beyond `max_nodes` values (a 2 KB "billion laughs" file otherwise
  becomes gigabytes as soon as anything walks it), nor refer to themselves, nor nest beyond `max_depth`.
"""

from __future__ import annotations

import math
import os
import re
import stat
from pathlib import Path
from typing import Any

import yaml
from yaml.nodes import MappingNode, Node, SequenceNode

from vservo.servo.errors import ConfigError, InputError, excerpt

try:  # libyaml's parser (C) with PyYAML's safe constructor; the same results, 10× faster
    _BaseLoader: type = yaml.CSafeLoader
except AttributeError:  # pragma: no cover - PyYAML built without libyaml
    _BaseLoader = yaml.SafeLoader

MAX_BYTES = 256 * 1024  # configs and scenarios are a few KB
MAX_NODES = 100_000  # values after alias expansion
MAX_DEPTH = 64
_MERGE_TAG = "tag:yaml.org,2002:merge"


class _RefusedError(Exception):
    def __init__(self, line: int, message: str) -> None:
        super().__init__(message)
        self.line, self.message = line, message


def _line(node: Node) -> int:
    return node.start_mark.line + 1


class _StrictLoader(_BaseLoader):  # type: ignore[misc,valid-type]
    """The safe loader, refusing duplicate keys."""

    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict:
        first: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == _MERGE_TAG:
                continue  # `<<: *base` keys may be overridden: that is what merges are for
            key = self.construct_object(key_node, deep=True)
            try:
                if key in first:
                    what = f"duplicate key {excerpt(key)} (first at line {first[key]})"
                    raise _RefusedError(_line(key_node), what)
                first[key] = _line(key_node)
            except TypeError:
                continue  # an unhashable key: the constructor below reports it
        return super().construct_mapping(node, deep=deep)

    def construct_finite_float(self, node: Node) -> float:
        """A float; one written with digits that no float holds (1e400) is refused, not taken as inf."""
        value = self.construct_yaml_float(node)
        if math.isinf(value) and "inf" not in node.value.lower():
            raise _RefusedError(_line(node), f"{node.value[:24]} is out of range for a number")
        return value


# YAML 1.2's floats with an exponent and no dot, or an unsigned exponent (1e9, 2.5e-3, 1.0e9): YAML 1.1's
# resolver in PyYAML takes only `1.0e+9`, and a config's `1e9` would be the string '1e9'
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))
_StrictLoader.add_constructor("tag:yaml.org,2002:float", _StrictLoader.construct_finite_float)


def _children(node: Node) -> list[Node]:
    if isinstance(node, SequenceNode):
        return list(node.value)
    if isinstance(node, MappingNode):
        return [n for pair in node.value for n in pair]
    return []


def check_expansion(root: Node, max_nodes: int = MAX_NODES, max_depth: int = MAX_DEPTH) -> int:
    """The number of values `root` expands to, each alias counted as a full copy of its anchor (shared
    nodes are counted once per use, computed once). Raises _RefusedError when over `max_nodes`, deeper than
    `max_depth` or recursive."""
    size: dict[int, int] = {}
    active: set[int] = set()  # the nodes on the current path (an alias to one of them is a cycle)
    stack: list[tuple[Node, bool]] = [(root, False)]
    while stack:
        node, finished = stack.pop()
        key = id(node)
        if finished:
            active.discard(key)
            size[key] = 1 + sum(size[id(c)] for c in _children(node))
            if size[key] > max_nodes:
                raise _RefusedError(_line(node), f"aliases expand the document beyond {max_nodes} values")
            continue
        if key in size:
            continue
        if key in active:
            raise _RefusedError(_line(node), "an alias refers to itself")
        active.add(key)
        if len(active) > max_depth:
            raise _RefusedError(_line(node), f"nested deeper than {max_depth} levels")
        stack.append((node, True))
        stack.extend((c, False) for c in _children(node) if id(c) not in size)
    return size[id(root)]


def parse_yaml(text: str, origin: str, *, error: type[InputError] = InputError,
               max_nodes: int = MAX_NODES) -> Any:
    """The one document in `text`; `error(f"{origin}: …")` on bad YAML, duplicate keys or alias bombs."""
    loader = _StrictLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        check_expansion(node, max_nodes)
        return loader.construct_document(node)
    except _RefusedError as exc:
        raise error(f"{origin}: line {exc.line}: {exc.message}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise error(f"{origin}: not valid YAML{where}: {_short(problem)}") from None
    except (ValueError, OverflowError, RecursionError) as exc:  # e.g. an integer of 5000 digits
        raise error(f"{origin}: not valid YAML: {_short(str(exc).splitlines()[0] if str(exc) else repr(exc))}"
                    ) from None
    finally:
        loader.dispose()


def _short(problem: str, limit: int = 100) -> str:
    """A parser's message, which may quote the file (a tag, an alias), cut to `limit` characters."""
    return problem if len(problem) <= limit else problem[: limit - 1] + "…"


def _not_a_file(mode: int) -> str | None:
    """What a path that is neither a regular file nor a pipe is ("a directory", …), else None."""
    kinds = ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
             (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))
    return next((name for test, name in kinds if test(mode)), None)


def read_text(path: str | Path, what: str, *, error: type[InputError] = InputError,
              max_bytes: int = MAX_BYTES) -> str:
    """A user's text file (or a pipe), at most `max_bytes` long and UTF-8 (with or without BOM); a
    directory or a device (/dev/zero) is refused by its kind."""
    path = Path(path)
    try:
        kind = _not_a_file(os.stat(path).st_mode)
        if kind:
            raise error(f"{path}: {what} is {kind}, not a file")
        with path.open("rb") as f:
            data = f.read(max_bytes + 1)
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except OSError as exc:
        raise error(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    if len(data) > max_bytes:
        raise error(f"{path}: {what} is larger than {max_bytes // 1024} KB")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})") from None


def read_yaml(path: str | Path, what: str, *, error: type[InputError] = InputError,
              max_bytes: int = MAX_BYTES, max_nodes: int = MAX_NODES) -> Any:
    """`read_text` then `parse_yaml`: a user's YAML (or JSON) file, bounded and strict."""
    return parse_yaml(read_text(path, what, error=error, max_bytes=max_bytes), str(path), error=error,
                      max_nodes=max_nodes)


def read_mapping(path: str | Path, what: str) -> dict:
    """A config, calibration or board file (`what` names it in errors): a mapping at the top level, read
    by read_yaml; ConfigError otherwise."""
    data = read_yaml(path, what, error=ConfigError)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of sections at the top level")
    return data


def resolve_beside(name: str, config_path: Path) -> Path:
    """A file named in a config: `~` expanded, a relative path taken from the config file's folder."""
    path = Path(name).expanduser()
    return path if path.is_absolute() else (config_path.parent / path).resolve()

"""Docstrings are the code's: every path one names exists, and none carries an issue number (history goes
to commit messages, figures to benchmarks and docs/)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CODE = ("servo", "drivers", "calib", "sim_backends", "daemon", "config", "vservo", "bench", "scripts")
# a project path: a known top-level folder (or docs/, tests/) followed by more path parts
_PATH = re.compile(r"(?<![\w./-])((?:servo|drivers|calib|sim_backends|daemon|config|vservo|bench|docs|tests|"
                   r"scripts)/[\w./-]*[\w])")
_ISSUE = re.compile(r"\bissues? \d+\b", re.IGNORECASE)


def _docstrings(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                out.append((node.body[0].lineno, doc))
    return out


def _comments(path: Path) -> list[tuple[int, str]]:
    lines = path.read_text(encoding="utf-8").splitlines()
    return [(i, line.split("#", 1)[1]) for i, line in enumerate(lines, 1) if "#" in line]


def _sources() -> list[Path]:
    return sorted(p for folder in CODE for p in (REPO / folder).rglob("*.py"))


def _exists(name: str) -> bool:
    """A file or folder of the project; a module named without .py counts."""
    name = name.rstrip(".")
    return (REPO / name).exists() or (REPO / f"{name}.py").exists()


def test_every_path_a_docstring_names_exists() -> None:
    missing = {}
    for path in _sources():
        for line, doc in _docstrings(path):
            for name in _PATH.findall(doc):
                if not _exists(name):
                    missing.setdefault(str(path.relative_to(REPO)), []).append((line, name))
    assert missing == {}


def test_no_docstring_or_comment_carries_an_issue_number() -> None:
    found = {}
    for path in _sources():
        for line, text in [*_docstrings(path), *_comments(path)]:
            if _ISSUE.search(text):
                found.setdefault(str(path.relative_to(REPO)), []).append(line)
    assert found == {}


@pytest.mark.parametrize(("text", "bad"), [
    ('"""See daemon/safety/watchdogs.py."""', ["daemon/safety/watchdogs.py"]),
    ('"""As servo/safety/filter.py does (issue 4)."""', []),
])
def test_the_path_check_finds_a_moved_file(tmp_path, text: str, bad: list[str]) -> None:
    path = tmp_path / "m.py"
    path.write_text(text + "\n")
    names = [n for _, doc in _docstrings(path) for n in _PATH.findall(doc) if not _exists(n)]
    assert names == bad

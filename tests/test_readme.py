"""The README is the front door: every page it links exists and is linked, it stays short, and every
shell block it shows runs (on the simulated cell), but the ones a comment above them exempts with a
reason (the test suite itself, a real arm)."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text(encoding="utf-8")
EXEMPT = "<!-- not run by tests:"


def _blocks() -> list[tuple[int, str, bool]]:
    """(line, text, exempt) of every ```bash block."""
    out, lines = [], README.splitlines()
    for i, line in enumerate(lines):
        if line.strip() == "```bash":
            end = next(j for j in range(i + 1, len(lines)) if lines[j].strip() == "```")
            exempt = i > 0 and lines[i - 1].startswith(EXEMPT)
            out.append((i + 1, "\n".join(lines[i + 1:end]), exempt))
    return out


def test_the_readme_is_a_front_door() -> None:
    assert len(README.splitlines()) <= 260
    linked = set(re.findall(r"\]\((docs/[\w./-]+?\.md)(?:#[\w-]+)?\)", README))
    for page in linked:
        assert (REPO / page).is_file(), page
    pages = {f"docs/{p.name}" for p in (REPO / "docs").glob("*.md")}
    assert pages <= linked, pages - linked  # every page of docs/ is reachable from the front door


def test_every_exempt_block_says_why() -> None:
    for line in README.splitlines():
        if line.startswith(EXEMPT):
            assert line.endswith("-->") and len(line) > len(EXEMPT) + 10, line


def test_every_link_inside_docs_resolves() -> None:
    for page in (REPO / "docs").glob("*.md"):
        for target in re.findall(r"\]\(([\w./-]+\.md)(?:#[\w-]+)?\)", page.read_text(encoding="utf-8")):
            assert (page.parent / target).is_file(), (page.name, target)


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize(("line", "script"), [(n, s) for n, s, exempt in _blocks() if not exempt],
                         ids=lambda v: f"line{v}" if isinstance(v, int) else "")
def test_the_readmes_shell_blocks_run(tmp_path, line: int, script: str) -> None:
    """Each block as a user would paste it, from the checkout, with bash stopping at the first failure."""
    env = {**os.environ, "HOME": str(tmp_path)}
    proc = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, f"README line {line}:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    assert "internal error" not in proc.stderr and "Traceback" not in proc.stderr, proc.stderr[-3000:]

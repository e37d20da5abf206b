"""The locked install: requirements.lock pins every requirement of pyproject.toml (core, every extra,
the build system) within its bounds, with hashes; the suite runs on exactly those versions; and `make
setup`'s interpreter choice (scripts/setup-venv.sh) takes only a Python the lock covers, or says in one
line what to install. The choice is tested with stand-in interpreters (shell scripts that print a
version), so no real Python is needed."""

from __future__ import annotations

import os
import re
import stat
import subprocess
import tomllib
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import pytest
from packaging.markers import Marker
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

REPO = Path(__file__).resolve().parents[1]
LOCK = REPO / "requirements.lock"


def _pins() -> dict[str, tuple[str, Marker | None, int]]:
    """name -> (version, marker, number of hashes) for every package in the lock."""
    pins: dict[str, tuple[str, Marker | None, int]] = {}
    name = None
    for line in LOCK.read_text().splitlines():
        m = re.match(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;]+)\s*(?:;\s*(.*?))?\s*\\?$", line)
        if m:
            name = canonicalize_name(m[1])
            assert name not in pins, f"{name} locked twice: one version for every Python"
            pins[name] = (m[2], Marker(m[3]) if m[3] else None, 0)
        elif line.strip().startswith("--hash=sha256:") and name is not None:
            v, marker, n = pins[name]
            pins[name] = (v, marker, n + 1)
    return pins


def test_every_requirement_is_locked_within_its_bounds() -> None:
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())
    project = pyproject["project"]
    wanted = [*project["dependencies"], *pyproject["build-system"]["requires"]]
    for reqs in project["optional-dependencies"].values():
        wanted += reqs
    pins = _pins()
    stale = []
    for text in wanted:
        req = Requirement(text)
        pin = pins.get(canonicalize_name(req.name))
        if pin is None or not req.specifier.contains(pin[0], prereleases=True):
            stale.append(f"{text} (locked: {pin[0] if pin else 'nothing'})")
    assert not stale, f"pyproject.toml changed without `make lock`: {stale}"
    assert all(n >= 1 for _, _, n in pins.values()), "a locked package without a hash"


def test_the_suite_runs_on_the_locked_versions() -> None:
    """`make setup` installs exactly the lock: every locked package that applies here is installed at
    its locked version."""
    wrong = []
    for name, (locked, marker, _) in _pins().items():
        if marker is not None and not marker.evaluate():
            continue
        try:
            got = version(name)
        except PackageNotFoundError:
            got = "not installed"
        if got != locked:
            wrong.append(f"{name} {got} (locked {locked})")
    assert not wrong, f"not the locked versions (run make setup): {wrong}"


def _stand_in(folder: Path, name: str, script: str) -> None:
    path = folder / name
    path.write_text(f"#!/bin/sh\n{script}\n")
    path.chmod(path.stat().st_mode | stat.S_IXUSR)


# the header `make lock` writes (scripts/lock.sh), as for ur-rtde 1.6.5's wheels
HEADER = ("# vservo-lock-covers: 3.11/x86_64 3.12/x86_64\n"
          "# vservo-lock-missing: 3.13/x86_64=ur-rtde==1.6.5 3.11/aarch64=ur-rtde==1.6.5 "
          "3.12/aarch64=ur-rtde==1.6.5\n")


def test_the_lock_says_what_it_covers() -> None:
    """make setup reads the covered versions from the lock's header: it is there, and names each
    (Python, machine) once."""
    text = LOCK.read_text()
    covers = re.search(r"^# vservo-lock-covers: (.+)$", text, re.MULTILINE)
    assert covers, "requirements.lock has no '# vservo-lock-covers:' line: run make lock"
    entries = covers[1].split()
    assert len(set(entries)) == len(entries)
    assert all(re.fullmatch(r"3\.\d+/(x86_64|aarch64)", e) for e in entries), entries


@pytest.fixture
def fake_bin(tmp_path: Path) -> Path:
    """A folder first on PATH: python3 is 3.13, python3.12 and python3.11 are pyenv shims without a
    version behind them (exit 127), as on a machine whose only Python is 3.13; an x86_64 machine."""
    folder = tmp_path / "bin"
    folder.mkdir()
    _stand_in(folder, "python3", "echo 3.13")
    for v in ("3.11", "3.12"):
        _stand_in(folder, f"python{v}", f"echo 'pyenv: python{v}: command not found' >&2; exit 127")
    _stand_in(folder, "uname", "echo x86_64")
    return folder


def _setup_venv(fake_bin: Path, venv: Path, python: str = "") -> subprocess.CompletedProcess:
    lock = fake_bin.parent / "requirements.lock"
    lock.write_text(HEADER + "numpy==2.4.6 \\\n    --hash=sha256:00\n")
    env = {**os.environ, "PATH": f"{fake_bin}:{os.environ['PATH']}"}
    return subprocess.run(["bash", "scripts/setup-venv.sh", str(venv), python, str(lock)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=60)


def test_no_covered_python_is_one_line_naming_the_fix(fake_bin: Path, tmp_path: Path) -> None:
    out = _setup_venv(fake_bin, tmp_path / "venv")
    assert out.returncode == 1
    assert out.stderr.splitlines() == [
        "vservo: error: no Python 3.12 or 3.11 found (python3 is 3.13, and ur-rtde==1.6.5 has no wheel for "
        "CPython 3.13 on x86_64): install python3.12 or run make setup PYTHON=/path/to/python3.12"]
    assert not (tmp_path / "venv").exists()


def test_an_uncovered_python_given_is_refused(fake_bin: Path, tmp_path: Path) -> None:
    out = _setup_venv(fake_bin, tmp_path / "venv", "python3")
    assert out.returncode == 1
    assert out.stderr.splitlines() == [
        "vservo: error: PYTHON=python3 is Python 3.13 (ur-rtde==1.6.5 has no wheel for CPython 3.13 on "
        "x86_64): install python3.12 or run make setup PYTHON=/path/to/python3.12"]
    shim = _setup_venv(fake_bin, tmp_path / "venv", "python3.12")
    assert shim.returncode == 1
    assert shim.stderr.startswith("vservo: error: PYTHON=python3.12 does not run (pyenv: python3.12: command "
                                  "not found)"), shim.stderr
    assert not (tmp_path / "venv").exists()


def test_a_venv_of_a_covered_python_is_kept(fake_bin: Path, tmp_path: Path) -> None:
    venv_bin = tmp_path / "venv" / "bin"
    venv_bin.mkdir(parents=True)
    _stand_in(venv_bin, "python", "echo 3.12")
    (tmp_path / "venv" / ".installed").write_text("")
    out = _setup_venv(fake_bin, tmp_path / "venv")
    assert out.returncode == 0 and out.stderr == "", out.stderr
    assert (tmp_path / "venv" / ".installed").exists()  # not made anew: no reinstall


def test_a_machine_the_lock_does_not_cover_is_one_line(fake_bin: Path, tmp_path: Path) -> None:
    _stand_in(fake_bin, "uname", "echo aarch64")
    out = _setup_venv(fake_bin, tmp_path / "venv")
    assert out.returncode == 1
    assert out.stderr.splitlines() == [
        "vservo: error: requirements.lock covers no Python on Linux aarch64 (ur-rtde==1.6.5 has no wheel "
        "for it; covered: 3.11/x86_64 3.12/x86_64)"]

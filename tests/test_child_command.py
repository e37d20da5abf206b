"""A child process of ours imports the same vservo as its parent, wherever it is started from: a folder
holding a `vservo/` package (a checkout, against an installed wheel) does not shadow the parent's.

Each test puts a decoy `vservo` package in the working directory, which announces itself when imported,
and first shows that a plain `python -m` child really picks it up there (so the test can fail)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from vservo.drivers.child_command import module_command
from vservo.sim_backends.ur_emulator.link import EmulatorProcess

DECOY = "import sys\nprint('decoy vservo', file=sys.stderr)\nsys.exit(7)\n"


def _decoy(folder: Path, module: str) -> None:
    """A package chain for `module` in `folder` whose module (or package) runs DECOY when executed."""
    parts = module.split(".")
    for i in range(1, len(parts) + 1):
        pkg = folder.joinpath(*parts[:i])
        pkg.mkdir(exist_ok=True)
        (pkg / "__init__.py").write_text("")
    (folder.joinpath(*parts) / "__main__.py").write_text(DECOY)


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONSAFEPATH")}
    return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=60)


def test_a_child_runs_the_parents_vservo_not_the_working_directorys(tmp_path: Path) -> None:
    _decoy(tmp_path, "vservo")
    plain = _run([sys.executable, "-m", "vservo", "--version"], tmp_path)
    assert plain.returncode == 7 and "decoy vservo" in plain.stderr  # the premise: cwd shadows
    out = _run(module_command("vservo", "--version"), tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("vservo "), out.stdout
    assert "decoy" not in out.stderr


@pytest.mark.sim
def test_the_emulator_starts_from_a_folder_that_shadows_vservo(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """EmulatorProcess, started from a folder with a decoy `vservo.sim_backends.ur_emulator`, runs the
    real emulator (it answers READY) and not the decoy (which would exit 7 at once)."""
    _decoy(tmp_path, "vservo.sim_backends.ur_emulator")
    assert _run([sys.executable, "-m", "vservo.sim_backends.ur_emulator"], tmp_path).returncode == 7
    monkeypatch.chdir(tmp_path)
    with EmulatorProcess("127.0.0.97") as emu:
        assert len(emu.link.state()["q"]) == 6  # the real emulator's joint state

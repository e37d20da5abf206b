"""The wheel a user installs: built from a copy of the source tree, installed into fresh venvs outside
the checkout with the locked versions of its dependencies, first without extras, then with `[sim]`. The
dependencies come from the wheelhouse `make setup` downloaded the lock's files into (hash-checked), with
no index: the test needs no network (it runs inside a network namespace) and installs only locked files.

Core only: `vservo --version` works; the demo cell (`vservo run`, `vservo check`) and `vservo plot` say in
one line which extra they need, exit 2. With `[sim]`: `vservo check` passes and the demo converges, from a
folder outside the checkout and from inside it (where the checkout's `vservo/` folder must not shadow the
installed package in the emulator, robot-link and render-process children). The emulator listens on
127.0.0.98 (tests/conftest.py)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.sim]

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.98"
WHEELHOUSE = Path(sys.prefix) / "wheelhouse"  # the Makefile's $(WHEELS) of the venv running the tests
FIXTURE = REPO / "tests" / "fixtures" / "sim_ibvs_raw.mcap"
NOT_SOURCE = (".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache", ".ruff_cache",
              ".hypothesis", "runs", "out")
# what the demo needs from the package data, besides the code
DEMO_DATA = ("vservo/config/sim.yaml", "vservo/config/vservo.service", "vservo/config/cell-example.yaml")


def _env() -> dict[str, str]:
    """The user's environment: no PYTHONPATH, no venv of ours active."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONSAFEPATH", "VIRTUAL_ENV")}


def _run(args: list[str], cwd: Path, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([str(a) for a in args], cwd=cwd, env=_env(), capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


def _ok(out: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert out.returncode == 0, f"exit {out.returncode}\n{out.stdout}\n{out.stderr[-3000:]}"
    return out


def locked_versions() -> dict[str, str]:
    """requirements.lock's pins, name -> version (one version per package: `make lock` forks none)."""
    pins = {}
    for line in (REPO / "requirements.lock").read_text().splitlines():
        m = re.match(r"([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)", line)
        if m:
            pins[_canonical(m[1])] = m[2]
    return pins


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The wheel, built without build isolation by the locked setuptools, from a copy of the source
    (a build/ folder in the checkout would carry stale files into it)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(*NOT_SOURCE))
    _ok(_run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
              "--wheel-dir", tmp / "dist", src], tmp, timeout=300))
    (built,) = (tmp / "dist").glob("vservo-*.whl")
    return built


@pytest.fixture(scope="module")
def constraints(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """requirements.lock as pip constraints: every `name==version ; marker` line, no hashes (pip's hash
    mode would demand every dependency in the requirements themselves; the wheelhouse's files were
    hash-checked when make setup downloaded them)."""
    lines = [line.removesuffix("\\").strip() for line in (REPO / "requirements.lock").read_text().splitlines()
             if re.match(r"[A-Za-z0-9]", line)]
    path = tmp_path_factory.mktemp("lock") / "constraints.txt"
    path.write_text("\n".join(lines) + "\n")
    return path


def _venv(tmp: Path, wheel: Path, constraints: Path, extra: str) -> Path:
    """A fresh venv in `tmp` with the wheel (and `extra`) installed at the locked versions; its bin/."""
    assert WHEELHOUSE.is_dir(), f"no {WHEELHOUSE}: run make setup (it downloads the lock's wheels there)"
    venv = tmp / "venv"
    _ok(_run([sys.executable, "-m", "venv", venv], tmp, timeout=120))
    spec = f"vservo{extra} @ {wheel.as_uri()}"
    _ok(_run([venv / "bin" / "python", "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
              "--no-index", "--find-links", WHEELHOUSE, "--only-binary", ":all:", "--constraint", constraints,
              spec], tmp, timeout=600))
    return venv / "bin"


@pytest.fixture(scope="module")
def core(tmp_path_factory: pytest.TempPathFactory, wheel: Path, constraints: Path) -> Path:
    return _venv(tmp_path_factory.mktemp("core"), wheel, constraints, "")


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory, wheel: Path, constraints: Path) -> Path:
    return _venv(tmp_path_factory.mktemp("sim"), wheel, constraints, "[sim]")


@pytest.fixture
def outside(tmp_path: Path) -> Iterator[Path]:
    """A working folder outside the checkout."""
    assert not tmp_path.is_relative_to(REPO)
    yield tmp_path


def _shipped(bin_dir: Path, name: str, cwd: Path) -> Path:
    out = _ok(_run([bin_dir / "python", "-c", f"from vservo.config import shipped; print(shipped({name!r}))"],
                   cwd))
    path = Path(out.stdout.strip())
    assert path.is_file() and not path.is_relative_to(REPO), path
    return path


def test_the_wheel_carries_the_package_and_its_data(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {n.split("/")[0] for n in names} == {"vservo", wheel.name.split("-py3")[0] + ".dist-info"}
    assert set(DEMO_DATA) <= names, set(DEMO_DATA) - names
    for package in ("servo", "drivers", "calib", "sim_backends", "daemon", "config"):
        assert f"vservo/{package}/__init__.py" in names, package
    assert "vservo/sim_backends/ur_emulator/__main__.py" in names


def test_core_install_says_which_extra_is_missing(core: Path, outside: Path) -> None:
    """Without extras: --version works; the demo cell and the plots each end in the one line naming
    their extra, exit 2, never an internal error or a traceback."""
    assert _ok(_run([core / "vservo", "--version"], outside)).stdout.strip() == "vservo 0.1.0"
    sim_yaml = _shipped(core, "sim.yaml", outside)
    run = _run([core / "vservo", "run", "--config", sim_yaml, "--set", f"robot.host={HOST}"], outside)
    assert run.returncode == 2, run.stderr
    errors = [line for line in run.stderr.splitlines() if line.startswith("vservo:")]
    assert errors == ["vservo: error: the simulated camera (MuJoCo) needs the sim extra: "
                      "pip install 'vservo[sim]'"], run.stderr
    check = _run([core / "vservo", "check", "--config", sim_yaml, "--set", f"robot.host={HOST}"], outside)
    assert check.returncode == 2, check.stdout + check.stderr
    assert ("fail extras: the simulated camera (MuJoCo) needs the sim extra (fix: pip install 'vservo[sim]')"
            in check.stdout.splitlines()), check.stdout
    plot = _run([core / "vservo", "plot", FIXTURE, "--out", outside / "plots"], outside)
    assert plot.returncode == 2, plot.stderr
    assert plot.stderr.strip() == "vservo: error: plotting needs the plots extra: pip install 'vservo[plots]'"
    for out in (run, check, plot):
        assert "internal error" not in out.stderr and "Traceback" not in out.stderr


def test_the_installed_versions_are_the_locked_ones(core: Path, sim: Path, outside: Path) -> None:
    pins = locked_versions()
    for bin_dir in (core, sim):
        freeze = _ok(_run([bin_dir / "python", "-m", "pip", "freeze", "--exclude", "vservo"], outside)).stdout
        installed = dict(line.split("==") for line in freeze.splitlines() if "==" in line)
        assert installed, freeze
        assert {_canonical(n): v for n, v in installed.items()} == {
            _canonical(n): pins.get(_canonical(n)) for n in installed}


def _demo(bin_dir: Path, cwd: Path, *sets: str) -> dict:
    sim_yaml = _shipped(bin_dir, "sim.yaml", Path("/"))
    args = [bin_dir / "vservo", "run", "--config", sim_yaml, "--json", "--set", f"robot.host={HOST}"]
    for s in sets:
        args += ["--set", s]
    out = _run(args, cwd)
    assert out.returncode == 0, out.stdout + out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_sim_install_checks_and_converges_outside_the_checkout(sim: Path, outside: Path) -> None:
    assert _ok(_run([sim / "vservo", "--version"], outside)).stdout.strip() == "vservo 0.1.0"
    sim_yaml = _shipped(sim, "sim.yaml", outside)
    check = _ok(_run([sim / "vservo", "check", "--config", sim_yaml, "--set", f"robot.host={HOST}"], outside))
    assert "fail" not in check.stdout, check.stdout
    summary = _demo(sim, outside)
    assert summary["converged"] is True, summary
    assert summary["final_error_px"] < 1.0, summary


def test_sim_install_converges_from_inside_the_checkout(sim: Path) -> None:
    """cwd = the checkout, whose `vservo/` folder holds only the top package: every child of the run (the
    emulator, the robot link, the free-running camera's render process) imports the installed vservo."""
    assert (REPO / "vservo" / "__init__.py").is_file() and not (REPO / "vservo" / "sim_backends").exists()
    summary = _demo(sim, REPO, "sim.camera_timing=free-running")
    assert summary["converged"] is True, summary

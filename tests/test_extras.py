"""A missing optional package is one line naming the extra that installs it (exit 2), never an internal
error: each place that imports mujoco, matplotlib or depthai, run with that package made unimportable
(`sys.modules[name] = None`, as tests/test_layers.py does), and `vservo plot`, `vservo bench scenarios
--plot` and `vservo calib intrinsics --report` through the CLI. tests/test_wheel_install.py does the
same with the packages really absent, in a venv of the built wheel."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from packaging.requirements import Requirement

from vservo.calib.lattice import default_view, grid_points, observe, table3_camera, write_csv
from vservo.servo.errors import EXTRAS, MissingExtraError, needs_extra

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "tests" / "fixtures" / "sim_ibvs_raw.mcap"
CAM = table3_camera()


def _blocked(package: str, code: str) -> str:
    return f"import sys\nsys.modules[{package!r}] = None\n{code}"


def _run(code: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=120)


def test_each_optional_package_is_in_the_extra_named_for_it() -> None:
    """EXTRAS says which extra installs each optional package: the extra in pyproject.toml lists it, and
    the core dependencies do not (it would not be optional)."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    extras = {name: {Requirement(r).name for r in reqs}
              for name, reqs in project["optional-dependencies"].items()}
    core = {Requirement(r).name for r in project["dependencies"]}
    for package, extra in EXTRAS.items():
        assert package in extras[extra], (package, extra)
        assert package not in core, package


@pytest.mark.parametrize(("package", "code"), [
    ("matplotlib", "import vservo.daemon.app.plots"),
    ("matplotlib", "import vservo.sim_backends.plots"),
    ("matplotlib", "from vservo.calib.report import residual_plot\nresidual_plot(None, None, None)"),
    ("mujoco", "import vservo.sim_backends.ur5e_mjcf"),
    ("mujoco", "import vservo.sim_backends.sim_camera"),
    ("mujoco", "from vservo.sim_backends.render_process import RenderProcessCamera\n"
               "RenderProcessCamera('127.0.0.9', {'width': 64, 'height': 48, 'rate_hz': 30}, [0] * 6)"),
    ("depthai", "from vservo.daemon.config import CameraConfig\n"
                "from vservo.drivers.oak import open_oak_camera\n"
                "open_oak_camera(CameraConfig(driver='oak'))"),
])
def test_a_missing_package_names_its_extra(tmp_path: Path, package: str, code: str) -> None:
    """Where vservo imports an optional package, its absence is a MissingExtraError (an input error,
    exit 2) whose message names the extra and the pip command."""
    extra = EXTRAS[package]
    probe = (
        "from vservo.servo.errors import MissingExtraError\n"
        "try:\n" + "".join(f"    {line}\n" for line in code.splitlines()) +
        "except MissingExtraError as exc:\n"
        "    print(exc.exit_code, exc.reason, exc.message)\n"
    )
    out = _run(_blocked(package, probe), tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith(f"needs the {extra} extra: pip install 'vservo[{extra}]'"), out.stdout
    assert out.stdout.startswith("2 missing-extra "), out.stdout


@pytest.mark.parametrize("args", [
    ["plot", str(FIXTURE), "--out", "{tmp}/plots"],
    ["bench", "scenarios", "--law", "ibvs", "--plot", "{tmp}/plots"],
    ["calib", "intrinsics", "--lattice", "{tmp}/lattice.csv", "--image-size", "1280x1024",
     "--out", "{tmp}/cal.yaml", "--report", "{tmp}/plots/report"],
    ["target", "render", "--out", "{tmp}/t.pdf"],
])
def test_plotting_without_matplotlib_is_one_line(tmp_path: Path, args: list[str]) -> None:
    """`vservo plot`, `vservo bench scenarios --plot`, `vservo calib intrinsics --report` and `vservo
    target render --out F.pdf` without matplotlib: the one line naming the plots extra, exit 2, nothing on
    stdout, nothing written (the calibration file and the PDF included)."""
    X = grid_points((7, 7, 4))
    write_csv(tmp_path / "lattice.csv", X, observe(CAM, default_view(), X, 0.2, np.random.default_rng(4))[0])
    argv = [a.format(tmp=tmp_path) for a in args]
    code = f"import sys\nfrom vservo.daemon.cli import main\nsys.exit(main({argv!r}))\n"
    out = _run(_blocked("matplotlib", code), tmp_path)
    assert out.returncode == 2, out.stdout + out.stderr
    assert out.stderr.strip().splitlines() == [
        "vservo: error: plotting needs the plots extra: pip install 'vservo[plots]'"]
    assert out.stdout == ""
    assert not any((tmp_path / name).exists() for name in ("plots", "cal.yaml", "t.pdf"))


def test_a_broken_dependency_of_an_optional_package_is_not_called_missing() -> None:
    """Only the optional package itself (or a module of it) missing means its extra is missing; any
    other import error inside passes through unchanged."""
    with pytest.raises(ModuleNotFoundError, match="no_such_module_of_vservo"), needs_extra("plotting"):
        import no_such_module_of_vservo  # noqa: F401
    with pytest.raises(MissingExtraError, match="plotting needs the plots extra"), needs_extra("plotting"):
        raise ModuleNotFoundError("No module named 'matplotlib.figure'", name="matplotlib.figure")

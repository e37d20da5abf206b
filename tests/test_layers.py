"""The layers import only downward, and the installed distribution adds one import name, `vservo`.

Rules (docs/architecture.md, "Layout"): servo imports nothing of ours and no third-party package but numpy
and scipy, and numba in the one module that compiles its kernels; drivers import servo; calib imports
servo and drivers; sim_backends (not its harness) imports servo and drivers; daemon imports all of those
and the shipped configs; the harness, tests and bench import anything. The static scan reads every
`import` in a module, including those inside functions (a lazy import is still a dependency).

The closed loop beside python-daemon (`vservo run --config config/sim.yaml` in a venv that also holds
python-daemon) is what tests/test_closed_loop.py runs: python-daemon is in the dev extra, installed in the
same venv; here test_python_daemon_and_vservo_coexist_in_one_venv shows both import names resolve there.
"""

from __future__ import annotations

import ast
import functools
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
HARNESS = "vservo.sim_backends.harness"
BENCH = "vservo.bench"  # like the harness: imports anything but the CLI; only the CLI and tests import it
# the top of the daemon: argument parsing, which dispatches to the app layer and to the harness
# (`vservo bench faults`, `vservo bench soak`); nothing else imports it
CLI = ("vservo.daemon.cli", "vservo.daemon.commands")

# layer -> the vservo packages it may import (its own included); `vservo.config` is the shipped YAML
LAYERS: dict[str, tuple[str, ...]] = {
    "vservo.servo": ("vservo.servo",),
    "vservo.drivers": ("vservo.servo", "vservo.drivers"),
    "vservo.calib": ("vservo.servo", "vservo.drivers", "vservo.calib"),
    "vservo.sim_backends": ("vservo.servo", "vservo.drivers", "vservo.sim_backends"),
    "vservo.daemon": ("vservo.servo", "vservo.drivers", "vservo.calib", "vservo.sim_backends",
                      "vservo.daemon", "vservo.config"),
}
SERVO_THIRD_PARTY = {"numpy", "scipy"}
COMPILER, COMPILER_DOOR = "numba", "vservo.servo.collision.compiled"  # the one servo module importing it
OUR_FOLDERS = {"servo", "drivers", "calib", "sim_backends", "daemon", "config", "vservo", "bench"}


@functools.cache
def _package_dirs() -> dict[str, Path]:
    """pyproject's package-dir: import name -> folder."""
    tool = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    return {name: REPO / folder for name, folder in tool["package-dir"].items()}


def _module_name(path: Path) -> str:
    """The import name of a source file, through pyproject's folder mapping."""
    best = max((name for name, folder in _package_dirs().items() if path.is_relative_to(folder)),
               key=lambda name: len(_package_dirs()[name].parts))
    rel = path.relative_to(_package_dirs()[best]).with_suffix("")
    parts = [p for p in rel.parts if p != "__init__"]
    return ".".join([best, *parts])


def imports_of(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in `source`, relative ones resolved against `module`."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base[: len(base) - node.level + (1 if is_package else 0)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            if name == "__future__":
                continue
            # `from vservo.servo import se3` imports vservo.servo.se3 when se3 is a module
            found += [(node.lineno, f"{name}.{alias.name}") for alias in node.names]
    return found


# _typeshed: the standard library's type stubs, for annotations under TYPE_CHECKING (DataclassInstance)
STANDARD_LIBRARY = sys.stdlib_module_names | {"_typeshed"}


def _within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def violation(importer: str, imported: str) -> str | None:
    """Why `importer` may not import `imported` (None when it may)."""
    top = imported.split(".")[0]
    if top in OUR_FOLDERS - {"vservo"}:
        return f"imports the source folder {top!r}, not vservo.{top}"
    cli = any(_within(importer, c) for c in CLI)
    if any(_within(imported, c) for c in CLI) and not cli:
        return "imports the CLI (only the CLI may: everything else calls the app layer, vservo.daemon.app)"
    if _within(importer, HARNESS) or _within(importer, BENCH):
        return None  # the harness and the benchmarks import anything but the CLI
    layer = next(layer for layer in LAYERS if _within(importer, layer))
    if top == "vservo":
        if imported == "vservo.__version__":
            return None
        if _within(imported, HARNESS) or _within(imported, BENCH):
            return None if cli else ("imports the harness or a benchmark (only the CLI, tests, bench and the "
                                     "harness may)")
        if not any(_within(imported, allowed) for allowed in LAYERS[layer]):
            return f"imports upward ({layer} may import {', '.join(LAYERS[layer])})"
        return None
    if layer == "vservo.servo" and top == COMPILER:
        return None if importer == COMPILER_DOOR else f"imports {top!r} (only {COMPILER_DOOR} may)"
    if layer == "vservo.servo" and top not in STANDARD_LIBRARY and top not in SERVO_THIRD_PARTY:
        return f"the pure core imports {top!r} (only the standard library, numpy and scipy)"
    return None


def layer_modules() -> list[Path]:
    """Every module of the layers and of the harness (which is checked for the CLI rule only)."""
    dirs = _package_dirs()
    return [p for name in LAYERS for p in sorted(dirs[name].rglob("*.py"))]


def scan(files: list[Path]) -> list[str]:
    problems = []
    for path in files:
        module = _module_name(path)
        for line, imported in imports_of(path.read_text(), module, path.name == "__init__.py"):
            why = violation(module, imported)
            if why:
                problems.append(f"{path.relative_to(REPO)}:{line}: {imported}: {why}")
    return problems


def test_no_layer_imports_upward() -> None:
    files = layer_modules()
    assert len(files) > 100  # the scan did find the layers
    problems = scan(files)
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize(("importer", "source"), [
    ("servo/se3.py", "from vservo.drivers.interfaces import Frame"),
    ("servo/se3.py", "import cv2"),
    ("servo/collision/model.py", "import numba"),  # only servo/collision/compiled.py may
    ("servo/laws/ibvs.py", "from ...drivers import interfaces"),  # relative, resolved to vservo.drivers
    ("drivers/uvc.py", "def f():\n    from vservo.daemon.config import Config"),  # a lazy import counts
    ("calib/capture.py", "import vservo.sim_backends.sim_camera"),
    ("sim_backends/sim_camera.py", "from vservo.daemon.app.cell import Cell"),
    ("daemon/serve.py", "from vservo.sim_backends.harness import soak"),
    ("daemon/loop.py", "from servo.se3 import inv"),  # the source folder, not the installed name
    ("daemon/serve.py", "from vservo.daemon.commands.run import run_once"),  # the service calls the CLI
    ("sim_backends/harness/soak.py", "from vservo.daemon.commands import run"),  # so does the harness
])
def test_the_scan_catches_each_kind_of_upward_import(importer: str, source: str) -> None:
    """Each rule once broken: the scan names the file and the line."""
    path = REPO / importer
    module = _module_name(path)
    found = [violation(module, name) for _, name in imports_of(source, module, path.name == "__init__.py")]
    assert any(found), (importer, source)


@pytest.mark.parametrize(("importer", "source"), [
    ("servo/se3.py", "import numpy as np\nfrom scipy.spatial.transform import Rotation\nimport math"),
    ("servo/collision/compiled.py", "import numba"),
    ("servo/laws/ibvs.py", "from .base import ControlLaw\nfrom ..se3 import inv"),
    ("drivers/uvc.py", "import cv2\nfrom vservo.servo.camera import PinholeCamera"),
    ("daemon/cli.py", "from vservo.calib import handeye\nfrom vservo.sim_backends import sim_camera"),
    ("daemon/commands/bench_soak.py", "from vservo.sim_backends.harness.soak import soak"),
    ("sim_backends/harness/soak.py", "from vservo.daemon.app.run import make_loop"),
])
def test_the_scan_allows_downward_imports(importer: str, source: str) -> None:
    path = REPO / importer
    module = _module_name(path)
    assert not [n for _, n in imports_of(source, module, False) if violation(module, n)]


def test_every_package_folder_is_in_pyproject_packages() -> None:
    """A folder with __init__.py that pyproject's `packages` omits is missing from a non-editable install."""
    tool = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(tool["packages"])
    found = set()
    for name, folder in _package_dirs().items():
        for init in folder.rglob("__init__.py"):
            if ".venv" not in init.parts:
                found.add(_module_name(init))
        assert name in listed, f"{name} is mapped in package-dir but not listed in packages"
    missing = sorted(found - listed)
    assert not missing, f"package folders missing from pyproject.toml packages: {missing}"
    stale = sorted(listed - found)
    assert not stale, f"pyproject.toml lists packages with no folder: {stale}"


def test_every_data_file_is_package_data() -> None:
    """Each file beside the code that is not Python (shipped YAML, the unit, the scenarios) matches a
    package-data glob of the package holding it, as setuptools resolves them, so a wheel carries it."""
    tool = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    globs = tool["package-data"]
    missing = []
    for folder in _package_dirs().values():
        for path in folder.rglob("*"):
            if not path.is_file() or path.suffix in (".py", ".pyc") or "__pycache__" in path.parts:
                continue
            package_dir = next(d for d in path.parents if (d / "__init__.py").exists())
            package = _module_name(package_dir / "__init__.py")
            patterns = globs.get("*", []) + globs.get(package, [])
            if not any(path in set(package_dir.glob(pattern)) for pattern in patterns):
                missing.append(str(path.relative_to(REPO)))
    assert not missing, f"not package data (a wheel would lack them): {missing}"


def _run(args: list[str], cwd: Path, script_blocks: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    """Run in the project venv from `cwd` (not the repo: its folders would shadow the installed names),
    with PYTHONPATH cleared so only site-packages decides what imports."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def test_import_daemon_is_python_daemon_never_our_folder(tmp_path: Path) -> None:
    """`import daemon` from outside the source tree finds python-daemon (or nothing), never vservo's
    daemon/ folder; `import vservo.daemon` finds ours; the distribution's one top-level name is vservo."""
    script = (
        "import importlib.util, pathlib\n"
        f"repo = pathlib.Path({str(REPO)!r})\n"
        "spec = importlib.util.find_spec('daemon')\n"
        "if spec is not None:\n"
        "    origin = pathlib.Path(spec.origin).resolve()\n"
        "    assert not origin.is_relative_to(repo / 'daemon'), origin\n"
        "    print('daemon', origin)\n"
        "else:\n"
        "    print('daemon absent')\n"
        "import vservo.daemon.cli\n"  # ours: the source folder (editable) or site-packages/vservo/daemon
        "ours = pathlib.Path(vservo.daemon.__file__).resolve().parent\n"
        "assert ours in (repo / 'daemon', pathlib.Path(vservo.__file__).resolve().parent / 'daemon'), ours\n"
        "for name in ('servo', 'drivers', 'calib', 'sim_backends'):\n"
        "    assert importlib.util.find_spec(name) is None, name\n"
        "import importlib.metadata\n"
        "top = importlib.metadata.distribution('vservo').read_text('top_level.txt').split()\n"
        "assert top == ['vservo'], top\n"
        "print('ok')\n"
    )
    out = _run([sys.executable, "-c", script], cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.strip().endswith("ok")


def test_python_daemon_and_vservo_coexist_in_one_venv(tmp_path: Path) -> None:
    """python-daemon (dev extra) and vservo in the same venv: each keeps its import name and works."""
    out = _run([sys.executable, "-c", "import daemon; daemon.DaemonContext; print(daemon.__file__)"],
               cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "site-packages" in out.stdout
    cli = _run([str(VENV_BIN / "vservo"), "--help"], cwd=tmp_path)
    assert cli.returncode == 0, cli.stdout + cli.stderr
    assert "usage: vservo" in cli.stdout


BLOCK = ("mujoco", "matplotlib", "depthai")


def _blocked(code: str) -> str:
    """`code` run with the optional extras' packages made unimportable (sys.modules[name] = None)."""
    return "import sys\n" + "".join(f"sys.modules[{n!r}] = None\n" for n in BLOCK) + code


@pytest.mark.parametrize("code", [
    "import sys\nfrom vservo.daemon.cli import main\nsys.argv = ['vservo', '--help']\n"
    "try:\n    main()\nexcept SystemExit as exc:\n    assert exc.code in (0, None), exc.code\n",
    "import vservo.daemon.app.run\nimport vservo.daemon.serve\nprint('imported')\n",
])
def test_a_production_install_without_sim_plots_oak_extras_works(tmp_path: Path, code: str) -> None:
    """Without mujoco, matplotlib and depthai (the sim, plots and oak extras) the CLI and the service's
    run path still import: they load those packages only where a command needs them."""
    out = _run([sys.executable, "-c", _blocked(code)], cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "Traceback" not in out.stderr
    for name in BLOCK:
        probe = _run([sys.executable, "-c", _blocked(f"import {name}")], cwd=tmp_path)
        assert probe.returncode != 0  # the block does work

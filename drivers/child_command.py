"""The command line of a child Python process that runs one of our modules (the UR controller emulator,
a `vservo run` or `vservo serve` the fault suite kills).

The child imports the same vservo as its parent: it runs the parent's interpreter with `-P` (Python's
safe path, 3.11+), so its working directory is not put first on sys.path, where a checkout's `vservo/`
folder would shadow the installed package. Children started through multiprocessing's spawn (the robot
link, the render process) need nothing: they take their parent's sys.path."""

from __future__ import annotations

import sys


def module_command(module: str, *args: str) -> list[str]:
    """`python -P -m MODULE ARGS...` with the parent's interpreter."""
    return [sys.executable, "-P", "-m", module, *args]

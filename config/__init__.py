"""The shipped configs, installed as package data (`vservo.config`): the demo cell `sim.yaml`, the real
cell example and the systemd unit. Harnesses (the fault suite, the soak) find theirs here, not through
the source tree."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def shipped(name: str) -> Path:
    """Path of a shipped file, e.g. shipped("sim.yaml")."""
    return Path(str(files(__name__) / name))

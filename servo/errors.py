"""The error types every layer raises; the CLI turns each into one line and an exit code."""

from __future__ import annotations

import reprlib
from collections.abc import Iterator
from contextlib import contextmanager

_REPR = reprlib.Repr()  # Python 3.11's takes no arguments
_REPR.maxlevel, _REPR.maxlist, _REPR.maxdict, _REPR.maxstring, _REPR.maxother = 3, 6, 4, 40, 40


def shown(value: object) -> str:
    """A value for a one-line error message: at most 60 characters, bounded in items and depth (a shared,
    aliased structure of 10^10 values stays short)."""
    text = _REPR.repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def excerpt(text: object, limit: int = 16) -> str:
    """A short, sanitised quote of what could not be parsed in a user's file (an unknown key, say): its
    first `limit` characters, control characters escaped, `…` when cut. A file that is no config at all
    (a password file) shows no more of itself than this."""
    text = str(text)
    return repr(text[:limit]) + ("…" if len(text) > limit else "")


def shown_key(name: object) -> str:
    """A mapping key of a user's file for a message: as it is when it reads as a key (an identifier of at
    most 40 characters), else as an excerpt."""
    plain = isinstance(name, str) and name.isidentifier() and len(name) <= 40
    return str(name) if plain else excerpt(name)


class VservoError(Exception):
    """A failure a user can understand from one line. `exit_code` is what the CLI returns."""

    exit_code = 1
    stop_code: str | None = None  # a StopCode value (servo/stop_reason.py) when the error has its own

    def __init__(self, message: str, *, reason: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        # machine-readable reason recorded with every stop (e.g. "robot-unreachable")
        self.reason = reason or type(self).__name__

    @property
    def stop_reason(self):  # -> vservo.servo.stop_reason.StopReason (which imports this module)
        """The typed stop reason this error ends a run with (servo/stop_reason.py)."""
        from vservo.servo.stop_reason import StopReason

        return StopReason.from_error(self)


class InputError(VservoError):
    """A file, argument or value given by the user is wrong (config, scenario, recording, lattice)."""

    exit_code = 2


class ConfigError(InputError):
    """A configuration file is missing or invalid; the message names the file and the key."""


# The optional packages and the pyproject.toml extra that installs each (tests/test_extras.py checks it).
EXTRAS = {"mujoco": "sim", "matplotlib": "plots", "depthai": "oak"}


class MissingExtraError(InputError):
    """An optional package is not installed: `what` needs the extra that brings it."""

    def __init__(self, what: str, package: str) -> None:
        self.extra = EXTRAS[package]
        self.need = f"{what} needs the {self.extra} extra"
        self.fix = f"pip install 'vservo[{self.extra}]'"
        super().__init__(f"{self.need}: {self.fix}", reason="missing-extra")


@contextmanager
def needs_extra(what: str) -> Iterator[None]:
    """`with needs_extra("plotting"): import matplotlib` turns the import of a missing optional package
    (one of EXTRAS, or a module of it) into a MissingExtraError naming its extra; any other import error,
    a broken dependency of the package included, passes through."""
    try:
        yield
    except ModuleNotFoundError as exc:
        package = (exc.name or "").partition(".")[0]
        if package not in EXTRAS:
            raise
        raise MissingExtraError(what, package) from exc


class HardwareError(VservoError):
    """A device (robot, camera, serial port) is missing, unreachable or failed."""

    exit_code = 3


class SafetyStopError(VservoError):
    """The arm was stopped by the safety layer; `reason` is the status code recorded."""

    exit_code = 4

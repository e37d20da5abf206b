"""The `vservo` command line. Every failure ends in one line on stderr and a non-zero exit code;
`--debug` shows the traceback instead."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import sys

from vservo.servo.errors import VservoError

# One module per top-level command under daemon/commands/, each with
# `register(subparsers) -> None` that adds its parser and sets `func(args) -> int`.
COMMAND_MODULES = [
    "vservo.daemon.commands.run",
    "vservo.daemon.commands.bench",
    "vservo.daemon.commands.replay",
    "vservo.daemon.commands.plot",
    "vservo.daemon.commands.calib",
    "vservo.daemon.commands.serve",
    "vservo.daemon.commands.status",
    "vservo.daemon.commands.start",
    "vservo.daemon.commands.stop",
    "vservo.daemon.commands.reset",
    "vservo.daemon.commands.check",
    "vservo.daemon.commands.config",
    "vservo.daemon.commands.target",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vservo",
        description="Visual-servoing daemon for Universal Robots arms with an eye-in-hand camera.",
    )
    parser.add_argument("--version", action="version", version=f"vservo {_version()}")
    parser.set_defaults(drives_arm=False)  # run, serve and calib capture say True (daemon/app/priority.py)
    _add_global_flags(parser, False)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    _global_flags_on_subcommands(parser)
    return parser


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("vservo")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _add_global_flags(parser: argparse.ArgumentParser, default: object) -> None:
    parser.add_argument("-v", "--verbose", action="store_true", default=default,
                        help="log debug messages to stderr")
    parser.add_argument("--debug", action="store_true", default=default,
                        help="show tracebacks instead of one-line errors")


def _global_flags_on_subcommands(parser: argparse.ArgumentParser) -> None:
    """-v and --debug also after the subcommand (`vservo run -v ...`): every subparser, at any depth,
    takes them with a suppressed default, so that a flag given before the subcommand is not reset."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                _add_global_flags(child, argparse.SUPPRESS)
                _global_flags_on_subcommands(child)


def setup_logging(verbose: bool) -> None:
    """Logs to stderr (drivers/stderr_logging.py): under journald without timestamps and with each line's
    syslog priority; other libraries' INFO lines only with -v."""
    from vservo.drivers.stderr_logging import log_to_stderr

    log_to_stderr(logging.DEBUG if verbose else logging.INFO)


def reserve_stdout_for_results() -> None:
    """Native libraries (ur-rtde, depthai) print to file descriptor 1. Our stdout carries results only
    (summaries, --json), so fd 1 is pointed at stderr, with our logs, and sys.stdout writes to a private
    duplicate of the original stdout."""
    try:
        sys.stdout.flush()
        results_fd = os.dup(1)
        os.dup2(2, 1)
        sys.stdout = os.fdopen(results_fd, "w", buffering=1, encoding="utf-8")
    except (OSError, ValueError, AttributeError):
        pass  # no real file descriptors (embedded use): leave stdout as it is


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if argv is None:  # a real command line (not a call from Python code or a test)
        reserve_stdout_for_results()
    setup_logging(args.verbose)
    if argv is None and args.drives_arm:  # a process of its own that drives the arm
        from vservo.daemon.app.priority import servo_process_priority

        servo_process_priority()
    try:
        return int(args.func(args) or 0)
    except VservoError as exc:
        if args.debug:
            raise
        for line in exc.message.splitlines():  # several only when a file has several errors
            print(f"vservo: error: {line}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("vservo: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (`vservo config schema | head`): nothing to report
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # as a process ended by SIGPIPE
    except Exception as exc:  # last resort: still one line, never a traceback
        if args.debug:
            raise
        print(f"vservo: internal error: {type(exc).__name__}: {exc} (rerun with --debug)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

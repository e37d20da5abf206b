"""`vservo config schema | show`: config tooling (daemon/config_tools.py)."""

from __future__ import annotations

import argparse
import json

from vservo.daemon.overrides import add_set_argument


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="config tooling: JSON Schema, effective config",
                       description="`schema` prints the JSON Schema of a cell config (for editors); "
                                   "`show` prints the effective config (defaults, file, --set) with units.")
    csub = p.add_subparsers(dest="config_command", metavar="SUBCOMMAND", required=True)
    s = csub.add_parser("schema", help="print the JSON Schema of a config (or a scenario or board file)")
    s.add_argument("--of", choices=("config", "scenario", "board"), default="config",
                   help="the kind of file (default: a cell config)")
    s.set_defaults(func=schema)
    sh = csub.add_parser("show", help="print the effective config with units")
    sh.add_argument("--config", required=True, help="cell config YAML")
    add_set_argument(sh)
    sh.add_argument("--json", action="store_true", help="print it as one JSON object (SI-free config units)")
    sh.set_defaults(func=show)


def schema(args: argparse.Namespace) -> int:
    from vservo.daemon.config_tools import json_schema

    print(json.dumps(json_schema(args.of), indent=2), flush=True)
    return 0


def show(args: argparse.Namespace) -> int:
    from vservo.daemon.config import load_config
    from vservo.daemon.config_tools import effective
    from vservo.daemon.config_tools import show as show_yaml

    config = load_config(args.config, args.overrides)
    text = json.dumps(effective(config)) + "\n" if args.json else show_yaml(config)
    print(text, end="", flush=True)
    return 0

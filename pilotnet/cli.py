"""The `pilotnet` command line: one entry point, a subcommand per task (see `pilotnet --help`)."""

from __future__ import annotations

import argparse
import importlib
import sys

from pilotnet.commands.args import OneLineParser, os_error_line
from pilotnet.errors import PilotNetError

# Each module in pilotnet/commands/ has `register(subparsers)`, which adds its subcommand and sets
# `func` to a function taking the parsed arguments. Listed in the order `--help` shows them.
COMMAND_MODULES = [
    "pilotnet.commands.demo",
    "pilotnet.commands.saliency",
    "pilotnet.commands.serve",
    "pilotnet.commands.export",
    "pilotnet.commands.info",
    "pilotnet.commands.import_",
    "pilotnet.commands.sim",
    "pilotnet.commands.train",
    "pilotnet.commands.evaluate",
    "pilotnet.commands.analyse",
]


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="pilotnet",
        description="PilotNet steering network and VisualBackProp: explain what it looks at.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except PilotNetError as e:
        # User-facing errors are one line naming the file and the problem; no traceback.
        print(f"pilotnet {args.command}: error: {e}", file=sys.stderr)
        return 1
    except OSError as e:
        # A folder that cannot be written, a full disk: the file and the reason, no traceback.
        print(f"pilotnet {args.command}: error: {os_error_line(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"pilotnet {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

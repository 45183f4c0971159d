"""The `photopose` command. Each subcommand is a module in photopose.commands with a
`register(subparsers)` function that adds its parser and sets `func(args) -> int`.

Exit status (SPEC.md §5): 0 success, 1 the measurement failed, 2 bad usage or bad input
(one line on stderr naming the file and the problem).
"""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys

from photopose import commands
from photopose.errors import InputError, MeasurementError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own exit code is already 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="photopose", description="Camera-based end-effector pose in the laser tracker's frame.")
    parser.add_argument("--version", action="version", version=f"photopose {__import__('photopose').__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.register(sub)
    return parser


def emit(args: argparse.Namespace, data: dict, human: str) -> None:
    """Prints one JSON object with --json, the human-readable text otherwise."""
    if getattr(args, "json", False):
        json.dump(data, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(human if human.endswith("\n") else human + "\n")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except InputError as e:
        print(f"photopose {args.command}: {e}", file=sys.stderr)
        return 2
    except MeasurementError as e:
        print(f"photopose {args.command}: measurement failed: {e}", file=sys.stderr)
        if getattr(args, "json", False):
            emit(args, {"error": str(e)} if e.json is None else e.json, "")
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""The ``jaxnav`` command line: argument parsing and printing only.

Each sub-command lives in ``jaxnav/commands/<name>.py`` and exposes ``add_parser(subparsers)``
(registering itself with ``set_defaults(func=run)``) and ``run(args) -> int``.  Any
:class:`jaxnav.errors.JaxnavError` becomes one line on stderr and exit status 2.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from jaxnav.errors import JaxnavError

COMMANDS = ("demo", "run", "check_jacobians", "denoise", "allan", "convert", "sweep", "tune")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxnav", description="INS + UWB fusion positioning in JAX")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        importlib.import_module(f"jaxnav.commands.{name}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except JaxnavError as exc:
        print(f"jaxnav {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

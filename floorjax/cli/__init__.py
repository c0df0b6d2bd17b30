"""The ``floorjax`` command line: argument parsing and printing only; the work is the library's.

Each subcommand is a module ``cmd_<name>.py`` in this package exposing ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; :func:`main` discovers them, so stages add commands without
touching a shared file. ``python -m floorjax.cli`` runs it too.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys


def _commands():
    mods = []
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda i: i.name):
        if info.name.startswith("cmd_"):
            mods.append(importlib.import_module(f"{__name__}.{info.name}"))
    return mods


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="floorjax", description="JAX floor perception for mobile robots.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for mod in _commands():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except (ValueError, FileNotFoundError) as e:  # boundary errors: one clear line, nonzero exit
        print(f"floorjax {args.command}: error: {e}", file=sys.stderr)
        return 2

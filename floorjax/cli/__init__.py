"""The ``floorjax`` command line: argument parsing and printing only; the work is the library's.

Each subcommand is a module ``cmd_<name>.py`` in this package exposing ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; :func:`main` discovers them, so stages add commands without
touching a shared file. ``python -m floorjax.cli`` runs it too.

Every command uses the persistent XLA compilation cache (:mod:`floorjax.core.compile_cache`: a per-user folder,
``FLOORJAX_CACHE_DIR`` to move it) unless ``--no-cache`` is given or ``FLOORJAX_NO_CACHE=1`` is set.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from floorjax.core import compile_cache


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
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--no-cache", action="store_true",
                        help="do not use the persistent compilation cache (also FLOORJAX_NO_CACHE=1)")
    for mod in _commands():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP, parents=[common])
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if not (args.no_cache or compile_cache.disabled_by_env()):
        compile_cache.enable()
    try:
        return int(args._run(args) or 0)
    except (ValueError, FileNotFoundError) as e:  # boundary errors: one clear line, nonzero exit
        print(f"floorjax {args.command}: error: {e}", file=sys.stderr)
        return 2

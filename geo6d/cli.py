"""The ``geo6d`` command line.

Subcommands live next to the code they drive; each module exposes
``register(subparsers)`` and sets ``func(args) -> int`` on its parsers:

* ``demo``                    — :mod:`geo6d.demo` (the README's main job)
* ``verify``                  — :mod:`verification.cli`
* ``features``                — :mod:`geo6d.data.cli`
* ``show``                    — :mod:`geo6d.data.show`
* ``train``, ``eval``, ``study`` — :mod:`geo6d.nn.cli`

Bad input (a ``ValueError`` or ``OSError`` from the library) is reported as one line
``error: …`` on stderr with exit status 2; ``geo6d --debug COMMAND`` shows the traceback.

The modules are imported when the parser is built, and they import torch /
open3d only when a command runs, so ``geo6d --help`` stays fast.
"""
from __future__ import annotations

import argparse
import importlib
import sys

_COMMAND_MODULES = ("geo6d.demo", "verification.cli", "geo6d.data.cli", "geo6d.data.show", "geo6d.data.score_cli",
                    "geo6d.nn.cli")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="geo6d",
        description="Geo6D geometric constraints for RGB-D 6D pose: features, verification, training.",
    )
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error instead of one line")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError) as exc:  # bad input (the library's "expected …, got …") or files
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

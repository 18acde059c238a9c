"""The ``geo6d`` command line.

Subcommands live next to the code they drive; each module exposes
``register(subparsers)`` and sets ``func(args) -> int`` on its parsers.  :data:`COMMANDS`
names, for every subcommand, that module, its one-line help and the extra it needs:

* ``demo``                       — :mod:`geo6d.app.demo` (the README's main job), ``[all]``
* ``verify``                     — :mod:`verification.cli`, ``[verify]``
* ``features``, ``show``, ``score`` — :mod:`geo6d.app.data_cli`, :mod:`geo6d.app.show`,
  :mod:`geo6d.app.score_cli`, ``[data]``
* ``train``, ``eval``, ``study`` — :mod:`geo6d.app.train_cli`, ``[torch]``

The parser is built lazily: ``geo6d --help`` imports none of those modules (so it works on
a core install, without torch, open3d or matplotlib, and a ``verification.py`` of the user's
cannot break it), and ``geo6d COMMAND …`` imports only the module of ``COMMAND``.

Bad input (a ``ValueError`` or ``OSError`` from the library) is reported as one line
``error: …`` on stderr with exit status 2, and so is a missing optional dependency (naming
the extra to install); ``geo6d --debug COMMAND`` shows the traceback.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path
from typing import Iterable, NamedTuple

from . import __version__

__all__ = ["COMMANDS", "OPTIONAL_MODULES", "build_parser", "main"]


class Command(NamedTuple):
    module: str  #: the module whose ``register(subparsers)`` adds the subcommand
    help: str  #: its line in ``geo6d --help``
    extra: str  #: ``pip install 'geo6d[extra]'`` gives everything it needs


COMMANDS: dict[str, Command] = {
    "demo": Command("geo6d.app.demo", "the main job on embedded data (no arguments needed)", "all"),
    "verify": Command("verification.cli", "check the geometry against closed forms, Open3D and sympy", "verify"),
    "features": Command("geo6d.app.data_cli", "write one frame's Geo6D samples (BOP or YCB-Video)", "data"),
    "show": Command("geo6d.app.show", "draw GT and estimated poses of one BOP frame over its RGB image (PNG)",
                    "data"),
    "score": Command("geo6d.app.score_cli",
                     "score a BOP19 results CSV: ADD(S)-0.1d, ADD-S AUC, MSSD, MSPD, VSD recalls and AR", "data"),
    "train": Command("geo6d.app.train_cli", "train a Geo6D regressor (synthetic benchmark or real BOP / YCB-V frames)",
                     "torch"),
    "eval": Command("geo6d.app.train_cli", "evaluate a checkpoint (ADD(S) accuracy, accuracy-threshold curve)", "torch"),
    "study": Command("geo6d.app.train_cli", "the paper's ablation study: tune, train the rows over seeds, paired "
                     "intervals, the tables (geo6d.app.study)", "torch"),
}

#: The optional dependencies (top-level module -> distribution); each is in the extras of
#: the commands that import it (setup.cfg ``extras_require``).
OPTIONAL_MODULES = {"torch": "torch", "tqdm": "tqdm", "matplotlib": "matplotlib", "open3d": "open3d",
                    "PIL": "Pillow", "sympy": "sympy"}


class _Subparsers:
    """The subparsers action as a module's ``register`` sees it: the help comes from :data:`COMMANDS`."""

    def __init__(self, sub):
        self._sub = sub

    def add_parser(self, name: str, **kwargs):
        kwargs.setdefault("help", COMMANDS[name].help)
        return self._sub.add_parser(name, **kwargs)


def _import_command_module(name: str):
    if name in ("verification.cli", "geo6d.app.demo"):  # the demo runs the verification report too
        _check_verification()
    return importlib.import_module(name)


def _check_verification() -> None:
    """Fail when ``verification`` is not geo6d's package (a ``verification.py`` of the user's on
    ``sys.path``, e.g. in the working directory under ``python -m geo6d``, would shadow it)."""
    mod = importlib.import_module("verification")
    where = Path(getattr(mod, "__file__", None) or "?")
    ours = Path(__file__).resolve().parent.parent
    if not hasattr(mod, "__path__") or where.resolve().parent.parent != ours:
        raise ValueError(f"expected geo6d's 'verification' package (in {ours}), got {where}: rename the "
                          "module that shadows it")


def build_parser(commands: Iterable[str] = ()) -> argparse.ArgumentParser:
    """The ``geo6d`` parser with the full subparsers of ``commands`` (their modules imported)
    and a help-only entry for every other subcommand (nothing imported)."""
    parser = argparse.ArgumentParser(
        prog="geo6d",
        description="Geo6D geometric constraints for RGB-D 6D pose: features, verification, training.",
    )
    parser.add_argument("--version", action="version", version=f"geo6d {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error instead of one line")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules = {COMMANDS[c].module for c in commands if c in COMMANDS}
    for module in dict.fromkeys(c.module for c in COMMANDS.values() if c.module in modules):
        _import_command_module(module).register(_Subparsers(sub))
    for name, command in COMMANDS.items():
        if command.module not in modules:
            sub.add_parser(name, help=command.help)
    return parser


def _command_of(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names (its first word that is not an option), if any."""
    return next((a for a in argv if not a.startswith("-")), None)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    command = _command_of(argv)
    debug = "--debug" in (argv[: argv.index(command)] if command is not None else argv)
    try:
        parser = build_parser([command] if command is not None else [])
        args = parser.parse_args(argv)
        if getattr(args, "func", None) is None:
            parser.print_help()
            return 2
        return int(args.func(args) or 0)
    except ModuleNotFoundError as exc:  # an optional dependency the command needs
        root = (exc.name or "").split(".")[0]
        if debug or root not in OPTIONAL_MODULES or command not in COMMANDS:
            raise
        print(f"error: geo6d {command} needs {OPTIONAL_MODULES[root]}, which is not installed: "
              f"pip install 'geo6d[{COMMANDS[command].extra}]'", file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:  # bad input (the library's "expected …, got …") or files
        if debug:
            raise
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return 2


def _one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line; an OSError as "what: 'file'" (no "[Errno 2]")."""
    if isinstance(exc, OSError) and exc.strerror and exc.filename is not None:
        text = f"{exc.strerror}: {os.fspath(exc.filename)!r}"
    else:
        text = str(exc)
    return " ".join(line.strip() for line in text.splitlines() if line.strip())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

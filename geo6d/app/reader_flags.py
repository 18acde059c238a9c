"""The command-line flags of the registered readers, shared by ``geo6d train``, ``eval`` and
``features``: one root flag per reader of :data:`geo6d.readers.registry.READERS` (at most one
given) and every reader's options (:class:`geo6d.readers.protocol.ReaderOption`), each flag with
one meaning in every command.  A new reader gets its flags here without an edit.
"""
from __future__ import annotations

import argparse

from geo6d.readers.registry import READERS, reader_class

__all__ = ["add_reader_flags", "reader_from_args"]


def _dest(flag: str) -> str:
    return flag.lstrip("-").replace("-", "_")


def add_reader_flags(group, *, required: bool = False, also: dict[str, str] | None = None) -> None:
    """Add every reader's root flag (mutually exclusive; one ``required``) and option flags to ``group``
    (an argparse parser or argument group).  Option flags default to None, so that what was given
    is known; the reader's defaults fill the rest (:func:`reader_from_args`).  ``also`` maps a flag
    to what it means for the command without a reader folder (appended to its help)."""
    also = also or {}
    roots = group.add_mutually_exclusive_group(required=required)
    for name in READERS:
        cls = reader_class(name)
        roots.add_argument(cls.root_flag, metavar="DIR", help=cls.root_help)
    for name in READERS:
        for o in reader_class(name).OPTIONS:
            default = "" if o.default is None else f" (default {o.default})"
            extra = f"; {also[o.flag]}" if o.flag in also else ""
            group.add_argument(o.flag, dest=_dest(o.flag), type=o.type, nargs="+" if o.many else None,
                               choices=o.choices, default=None,
                               help=f"{o.help}{default}; with {reader_class(name).root_flag}{extra}")


def reader_from_args(args: argparse.Namespace, *, free: tuple[str, ...] = ()) -> tuple[str, str, dict] | None:
    """``(reader, root, options given)`` of the parsed flags, None when no root flag was given.

    An option flag of a reader other than the chosen one raises ``ValueError`` naming both flags;
    without a root, the flags in ``free`` (which the command also uses otherwise) are let through.
    """
    chosen = [name for name in READERS if getattr(args, _dest(reader_class(name).root_flag), None)]
    name = chosen[0] if chosen else None
    options = {}
    for other in READERS:
        for o in reader_class(other).OPTIONS:
            value = getattr(args, _dest(o.flag), None)
            if value is None or (name is None and o.flag in free):
                continue
            if other != name:
                given = reader_class(name).root_flag if name else "no reader folder"
                raise ValueError(f"expected {reader_class(other).root_flag} with {o.flag}, got {given}")
            options[o.name] = value
    if name is None:
        return None
    return name, str(getattr(args, _dest(reader_class(name).root_flag))), options


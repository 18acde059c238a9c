"""The dataset readers by name: :data:`READERS`, the one place a reader is registered.

Everything else about a reader lives in its own module (:mod:`geo6d.readers.protocol`): its
options, how they open it and which frames they select.  Configs
(:class:`geo6d.nn.data.RealDataConfig`), ``PoseDataset`` and the flags of ``geo6d train``,
``eval`` and ``features`` (:mod:`geo6d.app.reader_flags`) are derived from here.
"""
from __future__ import annotations

import importlib

__all__ = ["READERS", "reader_class", "check_options", "open_reader", "selected_frames"]

#: reader name -> "module:Class" (imported when first used, so a reader's dependencies load only for it)
READERS: dict[str, str] = {
    "bop": "geo6d.readers.bop:BopDataset",
    "ycbv": "geo6d.readers.ycbv:YcbvDataset",
}


def reader_class(name: str) -> type:
    """The reader class registered as ``name``."""
    if not isinstance(name, str) or name not in READERS:
        raise ValueError(f"expected a reader in {sorted(READERS)}, got {name!r}")
    module, cls = READERS[name].split(":")
    return getattr(importlib.import_module(module), cls)


def check_options(name: str, options: dict | None) -> dict:
    """``options`` of reader ``name``, checked and completed with the defaults (a new dict)."""
    spec = {o.name: o for o in reader_class(name).OPTIONS}
    options = {} if options is None else options
    if not isinstance(options, dict):
        raise ValueError(f"expected the options of reader {name!r} as a dict, got {type(options).__name__}")
    unknown = sorted(set(options) - set(spec))
    if unknown:
        raise ValueError(f"expected options of reader {name!r} from {sorted(spec)}, got unknown {unknown}")
    return {k: o.parse(options.get(k), name) for k, o in spec.items()}


def open_reader(name: str, root, options: dict | None = None, **common):
    """The reader ``name`` of folder ``root`` with ``options`` (:func:`check_options`) and the
    keyword arguments every reader takes (``min_points``, ``strategy``, ``with_rgb`` …)."""
    return reader_class(name).from_options(root, check_options(name, options), **common)


def selected_frames(reader, options: dict | None) -> list[str]:
    """The frame names that ``options`` select in ``reader`` (its ``selection``)."""
    return reader.select_frames(**reader.selection(check_options(reader.name, options)))

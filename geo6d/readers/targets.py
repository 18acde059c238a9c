"""BOP's targets file (``test_targets_bop19.json``): which instances of which objects a method must find.

Read by :func:`read_targets`; used by ``geo6d score`` (:mod:`geo6d.app.scoring`) and by
:class:`geo6d.nn.data.PoseDataset` (``targets=``) to pick the same instances.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from .bop import read_json
from .images import DataFileError

__all__ = ["Target", "read_targets"]


@dataclass(frozen=True)
class Target:
    """One entry of ``test_targets_bop19.json``: find ``inst_count`` instances of ``obj_id``."""

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int


def _nonneg_int(value: Any, what: str, path: str, key: str, least: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise DataFileError(path, f"expected an integer ≥ {least} for '{what}', got {value!r}", key=key)
    return value


def read_targets(path: str | os.PathLike) -> list[Target]:
    """Read a BOP targets file (``test_targets_bop19.json``): a JSON list of
    ``{"scene_id", "im_id", "obj_id", "inst_count"}``.

    A malformed file raises :class:`geo6d.readers.images.DataFileError` naming the entry.
    """
    path = os.fspath(path)
    raw = read_json(path)
    if not isinstance(raw, list):
        raise DataFileError(path, f"expected a JSON list of targets, got {type(raw).__name__}")
    out, seen = [], set()
    for i, item in enumerate(raw):
        key = f"[{i}]"
        if not isinstance(item, dict):
            raise DataFileError(path, f"expected an object with scene_id, im_id, obj_id, inst_count, "
                                f"got {type(item).__name__}", key=key)
        vals = []
        for name in ("scene_id", "im_id", "obj_id", "inst_count"):
            if name not in item:
                raise DataFileError(path, f"expected a key '{name}', got keys {sorted(item)}", key=key)
            vals.append(_nonneg_int(item[name], name, path, key, 1 if name == "inst_count" else 0))
        ident = tuple(vals[:3])
        if ident in seen:
            raise DataFileError(path, f"expected one entry per (scene_id, im_id, obj_id), got {ident} twice",
                                key=key)
        seen.add(ident)
        out.append(Target(*vals))
    return out

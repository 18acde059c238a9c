"""The one progress-bar rule of geo6d (readers, eval, score, verify, training, rendering).

``progress``: ``False`` (off), ``True`` (on when stderr is a terminal, so that logs and CI
output stay clean) or ``"force"`` (on whatever stderr is).  tqdm is imported only when a bar
is drawn (it comes with the ``data`` extra).
"""
from __future__ import annotations

import sys
from typing import Iterable

__all__ = ["progress_bar", "progress_enabled"]


def progress_enabled(progress: bool | str) -> bool:
    """Whether a bar is drawn for ``progress`` (validated: False, True or "force")."""
    if not (isinstance(progress, bool) or progress == "force"):
        raise ValueError(f"expected 'progress' False, True or 'force', got {progress!r}")
    if progress is True:
        isatty = getattr(sys.stderr, "isatty", None)
        return bool(callable(isatty) and isatty())
    return progress == "force"


def progress_bar(iterable: Iterable | None = None, *, total: int | None = None, desc: str = "", unit: str = "it",
                 progress: bool | str = True, leave: bool = True):
    """``iterable`` wrapped in a tqdm bar on stderr when :func:`progress_enabled`, else as it is.

    With ``iterable=None`` the bar (or None when off) is returned for manual ``update`` calls.
    """
    if not progress_enabled(progress):
        return iterable
    try:
        from tqdm import tqdm
    except ImportError as exc:
        raise ImportError("progress bars need tqdm: pip install 'geo6d[data]' (or pip install tqdm)") from exc
    return tqdm(iterable, total=total, desc=desc, unit=unit, file=sys.stderr, leave=leave)

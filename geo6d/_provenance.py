"""Which code produced a result: geo6d's version and, in a git checkout, its commit.

Study and curve records carry it, so that a table in a README can say which code
trained its runs (a run read back from an older record says "not recorded").
"""
from __future__ import annotations

import subprocess
from pathlib import Path

from . import __version__

#: The package folder: its commit is the checkout's, its changes are ``geo6d/``'s.
PACKAGE = Path(__file__).resolve().parent


def _git(*args: str) -> str | None:
    try:
        r = subprocess.run(["git", "-C", str(PACKAGE), *args], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None  # no git, or it hung: the commit is unknown, never a guess
    return r.stdout if r.returncode == 0 else None


def source() -> dict:
    """``{"version", "commit", "dirty"}`` of the imported geo6d: ``commit`` the checkout's HEAD
    (None outside a git checkout, e.g. an installed wheel), ``dirty`` whether the package's files
    differ from it (None where unknown)."""
    # the package's own files must be tracked: a copy installed in a virtual environment inside some
    # other project's checkout would otherwise report that project's commit
    tracked = _git("ls-files", "--", "__init__.py")
    head = _git("rev-parse", "HEAD") if tracked and tracked.strip() else None
    commit = head.strip() if head and head.strip() else None
    status = _git("status", "--porcelain", "--untracked-files=no", "--", ".") if commit else None
    return {"version": __version__, "commit": commit, "dirty": None if status is None else bool(status.strip())}


def describe(src: dict | None) -> str:
    """``src`` in words for a table's header: ``geo6d 0.1.0 at 5be528a`` (``+ local changes``), or
    ``not recorded`` for records that predate provenance."""
    if not src:
        return "not recorded"
    text = f"geo6d {src.get('version', '?')}"
    if src.get("commit"):
        text += f" at {src['commit'][:7]}" + (" + local changes" if src.get("dirty") else "")
    else:
        text += " (commit unknown: no git, or not a checkout that tracks it)"
    return text


def run_sources(records) -> list[str]:
    """The distinct :func:`describe` texts of the ``"source"`` of ``records`` (run records), sorted."""
    return sorted({describe(r.get("source")) for r in records})


def trained_by(src: dict | None, lead: str = "") -> str:
    """``src`` (a results document's ``{"tables": source(), "runs": run_sources(...)}``) in words:
    ``runs trained by ...`` and, where other code wrote the tables, ``tables by ...``, after ``lead``;
    "" for documents that predate provenance, so that their rendering stays as it was."""
    if not src:
        return ""
    tables = describe(src["tables"])
    return (f"{lead}runs trained by {', '.join(src['runs'])}"
            + ("" if [tables] == list(src["runs"]) else f", tables by {tables}"))

"""Atomic file writes: the one place that owns them (a reader never sees a half-written file;
a write killed midway leaves the old file, plus at most a ``.<name>.geo6d-tmp<pid>`` beside it,
which the next write of that file, or :func:`remove_stale_temporaries`, removes once process
``<pid>`` is gone)."""
from __future__ import annotations

import os
import re
from pathlib import Path

__all__ = ["atomic_write_bytes", "atomic_write_text", "save_figure", "remove_stale_temporaries", "temporary_name",
           "cache_folder"]

_TMP_TAG = ".geo6d-tmp"
#: ``.<name>.geo6d-tmp<pid>``, and ``.<name>.tmp<pid>`` of the releases before the tag
_TMP_RE = re.compile(r"^\.(?P<name>.+?)(?:\.geo6d-tmp|\.tmp)(?P<pid>\d+)$")


def cache_folder(cache_dir: str | os.PathLike | None = None) -> Path:
    """Where the rendered benchmarks are cached: ``cache_dir``, else ``$GEO6D_CACHE``, else ``~/.cache/geo6d``."""
    if cache_dir is None:
        cache_dir = os.environ.get("GEO6D_CACHE", Path.home() / ".cache" / "geo6d")
    return Path(cache_dir)


def temporary_name(path: str | os.PathLike, pid: int | None = None) -> Path:
    """The temporary file :func:`atomic_write_bytes` writes ``path`` through in process ``pid``."""
    path = Path(path)
    return path.with_name(f".{path.name}{_TMP_TAG}{os.getpid() if pid is None else int(pid)}")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # exists (another user's) or cannot tell: leave its file alone
    return True


def remove_stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Remove the temporaries that writes killed midway left (their process is gone).

    ``path`` is a file (its own temporaries) or a folder (every temporary in it); a
    temporary of a live process (a concurrent writer) is kept.  Returns the removed paths.
    """
    path = Path(path)
    folder, name = (path, None) if path.is_dir() else (path.parent, path.name)
    if not folder.is_dir():
        return []
    removed = []
    for entry in folder.iterdir():
        m = _TMP_RE.match(entry.name)
        if m is None or (name is not None and m["name"] != name) or _alive(int(m["pid"])):
            continue
        try:
            entry.unlink()
            removed.append(entry)
        except FileNotFoundError:  # another process cleaned it first
            pass
    return removed


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temporary file in the same folder, fsync and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    tmp = temporary_name(path)
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """:func:`atomic_write_bytes` of ``text`` encoded as UTF-8."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def save_figure(fig, path: str | os.PathLike, dpi: int = 110) -> Path:
    """A matplotlib figure as PNG, written atomically."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return atomic_write_bytes(path, buf.getvalue())


def input_file_problem(path: str | os.PathLike) -> str | None:
    """Why ``path`` cannot be read as a file ("no such file", "a directory"), or None."""
    p = Path(path)
    if p.is_dir():
        return "a directory"
    if not p.is_file():
        return "no such file"
    return None


def check_output_file(path: str | os.PathLike, flag: str) -> Path:
    """``path`` as a file to write, checked before any work: not a directory, and its folder a
    folder or creatable (the writers make missing folders), not under a file.  ``flag`` names the
    argument in the message (``--json``, ``out=``)."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"expected {flag} as a file to write, got {os.fspath(path)!r}, which is a directory")
    for parent in p.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"expected {flag} as a file to write, got {os.fspath(path)!r}, under "
                                 f"{os.fspath(parent)!r}, which is a file")
            break
    return p


def write_section(path: str | os.PathLike, markers: tuple[str, str], body: str, *, check: bool = False) -> bool:
    """Put ``body`` between the two ``markers`` lines of the text file ``path`` (a README's
    generated section), atomically.  With ``check=True`` nothing is written; returns whether the
    section already holds ``body``."""
    begin, end = markers
    text = Path(path).read_text(encoding="utf-8")
    if begin not in text or end not in text:
        raise ValueError(f"expected the markers {begin!r} and {end!r} in {os.fspath(path)}, got none")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    new = f"{head}{begin}\n{body}\n{end}{tail}"
    if check:
        return new == text
    if new != text:
        atomic_write_text(path, new)
    return True


"""geo6d._progress: the one progress-bar rule (off / on at a terminal / forced)."""
from __future__ import annotations

import io

import pytest

from geo6d._progress import progress_bar, progress_enabled


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_rule(monkeypatch):
    monkeypatch.setattr("sys.stderr", io.StringIO())
    assert progress_enabled(False) is False and progress_enabled(True) is False and progress_enabled("force")
    monkeypatch.setattr("sys.stderr", _Tty())
    assert progress_enabled(True) is True
    for bad in ("yes", 1, None):
        with pytest.raises(ValueError, match="expected 'progress' False, True or 'force'"):
            progress_enabled(bad)


def test_bar_draws_only_when_enabled(monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr("sys.stderr", err)
    items = [1, 2, 3]
    assert progress_bar(items, total=3, progress=True) is items  # not a terminal: the iterable itself
    assert progress_bar(None, progress=False) is None
    assert list(progress_bar(items, total=3, desc="unit test", progress="force")) == items
    assert "unit test" in err.getvalue() and "3/3" in err.getvalue()

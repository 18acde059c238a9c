"""Which code produced a result (geo6d._provenance): the commit is git's own answer, local changes
to the package are seen, and a record without provenance says "not recorded" (never a guess)."""
from __future__ import annotations

import json
import shutil
import subprocess

import pytest

import geo6d
from geo6d import _provenance as P

needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")


def _git(repo, *args):
    return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, check=True).stdout


@pytest.fixture
def repo(tmp_path, monkeypatch):
    """A git checkout holding one committed package file, which P.PACKAGE points at."""
    pkg = tmp_path / "repo" / "pkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "mod.py").write_text("x = 1\n")
    _git(tmp_path / "repo", "init", "-q")
    _git(tmp_path / "repo", "add", ".")
    _git(tmp_path / "repo", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    monkeypatch.setattr(P, "PACKAGE", pkg)
    return pkg


@needs_git
def test_the_commit_is_head_and_changes_to_the_package_make_it_dirty(repo):
    head = _git(repo, "rev-parse", "HEAD").strip()
    assert P.source() == {"version": geo6d.__version__, "commit": head, "dirty": False}
    (repo / "notes.txt").write_text("untracked: not the code that ran\n")
    assert P.source()["dirty"] is False
    (repo / "mod.py").write_text("x = 2\n")
    assert P.source() == {"version": geo6d.__version__, "commit": head, "dirty": True}
    assert P.describe(P.source()) == f"geo6d {geo6d.__version__} at {head[:7]} + local changes"


@needs_git
def test_a_copy_inside_another_projects_checkout_is_not_that_projects_commit(repo, monkeypatch):
    """An installed copy under an untracked (ignored) folder of some other checkout, such as a virtual
    environment in a user's project: git answers for the project, which did not produce geo6d."""
    site = repo.parent / ".venv" / "site-packages" / "geo6d"
    site.mkdir(parents=True)
    (site / "__init__.py").write_text("")
    (repo.parent / ".gitignore").write_text(".venv/\n")
    monkeypatch.setattr(P, "PACKAGE", site)
    assert P.source() == {"version": geo6d.__version__, "commit": None, "dirty": None}


@needs_git
def test_outside_a_checkout_the_commit_is_unknown(tmp_path, monkeypatch):
    monkeypatch.setattr(P, "PACKAGE", tmp_path)
    src = P.source()
    assert src == {"version": geo6d.__version__, "commit": None, "dirty": None}
    assert P.describe(src) == f"geo6d {geo6d.__version__} (commit unknown: no git, or not a checkout that tracks it)"


def test_without_git_the_commit_is_unknown(monkeypatch):
    def no_git(*a, **k):
        raise FileNotFoundError("git")

    monkeypatch.setattr(P.subprocess, "run", no_git)
    assert P.source() == {"version": geo6d.__version__, "commit": None, "dirty": None}


def test_words_for_records_with_and_without_provenance():
    a = {"version": "0.1.0", "commit": "a" * 40, "dirty": False}
    b = {"version": "0.1.0", "commit": "b" * 40, "dirty": True}
    assert P.describe(None) == P.describe({}) == "not recorded"
    assert P.run_sources([{"source": a}, {"source": a}, {}, {"source": b}]) == [
        "geo6d 0.1.0 at aaaaaaa", "geo6d 0.1.0 at bbbbbbb + local changes", "not recorded"]
    assert P.trained_by(None, "; ") == ""
    assert P.trained_by({"tables": a, "runs": ["geo6d 0.1.0 at aaaaaaa"]}, "; ") == (
        "; runs trained by geo6d 0.1.0 at aaaaaaa")
    assert P.trained_by({"tables": b, "runs": ["not recorded"]}) == (
        "runs trained by not recorded, tables by geo6d 0.1.0 at bbbbbbb + local changes")


def test_curve_records_carry_the_code_that_trained_them(tmp_path, monkeypatch):
    """curve_job's records hold source(); the curve's document lists them and its header says so; a
    record from before provenance is reported as not recorded (the study's records: tests/test_study.py)."""
    pytest.importorskip("torch")
    from geo6d.app.curves import render_curves, run_curves
    from tests.test_curves import _cfg

    stamp = {"version": "9.9", "commit": "c" * 40, "dirty": False}
    monkeypatch.setattr(P, "source", lambda: dict(stamp))
    doc = run_curves(_cfg(tmp_path, (2, 5)), (2, 5), progress=False, verbose=False)
    assert doc["source"] == {"tables": stamp, "runs": ["geo6d 9.9 at ccccccc"]}
    assert "; runs trained by geo6d 9.9 at ccccccc." in render_curves(doc).splitlines()[0]
    rec = tmp_path / "out" / "runs" / "1-offset-xyd" / "seed0" / "curve_2.json"
    old = json.loads(rec.read_text())
    del old["source"]  # as written before provenance (the key is the same: read back, not retrained)
    rec.write_text(json.dumps(old))
    again = run_curves(_cfg(tmp_path, (2, 5)), (2, 5), progress=False, verbose=False)
    assert again["source"]["runs"] == ["geo6d 9.9 at ccccccc", "not recorded"]
    assert "runs trained by geo6d 9.9 at ccccccc, not recorded, tables by geo6d 9.9 at ccccccc" in (
        render_curves(again).splitlines()[0])

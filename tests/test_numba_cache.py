"""``import geo6d`` where numba cannot write its cache (read-only site-packages and $HOME).

numba looks for a cache directory next to the source (``__pycache__``), then in
the user-wide cache (``~/.cache/numba``); when neither is writable it raises
"cannot cache function" at decoration time, i.e. during ``import geo6d``.
geo6d must fall back to a private writable directory (or no cache) with one
warning.  Reproduced in a subprocess on a copy of the package whose
``__pycache__`` folders are plain files and whose $HOME lies below a plain
file: neither can be created, even by root (``chmod`` alone does not stop root).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import geo6d

PACKAGE = Path(geo6d.__file__).resolve().parent

SCRIPT = """
import warnings
warnings.simplefilter("always")
import numpy as np
import geo6d, geo6d.metrics as M
print("FILE", geo6d.__file__)
pts = np.random.default_rng(0).normal(size=(50, 3))
R = np.eye(3)
t = np.array([0.0, 0.0, 1.0])
print("ADD", M.add(R, t, R, t + [0.0, 0.0, 0.01], pts))  # one small kernel: compiled, then cached
"""


def _read_only_copy(tmp_path: Path) -> Path:
    """A copy of the package in which no ``__pycache__`` can be created."""
    root = tmp_path / "site"
    shutil.copytree(PACKAGE, root / "geo6d", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for folder in [p for p in (root / "geo6d").rglob("*") if p.is_dir()] + [root / "geo6d"]:
        (folder / "__pycache__").write_text("not a directory: numba's in-tree cache cannot live here\n")
    return root


def _run(tmp_path: Path, **env_overrides) -> subprocess.CompletedProcess:
    root = _read_only_copy(tmp_path)
    blocker = tmp_path / "blocker"
    blocker.write_text("a file: nothing can be created below it\n")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME", "NUMBA_DISABLE_JIT", "PYTHONPATH")}
    env.update(PYTHONPATH=str(root), HOME=str(blocker / "home"), TMPDIR=str(tmp), **env_overrides)
    return subprocess.run([sys.executable, "-c", SCRIPT], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=600)


@pytest.mark.parametrize("cache_dir", [None, "unwritable"])
def test_import_falls_back_to_a_writable_cache_with_one_warning(tmp_path, cache_dir):
    extra = {} if cache_dir is None else {"NUMBA_CACHE_DIR": str(tmp_path / "blocker" / "numba")}
    proc = _run(tmp_path, **extra)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "cannot cache function" not in proc.stderr
    lines = dict(line.split(" ", 1) for line in proc.stdout.splitlines() if " " in line)
    assert Path(lines["FILE"]).resolve().is_relative_to((tmp_path / "site").resolve())  # the copy ran
    assert float(lines["ADD"]) == pytest.approx(0.01)
    warned = [line for line in proc.stderr.splitlines() if "numba cannot write its cache" in line]
    assert len(warned) == 1, proc.stderr[-3000:]
    # The kernels were cached in the fallback directory (under TMPDIR), not lost.
    cached = list((tmp_path / "tmp").rglob("*.nbi"))
    assert cached, f"expected numba index files under {tmp_path / 'tmp'}, got none; {proc.stderr[-2000:]}"


def test_import_with_a_writable_numba_cache_dir_does_not_warn(tmp_path):
    proc = _run(tmp_path, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "numba cannot write its cache" not in proc.stderr
    assert list((tmp_path / "numba-cache").rglob("*.nbi"))

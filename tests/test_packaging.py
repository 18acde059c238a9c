"""Installs beyond this machine: the extras' environment markers pick an Open3D that has
wheels on each platform, the extras give each command what it imports, one source for the
version, a LICENSE that matches the metadata, and an sdist that carries the tests."""
from __future__ import annotations

import configparser
import importlib.metadata
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

import geo6d
from geo6d.cli import COMMANDS

try:
    from packaging.requirements import Requirement
except ImportError:  # pragma: no cover - pip vendors it
    from pip._vendor.packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
CFG = configparser.ConfigParser()
CFG.read(ROOT / "setup.cfg")

#: platform -> the marker environment pip evaluates there (CPython 3.11)
PLATFORMS = {
    "linux x86_64": {"sys_platform": "linux", "platform_system": "Linux", "platform_machine": "x86_64",
                     "os_name": "posix"},
    "linux aarch64": {"sys_platform": "linux", "platform_system": "Linux", "platform_machine": "aarch64",
                      "os_name": "posix"},
    "macOS arm64": {"sys_platform": "darwin", "platform_system": "Darwin", "platform_machine": "arm64",
                    "os_name": "posix"},
    "Windows": {"sys_platform": "win32", "platform_system": "Windows", "platform_machine": "AMD64", "os_name": "nt"},
}
ENV_BASE = {"python_version": "3.11", "python_full_version": "3.11.7", "implementation_name": "cpython",
            "platform_python_implementation": "CPython", "platform_release": "", "platform_version": "",
            "implementation_version": "3.11.7", "extra": ""}


def _extras() -> dict[str, list[Requirement]]:
    raw = CFG["options.extras_require"]
    return {name: [Requirement(line) for line in raw[name].strip().splitlines() if line.strip()] for name in raw}


def _installs(extra: str, platform: str) -> set[str]:
    env = {**ENV_BASE, **PLATFORMS[platform]}
    return {r.name.lower() for r in _extras()[extra] if r.marker is None or r.marker.evaluate(env)}


@pytest.mark.parametrize("platform", PLATFORMS)
def test_open3d_marker_picks_the_build_with_wheels(platform):
    # open3d-cpu publishes Linux x86_64 wheels only; the full open3d has macOS and Windows ones
    want = "open3d-cpu" if platform == "linux x86_64" else "open3d"
    for extra in ("open3d", "torch", "data", "verify", "all"):
        got = _installs(extra, platform) & {"open3d", "open3d-cpu"}
        assert got == {want}, (extra, platform, got)


def test_extras_cover_what_the_commands_import():
    # what each group of commands imports beyond the core (geo6d.cli.OPTIONAL_MODULES' distributions)
    needs = {"torch": {"torch", "tqdm", "matplotlib", "pillow", "open3d-cpu"},   # train renders (open3d), reads frames
             "data": {"pillow", "tqdm", "matplotlib", "open3d-cpu"},             # show draws, score's VSD renders
             "verify": {"pillow", "sympy", "open3d-cpu"},
             "all": {"torch", "tqdm", "matplotlib", "pillow", "open3d-cpu", "sympy"}}
    assert {c.extra for c in COMMANDS.values()} <= set(needs)
    for extra, want in needs.items():
        assert want <= _installs(extra, "linux x86_64"), extra
    assert _installs("all", "linux x86_64") == set().union(*(_installs(e, "linux x86_64") for e in needs))


def test_one_source_for_the_version():
    assert CFG["metadata"]["version"].strip() == "attr: geo6d.__version__"
    assert importlib.metadata.version("geo6d") == geo6d.__version__  # the installed metadata agrees
    assert "version" not in (ROOT / "pyproject.toml").read_text().split("[build-system]")[0]


def test_licence_file_matches_the_metadata():
    assert CFG["metadata"]["license"].strip() == "MIT"
    assert CFG["metadata"]["license_files"].strip() == "LICENSE"
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "geo6d contributors" in text


def test_sdist_contains_the_tests(tmp_path):
    """Build the sdist with setuptools' PEP 517 backend (what ``python -m build --sdist`` calls)
    into a temporary folder (removed with it) and list it."""
    code = ("import sys; from setuptools import build_meta; "
            "print(build_meta.build_sdist(sys.argv[1]))")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    name = r.stdout.strip().splitlines()[-1]
    with tarfile.open(tmp_path / name) as tar:
        files = {m.name.split("/", 1)[1] for m in tar.getmembers() if m.isfile()}
    tests = {str(p.relative_to(ROOT)) for p in (ROOT / "tests").glob("*.py")}
    assert tests <= files, sorted(tests - files)
    assert {"LICENSE", "README.md", "setup.cfg", "pyproject.toml", "docs/design.md", "benchmarks/harness.py",
            "scripts/setup.sh", "geo6d/cli.py", "verification/cli.py"} <= files
    assert not [f for f in files if "__pycache__" in f or f.endswith(".pyc")]

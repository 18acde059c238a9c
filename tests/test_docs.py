"""The docs keep their promises: README's Python blocks run, no table is pasted twice, and every
file or test that the README or a docstring names exists."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
SOURCES = sorted(p for d in ("geo6d", "verification", "benchmarks", "tests") for p in (ROOT / d).rglob("*.py"))


def _python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


@pytest.mark.parametrize("i", range(len(_python_blocks(README))))
def test_readme_python_blocks_run(i):
    block = _python_blocks(README)[i]
    if "import torch" in block:
        pytest.importorskip("torch")
    exec(compile(block, f"README.md block {i}", "exec"), {})


def _tables(text: str) -> list[str]:
    tables, cur = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            cur.append(line)
        elif cur:
            tables.append("\n".join(cur))
            cur = []
    return tables


def test_no_table_appears_twice_in_the_readme():
    tables = [t for t in _tables(README) if t.count("\n") >= 2]
    dupes = {t.splitlines()[0] for t in tables if tables.count(t) > 1}
    assert not dupes, f"tables pasted more than once: {sorted(dupes)}"
    rows = [line for line in README.splitlines() if line.startswith("|") and not set(line) <= set("|-: ")]
    repeated = sorted({r for r in rows if rows.count(r) > 1})
    assert not repeated, f"table rows printed more than once: {repeated}"
    trailing = [line for line in README.splitlines() if line.startswith("|") and not line.rstrip().endswith("|")]
    assert not trailing, f"table lines with text after the last '|' (a table pasted into prose?): {trailing}"


_PATH = re.compile(r"(?<![\w/.])((?:geo6d|verification|tests|benchmarks|docs|scripts)/[\w/]+\.(?:py|md|json|sh))")


def _named_paths(text: str) -> set[str]:
    return set(_PATH.findall(text))


def _docstrings(path: Path) -> str:
    tree = ast.parse(path.read_text())
    out = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            d = ast.get_docstring(node)
            if d:
                out.append(d)
    return "\n".join(out)


def test_files_named_in_the_readme_exist():
    missing = sorted(p for p in _named_paths(README) if not (ROOT / p).exists()
                     and not p.startswith("docs/study/"))  # the study's outputs are checked by test_study
    assert not missing, f"README names files that do not exist: {missing}"


def test_files_named_in_docstrings_exist():
    missing = sorted({f"{src.relative_to(ROOT)} → {p}" for src in SOURCES for p in _named_paths(_docstrings(src))
                      if not (ROOT / p).exists()})
    assert not missing, f"docstrings name files that do not exist: {missing}"


def test_the_design_doc_is_in_the_repository():
    assert (ROOT / "docs" / "design.md").is_file()
    stale = sorted(str(p.relative_to(ROOT)) for p in SOURCES if "shared/" + "DESIGN" in p.read_text())
    assert not stale, f"still citing the design doc outside the repository: {stale}"


def test_code_quotes_no_timings():
    """Issue 21: measured figures live in benchmarks/results.json and the generated docs, not in
    comments or docstrings, where they go stale.  (Format strings that print a measured time are code.)"""
    import re

    timing = re.compile(r"\b\d[\d.,]*\s?(µs|ms)\b")
    root = Path(__file__).resolve().parents[1]
    bad = []
    for path in sorted([*(root / "geo6d").rglob("*.py"), *(root / "verification").rglob("*.py")]):
        for k, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if timing.search(line) and not re.search(r"\bf[\"']", line):
                bad.append(f"{path.relative_to(root)}:{k}: {line.strip()}")
    assert not bad, "\n".join(bad)

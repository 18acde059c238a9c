"""The README's generated sections hold what their generators produce now (never edited by hand).

The demo's first part is compared with a fresh run up to rounding: numbers below 1e-12 (identity
residuals, exact-solve errors) are rounding and differ by machine; every other number must
agree to the digits printed (relative 1e-2 of the last shown digit's magnitude)."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[+-]?\d+)?")


def _section(text: str, markers) -> str:
    begin, end = markers
    assert begin in text and end in text, f"README lacks {begin!r}"
    return text.split(begin, 1)[1].split(end, 1)[0]


def _same_up_to_rounding(a: str, b: str) -> None:
    la, lb = a.strip().splitlines(), b.strip().splitlines()
    assert len(la) == len(lb), (la, lb)
    for x, y in zip(la, lb):
        assert NUMBER.sub("#", x) == NUMBER.sub("#", y), (x, y)
        for u, v in zip(NUMBER.findall(x), NUMBER.findall(y)):
            fu, fv = float(u), float(v)
            if abs(fu) < 1e-12 and abs(fv) < 1e-12:
                continue
            assert fv == pytest.approx(fu, rel=1e-2, abs=1e-12), (x, y)


def test_demo_section_is_a_run_of_the_demo():
    pytest.importorskip("open3d")
    from geo6d.app.demo import README_MARKERS, run_core_demo

    lines: list[str] = []
    assert run_core_demo(0, out=lines.append)
    readme = _section((ROOT / "README.md").read_text(encoding="utf-8"), README_MARKERS)
    _same_up_to_rounding(readme.replace("```", ""), "\n".join(lines))


def test_verify_seeds_section_is_rendered_from_the_committed_sweep():
    import importlib.util
    import json

    spec = importlib.util.spec_from_file_location("verify_seeds", ROOT / "scripts" / "verify_seeds.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    doc = json.loads((ROOT / "docs" / "verify_seeds.json").read_text())
    readme = _section((ROOT / "README.md").read_text(encoding="utf-8"), mod.README_MARKERS)
    assert readme.strip() == mod.render_markdown(doc).strip()
    assert doc["summary"]["seeds"] >= 100 and doc["summary"]["passed"] == doc["summary"]["seeds"]


def test_benchmarks_section_is_rendered_from_the_committed_results():
    import json

    from benchmarks.render import README_MARKERS, readme_section

    results = json.loads((ROOT / "benchmarks" / "results.json").read_text())
    path = ROOT / "benchmarks" / "history.json"
    history = json.loads(path.read_text()) if path.is_file() else []
    readme = _section((ROOT / "README.md").read_text(encoding="utf-8"), README_MARKERS)
    assert readme.strip() == readme_section(results, history).strip()

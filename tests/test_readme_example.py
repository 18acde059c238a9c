"""The README's real-data worked example runs as written (train → eval → BOP CSV → score → show).

The block between the ``worked-example`` markers is run by bash in a temporary folder, with
``geo6d`` the installed command of this interpreter and ``../shared/data`` the shared data."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")
ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("GEO6D_DATA", ROOT.parent / "shared" / "data"))
pytestmark = pytest.mark.skipif(not (DATA / "lmo" / "test" / "000002" / "depth" / "000003.png").is_file(),
                                reason="real test data ../shared/data absent")


def _example() -> str:
    text = (ROOT / "README.md").read_text()
    m = re.search(r"<!-- worked-example:start -->\s*```bash\n(.*?)```\s*<!-- worked-example:end -->", text, re.S)
    assert m, "README lost its worked-example block"
    return m.group(1)


def test_worked_example_runs(tmp_path):
    script = _example().replace("../shared/data", str(DATA))
    geo6d = tmp_path / "bin" / "geo6d"
    geo6d.parent.mkdir()
    geo6d.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m geo6d "$@"\n')
    geo6d.chmod(0o755)
    env = {**os.environ, "PATH": f"{geo6d.parent}{os.pathsep}{os.environ['PATH']}", "PYTHONPATH": str(ROOT)}
    res = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    run = tmp_path / "runs" / "lmo"
    assert (run / "checkpoint.pt").is_file()
    lines = (run / "estimates.csv").read_text().splitlines()
    assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time" and len(lines) == 9  # the 8 instances of image 3
    score = json.loads((run / "score.json").read_text())
    # the 8 estimates meet the 8 targets of image 3 (the other images have no depth: not scored)
    assert score["n_results"] == score["n_considered"] == score["n_targets"] == 8
    recalls = [score[k] for k in ("recall_vsd", "recall_mssd", "recall_mspd")]
    assert all(0.0 <= r <= 1.0 for r in recalls) and score["ar"] == pytest.approx(sum(recalls) / 3)
    assert (run / "frame3.png").stat().st_size > 10_000
    assert len(list(run.glob("*worst*.png"))) == 2

"""geo6d study --curve (issue 22): one run per (row, seed) checkpointed at each budget, evaluated
there, resumable, and compared with the baseline at every budget."""
from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from geo6d.app.curves import curve_config, render_curves, run_curves  # noqa: E402
from geo6d.app.stats import paired_bootstrap  # noqa: E402
from geo6d.app.study import BASELINE, SPLIT_LABELS  # noqa: E402

DATA = dict(n_train=40, n_val=8, n_test=8, n_gap=8, grid_side=16, n_model_points=64, lmo_root=None, seed=3)
ROWS = (BASELINE, "(4) + t0/(D·d0)")


def _cfg(tmp, budgets, **over):
    kw = dict(rows=ROWS, seeds=(0, 1), data=DATA, model=dict(host="dense", width=8, hidden=8), batch_size=4,
              workers=1, cache_dir=str(tmp / "cache"), out_dir=str(tmp / "out"), n_boot=300)
    return curve_config(budgets, **{**kw, **over})


def test_curve_end_to_end_and_resumable(tmp_path):
    # 10 % of 40 crops = 4 = one batch per epoch: budgets 2, 5 steps = epochs 2, 5
    # three budgets: the middle point resumes from the first (its training stops there, not at the end)
    cfg = _cfg(tmp_path, (2, 3, 5))
    doc = run_curves(cfg, (2, 3, 5), progress=False, verbose=False)
    assert doc["budgets"] == [2, 3, 5] and doc["splits"] == ["test", "gap_lateral", "gap_depth"]
    run = tmp_path / "out" / "runs" / "4-plus-t0-dxd0" / "seed1"
    hist = json.loads((run / "metrics.json").read_text())
    assert len(hist) == 5 and json.loads((run / "config.json").read_text())["epochs"] == 5  # one schedule: 5 steps
    assert [h["lr"] for h in hist] == sorted([h["lr"] for h in hist], reverse=True)  # cosine over all 5
    for b in (2, 3, 5):
        assert json.loads((run / f"curve_{b}.json").read_text())["epoch"] == b  # evaluated where it stopped
        rec = json.loads((run / f"curve_{b}.json").read_text())["splits"]["test"]
        cell = doc["results"][str(b)]["(4) + t0/(D·d0)"]["test"]
        assert cell["correct"][1] == rec["correct"] and cell["acc"][1] == pytest.approx(rec["acc"])
        base = doc["results"][str(b)][BASELINE]["test"]
        bits = lambda c: np.array([[x == "1" for x in s] for s in c], float)  # noqa: E731
        assert cell["vs_baseline"] == paired_bootstrap(bits(cell["correct"]), bits(base["correct"]), n_boot=300,
                                                       seed=0).to_dict()
    md = (tmp_path / "out" / "results.md").read_text()
    assert "Verdict by budget" in md and f"| (4) + t0/(D·d0) | {SPLIT_LABELS['test']} |" in md and md.strip() == render_curves(doc).strip()
    assert (tmp_path / "out" / "curves.png").stat().st_size > 10_000
    # resumable: a record is read back, not retrained (the checkpoint does not move)
    ck = run / "checkpoint.pt"
    before = ck.stat().st_mtime_ns
    again = run_curves(cfg, (2, 3, 5), progress=False, verbose=False)
    assert ck.stat().st_mtime_ns == before and again["results"] == doc["results"]


def _tiny_doc(tmp_path):
    cfg = _cfg(tmp_path, (2,))
    return run_curves(cfg, (2,), progress=False, verbose=False)


def test_the_tables_and_the_plot_show_percent_by_hand(tmp_path):
    import copy

    doc = _tiny_doc(tmp_path)
    cell = doc["results"]["2"]["(4) + t0/(D·d0)"]["test"]
    cell["acc"] = [0.25, 0.5]  # mean 37.5 %, sd (ddof 1) 17.68 %
    row = next(line for line in render_curves(doc).splitlines() if line.startswith("| (4) + t0/(D·d0) | "))
    assert row.startswith("| (4) + t0/(D·d0) | 37.5 ± 17.7<br>")
    one_seed = copy.deepcopy(doc)
    one_seed["results"]["2"][BASELINE]["test"]["acc"] = [0.25]  # one seed: no spread to print
    assert f"| {BASELINE} | 25.0 |" in render_curves(one_seed).splitlines()
    from geo6d.app.curves import _figure

    fig = _figure(doc)
    try:
        lines = fig.axes[0].get_lines()  # the in-distribution panel, one line per row
        assert [ln.get_label() for ln in lines] == list(ROWS)
        assert lines[1].get_ydata().tolist() == [37.5]
        assert lines[0].get_ydata().tolist() == [100 * np.mean(doc["results"]["2"][BASELINE]["test"]["acc"])]
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)


def test_a_killed_curve_goes_on_and_the_point_is_the_run_stopped_there(tmp_path):
    """A run killed after its first point continues from the checkpoint; its 2-step point equals the
    first 2 epochs of the uninterrupted run (same bits of the evaluated correctness)."""
    full = run_curves(_cfg(tmp_path / "a", (2, 5)), (2, 5), progress=False, verbose=False)
    cfg = _cfg(tmp_path / "b", (2, 5))
    first = run_curves(cfg, (2, 5), progress=False, verbose=False)  # warm: builds the cache and the runs
    run = tmp_path / "b" / "out" / "runs" / "1-offset-xyd" / "seed0"
    (run / "curve_5.json").unlink()  # as if killed after the 5-step checkpoint, before its record
    again = run_curves(cfg, (2, 5), progress=False, verbose=False)
    assert again["results"] == first["results"]
    for b in ("2", "5"):
        assert full["results"][b][BASELINE]["test"]["correct"] == first["results"][b][BASELINE]["test"]["correct"]


def test_curve_configuration_errors(tmp_path):
    with pytest.raises(ValueError, match="positive step budgets"):
        curve_config((0, 5))
    with pytest.raises(ValueError, match="expected 'steps' = the largest budget"):
        curve_config((2, 5), steps=3)
    with pytest.raises(ValueError, match=r"whole epochs of 2 steps, got \[5\]"):  # 10 % of 80 = 8 crops, batch 4
        run_curves(_cfg(tmp_path, (2, 5), data={**DATA, "n_train": 80}), (2, 5), progress=False, verbose=False)
    from geo6d.cli import main

    assert main(["study", "--curve", "2", "--quick"]) == 2
    assert main(["study", "--curve", "2", "--scenarios", "low_data", "full"]) == 2  # one scenario per curve
    # --scenarios full: the same curve on all the training data
    assert curve_config((2, 5), scenarios=("full",)).scenarios == ("full",)
    with pytest.raises(ValueError, match="expected a fixed 'lr' and 'lambda_geo'"):
        curve_config((2, 5), lambda_geo=None)
    with pytest.raises(ValueError, match="expected a fixed 'lr' and 'lambda_geo'"):
        curve_config((2, 5), lr=None)


def test_the_default_curve_is_issue_22s_schedule():
    # issue 22: the key rows, 3 seeds, 10 % data, every split evaluated at 200, 400, 1000, 2000 and 4000 steps
    # of one schedule (steps = the largest budget) with lr and λ fixed for every row
    from geo6d.app.curves import BUDGETS, CURVE_ROWS

    assert BUDGETS == (200, 400, 1000, 2000, 4000)
    cfg = curve_config()
    assert cfg.steps == 4000 and cfg.seeds == (0, 1, 2) and cfg.scenarios == ("low_data",)
    assert cfg.rows == CURVE_ROWS == (BASELINE, "(2) + Geo head ΔABC", "(4) + t0/(D·d0)",
                                      "allocentric offset XYD + Geo ΔABC", "allocentric (4)")
    assert cfg.lr is not None and cfg.lambda_geo is not None


def test_the_curves_lr_and_lambda_are_the_committed_quick_studys_tuning():
    from pathlib import Path

    from geo6d.app.curves import CURVE_LAMBDA, CURVE_LR

    quick = Path(__file__).resolve().parents[1] / "docs" / "study" / "quick" / "results.json"
    tuning = json.loads(quick.read_text())["tuning"]
    assert (CURVE_LR, CURVE_LAMBDA) == (tuning["lr"], tuning["lambda_geo"])
    assert (curve_config().lr, curve_config().lambda_geo) == (CURVE_LR, CURVE_LAMBDA)


def test_a_curve_run_uses_the_torch_threads_it_is_given(tmp_path):
    # workers=1 runs inline: training sets this process's torch threads to the run's 'threads'
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        run_curves(_cfg(tmp_path, (2,), threads=2, rows=(BASELINE,), seeds=(0,)), (2,), progress=False,
                   verbose=False)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_comparing_two_curves_counts_and_lists_the_verdicts_that_differ(tmp_path):
    import copy

    from geo6d.app.curves import compare_curves

    doc = _tiny_doc(tmp_path)
    n_cells = len(doc["splits"])  # one budget, one row besides the baseline
    same = compare_curves(doc, doc, "new", "old")
    assert f"**{n_cells} of {n_cells} the same, 0 opposite**" in same and "| steps |" not in same
    other = copy.deepcopy(doc)
    cell = other["results"]["2"]["(4) + t0/(D·d0)"]["test"]["vs_baseline"]
    flipped = {"better": "worse", "worse": "better", "unresolved": "better"}[cell["verdict"]]
    cell.update(verdict=flipped, mean=0.5 if flipped == "better" else -0.5, lo=0.25 if flipped == "better" else -0.75,
                hi=0.75 if flipped == "better" else -0.25)
    out = compare_curves(other, doc, "new", "old")
    opposite = int(doc["results"]["2"]["(4) + t0/(D·d0)"]["test"]["vs_baseline"]["verdict"] != "unresolved")
    assert f"**{n_cells - 1} of {n_cells} the same, {opposite} opposite**" in out
    line = next(x for x in out.splitlines() if x.startswith("| 2 | (4) + t0/(D·d0) |"))
    assert line.endswith(f"| {'supported **+50.0 [+25.0, +75.0]**' if flipped == 'better' else 'contradicted **-50.0 [-75.0, -25.0]**'} |")
    seeds = copy.deepcopy(doc)
    seeds["config"]["seeds"] = [7, 8]
    with pytest.raises(ValueError, match="expected two curves of the same seeds"):
        compare_curves(seeds, doc)


@pytest.mark.parametrize("folder, rev", [("curves", "06aea02"), ("curves-full", "75fbea6")])
def test_the_committed_curve_comparison_is_the_rendering_of_the_two_curves(committed_text, folder, rev):
    """docs/curves/vs-06aea02.md, docs/curves-full/vs-75fbea6.md: each committed curve against the one it
    replaced (read from git history)."""
    from pathlib import Path

    from geo6d.app.curves import compare_curves

    docs = Path(__file__).resolve().parents[1] / "docs" / folder
    old = json.loads(committed_text(rev, f"docs/{folder}/results.json"))
    new = json.loads((docs / "results.json").read_text())
    assert (docs / f"vs-{rev}.md").read_text() == compare_curves(new, old, "this run", rev) + "\n"


def test_the_comparison_script_takes_two_studies_or_two_curves(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    from geo6d.app.curves import compare_curves

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("compare_studies", root / "scripts" / "compare_studies.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    doc = _tiny_doc(tmp_path)
    (tmp_path / "c.json").write_text(json.dumps(doc))
    out = tmp_path / "vs.md"
    assert script.main([str(tmp_path / "c.json"), str(tmp_path / "c.json"), "--labels", "x", "y", "--out", str(out)]) == 0
    assert out.read_text() == compare_curves(doc, doc, "x", "y") + "\n"
    study = root / "docs" / "study" / "results.json"
    assert script.main([str(tmp_path / "c.json"), str(study)]) == 2
    assert "expected two studies or two learning curves, got one of each" in capsys.readouterr().err

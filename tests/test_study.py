"""geo6d study: a tiny study runs end to end (tuning on val, paired intervals, claims, plots), reuses
finished runs, shares one 10 % subset across rows and seeds, and the README section is generated."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from geo6d.app import train_cli as cli  # noqa: E402
from geo6d.nn.regressor import TABLE5  # noqa: E402
from geo6d.app.stats import paired_bootstrap  # noqa: E402
from geo6d.app.study import (BASELINE, PAPER_LMO, README_MARKERS, StudyConfig, correct_bits,  # noqa: E402
                            render_markdown, render_readme, run_study)
from geo6d.nn.train import TrainConfig, _train_indices  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = dict(n_train=40, n_val=8, n_test=8, n_gap=8, grid_side=16, n_model_points=64, lmo_root=None, seed=3)
ROWS = ("(1) absolute XYD", BASELINE, "(4) + t0/(D·d0)", "pose from solver", "mean of points")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("study")
    cfg = StudyConfig(rows=ROWS, seeds=(0, 1), scenarios=("low_data", "full"), data=DATA,
                      model=dict(host="dense", width=8, hidden=8), steps=10, batch_size=4, tune_lr=(1e-3, 3e-3),
                      tune_lambda=(0.5, 1.0), workers=2, cache_dir=str(tmp / "cache"), out_dir=str(tmp / "out"),
                      n_boot=500)
    return cfg, run_study(cfg, progress=False, verbose=False), tmp


def test_tiny_study_end_to_end(tiny):
    cfg, res, tmp = tiny
    doc = json.loads((tmp / "out" / "results.json").read_text())
    assert doc["splits"] == ["test", "gap_lateral", "gap_depth"]  # no LM-O splits without lmo_root
    r = doc["results"]
    for row in ROWS:
        for sc in cfg.scenarios:
            for split in doc["splits"]:
                cell = r[row][sc][split]
                assert len(cell["acc"]) == 2 and all(0 <= a <= 1 for a in cell["acc"])
                assert [np.mean([c == "1" for c in s]) for s in cell["correct"]] == pytest.approx(cell["acc"])
                if row != BASELINE:  # the paired interval is the bootstrap of the stored correctness
                    want = paired_bootstrap(np.array([[c == "1" for c in s] for s in cell["correct"]], float),
                                            np.array([[c == "1" for c in s] for s in r[BASELINE][sc][split]["correct"]],
                                                     float), n_boot=500, seed=0)
                    assert cell["vs_baseline"] == want.to_dict()
    # "mean of points" is row (4) and the solver row is (4)'s weights: no runs of their own
    for sc in cfg.scenarios:
        for split in doc["splits"]:
            assert r["mean of points"][sc][split]["correct"] == r["(4) + t0/(D·d0)"][sc][split]["correct"]
    assert not (tmp / "out" / "runs" / "full" / "mean-of-points").exists()
    assert not (tmp / "out" / "runs" / "full" / "pose-from-solver").exists()
    # tuning: on val only, the grid reported, the choice from the grid
    tune = doc["tuning"]
    assert tune["split"] == "val" and len(tune["grid"]) == 2 + 2 * 2  # offset: 2 lr; (4): 2 lr × 2 λ
    assert tune["lr"] in cfg.tune_lr and tune["lambda_geo"] in cfg.tune_lambda
    saved = json.loads((tmp / "out/runs/full/4-plus-t0-dxd0/seed1/config.json").read_text())
    assert saved["lr"] == tune["lr"] and saved["model"]["lambda_geo"] == tune["lambda_geo"]
    assert "lambda_geo" not in json.loads((tmp / "out/runs/full/1-offset-xyd/seed0/config.json").read_text())["model"]
    # every run takes the same number of steps: 10 % of 40 crops = 4 = 1 batch → 10 epochs; all → 1 epoch
    assert len(json.loads((tmp / "out/runs/low_data/1-offset-xyd/seed0/metrics.json").read_text())) == 10
    assert len(json.loads((tmp / "out/runs/full/1-offset-xyd/seed0/metrics.json").read_text())) == 1
    md = (tmp / "out" / "results.md").read_text()
    a = np.array(r["(4) + t0/(D·d0)"]["low_data"]["test"]["acc"]) * 100
    assert f"| (4) + t0/(D·d0) | 10 % | {a.mean():.1f} ± {a.std(ddof=1):.1f} |" in md
    table_rows = [x for x in md.splitlines() if x.startswith("|") and not set(x) <= set("|-: ")]
    assert len(table_rows) == len(set(table_rows))  # one table per quantity: no row twice
    assert f"{PAPER_LMO['(4) + t0/(D·d0)']:.1f}" in md and "not comparable" in md and "Paired difference" in md
    assert md.strip() == render_markdown(doc).strip()
    # which code trained the runs: every run's record, and the header says so (geo6d._provenance)
    from geo6d._provenance import describe, source

    here = describe(source())
    assert json.loads((tmp / "out/runs/full/1-offset-xyd/seed0/study_eval.json").read_text())["source"] == source()
    assert doc["source"] == {"tables": source(), "runs": [here]}
    assert f"threads); runs trained by {here}. The paper" in md
    assert {c["claim"] for c in doc["claims"]} >= {"offset inputs beat absolute inputs (Table 5, row 1)"}
    for png in ("loss_balance.png", "accuracy_threshold.png"):
        assert (tmp / "out" / png).stat().st_size > 10_000


def test_finished_runs_are_reused(tiny):
    cfg, res, tmp = tiny
    ck = tmp / "out/runs/full/1-absolute-xyd/seed0/checkpoint.pt"
    before = ck.stat().st_mtime_ns
    again = run_study(StudyConfig(**{**cfg.__dict__, "workers": 1}), progress=False, verbose=False)
    assert ck.stat().st_mtime_ns == before
    assert again["results"] == json.loads((tmp / "out" / "results.json").read_text())["results"]


def test_one_ten_percent_subset_for_every_row_and_seed():
    a = _train_indices(400, TrainConfig(train_fraction=0.1, seed=0, data={"seed": 5}))
    b = _train_indices(400, TrainConfig(train_fraction=0.1, seed=3, data={"seed": 5}, model={"kind": "offset"}))
    c = _train_indices(400, TrainConfig(train_fraction=0.1, seed=0, data={"seed": 6}))
    assert len(a) == 40 and torch.equal(a, b) and not torch.equal(a, c)


def test_config_errors_and_quick_definition():
    with pytest.raises(ValueError, match="unknown"):
        StudyConfig(rows=("nope",))
    with pytest.raises(ValueError, match="whole number of epochs"):
        from geo6d.app.study import _epochs

        _epochs(StudyConfig(steps=7, batch_size=4), 40, 1.0)
    q = StudyConfig.quick()
    assert q.rows == tuple(TABLE5) and len(q.seeds) >= 3 and q.model["host"] == "dense"
    assert q.benchmark == "lmo_like" and q.scenarios == ("low_data",)
    assert len(StudyConfig().seeds) >= 5
    import argparse

    p = argparse.ArgumentParser()
    cli.register(p.add_subparsers())
    args = p.parse_args(["study", "--quick", "--seeds", "0", "1", "--rows", BASELINE, "--scenarios", "full",
                         "--steps", "20", "--workers", "1"])
    assert args.quick and args.seeds == [0, 1] and args.rows == [BASELINE] and args.steps == 20


@pytest.mark.parametrize("flags, changed", [((), {}), (("--rotation", "6d"), {"rotation": "6d"}),
                                            (("--input-scaling", "raw"), {"input_scaling": "raw"}),
                                            (("--host", "global", "--rotation", "quaternion"),
                                             {"host": "global", "rotation": "quaternion"})])
def test_the_study_command_changes_only_the_host_settings_it_is_given(monkeypatch, flags, changed):
    # the side studies (docs/study/quick-6d, quick-raw) are `geo6d study --quick` with one host setting changed
    import geo6d.app.study as study

    seen = []
    monkeypatch.setattr(study, "run_study", lambda cfg, **kw: seen.append(cfg) or
                        {"markdown": "", "out_dir": cfg.out_dir, "seconds": 0.0})
    assert cli.main(["study", "--quick", "--lmo-root", "", *flags]) == 0
    assert seen[0].model == {**StudyConfig.quick().model, **changed}
    assert seen[0].rows == StudyConfig.quick().rows and seen[0].steps == StudyConfig.quick().steps
    with pytest.raises(SystemExit) as e:  # argparse's own one-line error, naming the choices
        cli.main(["study", "--quick", "--rotation", "euler"])
    assert e.value.code == 2


def test_the_study_host_is_the_standardised_quaternion_dense_host_and_the_curves_resume_on_it():
    from geo6d.app.curves import curve_config
    from geo6d.nn.head import ModelConfig

    for cfg in (StudyConfig(), StudyConfig.quick()):
        mc = ModelConfig(**cfg.model)
        assert (mc.host, mc.rotation_repr, mc.scaling) == ("dense", "quaternion", "standardised")
    for folder, over in (("curves", {}), ("curves-full", {"scenarios": ("full",)})):
        # a run saved by the committed curve has this model exactly, so the curve resumes where it stopped
        assert json.loads((ROOT / "docs" / folder / "results.json").read_text())["config"]["model"] == \
            curve_config(**over).model


def test_compare_pairs_two_studies_run_by_run_and_refuses_unpaired_ones(tiny):
    import copy

    from geo6d.app.study import compare_markdown

    cfg, res, tmp = tiny
    doc = json.loads((tmp / "out" / "results.json").read_text())
    same = compare_markdown(doc, doc, "a", "b", n_boot=500)
    assert "the model settings that differ: none" in same and "| **" not in same  # a study against itself: 0
    assert same.count("+0.0 [+0.0, +0.0]") == len(ROWS) * len(cfg.scenarios) * len(doc["splits"])
    # flip one row's verdicts in one split: only that cell moves, by the accuracy difference
    other = copy.deepcopy(doc)
    cell = other["results"][BASELINE]["full"]["test"]
    cell["correct"] = ["1" * len(s) for s in cell["correct"]]
    other["config"]["model"] = {**other["config"]["model"], "rotation": "6d"}
    out = compare_markdown(other, doc, "6D", "quaternion", n_boot=500)
    assert "rotation quaternion → 6d" in out
    gain = 100 * (1 - np.mean(correct_bits(doc["results"][BASELINE]["full"]["test"]["correct"])))
    line = next(x for x in out.splitlines() if x.startswith(f"| {BASELINE} | all |"))
    assert line.split(" | ")[2].strip("*").startswith(f"+{gain:.1f}")
    # data renamed in a later version still pairs; other seeds do not
    renamed = copy.deepcopy(doc)
    renamed["config"]["data"] = {("size" if k == "grid_side" else k): v for k, v in doc["config"]["data"].items()}
    assert compare_markdown(renamed, doc, "a", "b", n_boot=500) == same
    unpaired = copy.deepcopy(doc)
    unpaired["config"]["seeds"] = [5, 6]
    with pytest.raises(ValueError, match="expected two studies of the same data, seeds and budget.*seeds"):
        compare_markdown(unpaired, doc, "a", "b")


def test_the_committed_side_study_comparisons_are_the_renderings_of_their_two_studies():
    from geo6d.app.study import compare_markdown

    docs = ROOT / "docs" / "study"
    a, b = (json.loads((docs / d / "results.json").read_text()) for d in ("quick-6d", "quick"))
    assert (docs / "quick-6d" / "vs-quaternion.md").read_text() == compare_markdown(a, b, "6D", "quaternion") + "\n"
    raw = json.loads((docs / "quick-raw" / "results.json").read_text())
    assert (docs / "quick-raw" / "vs-standardised.md").read_text() == (
        compare_markdown(raw, b, "raw", "standardised") + "\n")


def test_render_readme_between_markers(tiny, tmp_path):
    cfg, res, tmp = tiny
    readme = tmp_path / "README.md"
    begin, end = README_MARKERS
    readme.write_text(f"# x\n\n{begin}\nSTALE-TEXT\n{end}\n\ntail\n")
    assert not render_readme(tmp / "out" / "results.json", readme, check=True)
    render_readme(tmp / "out" / "results.json", readme)
    text = readme.read_text()
    assert text.startswith("# x\n\n") and text.endswith("\n\ntail\n") and "STALE-TEXT" not in text
    assert render_readme(tmp / "out" / "results.json", readme, check=True)
    with pytest.raises(ValueError, match="markers"):
        render_readme(tmp / "out" / "results.json", tmp / "out" / "results.md")


def test_the_committed_rerun_comparison_is_the_rendering_of_the_two_full_studies(committed_text):
    """docs/study/vs-9839c40.md pairs the committed full study with the one it replaced (read from git
    history: the older results.json is not kept as a file)."""
    from geo6d.app.study import compare_markdown

    old = json.loads(committed_text("9839c40", "docs/study/results.json"))
    new = json.loads((ROOT / "docs" / "study" / "results.json").read_text())
    assert (ROOT / "docs" / "study" / "vs-9839c40.md").read_text() == (
        compare_markdown(new, old, "5be528a", "9839c40") + "\n")


def test_readme_study_section_is_the_rendering_of_the_committed_results():
    results = ROOT / "docs" / "study" / "results.json"
    if not results.is_file():
        pytest.skip("no committed study results")
    assert render_readme(results, ROOT / "README.md", check=True), \
        "README's study section differs from `geo6d study --render-readme README.md` (never edit it by hand)"


def test_cli_bad_input_is_one_line_and_exit_2(capsys):
    from geo6d.cli import main

    assert main(["study", "--rows", "nope", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: expected rows from") and err.count("\n") == 1 and "Traceback" not in err
    with pytest.raises(ValueError, match="expected rows"):
        main(["--debug", "study", "--rows", "nope", "--no-progress"])


def test_a_changed_configuration_is_refused_before_training(tiny):
    cfg, res, tmp = tiny
    ck = tmp / "out/runs/full/1-absolute-xyd/seed0/checkpoint.pt"
    before = ck.stat().st_mtime_ns
    changed = StudyConfig(**{**cfg.__dict__, "lr": 5e-4, "lambda_geo": 1.0, "workers": 1})
    with pytest.raises(ValueError, match="choose another --out"):
        run_study(changed, progress=False, verbose=False)
    assert ck.stat().st_mtime_ns == before  # nothing saved was touched


def test_claim_agreement_counts_same_and_opposite_verdicts_by_hand():
    from geo6d.app.study import claim_agreement

    def doc(*verdicts):
        return {"claims": [{"claim": "c", "scenario": "low_data",
                            "splits": {f"s{i}": {"verdict": v} for i, v in enumerate(verdicts)}}]}

    a = doc("better", "worse", "unresolved", "better")
    b = doc("better", "better", "better", "unresolved")
    assert claim_agreement(a, b, "x", "y") == ("Claim verdicts of x against y: 1 of 4 the same, 1 opposite "
                                               "(supported ↔ contradicted), 2 between resolved and not.")
    assert "3 of 3 the same" in claim_agreement(doc("better", "worse", "unresolved"), a)  # only shared splits
    assert "0 of 0" in claim_agreement(a, {"claims": []})

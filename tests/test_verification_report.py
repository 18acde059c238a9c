"""The verification report: rows, table, JSON, CLI exit codes, and the failure path."""
import argparse
import json
import math
import os

import numpy as np
import pytest

pytest.importorskip("open3d")
pytest.importorskip("sympy")

from verification import FAULTS, Report, Row, run_all  # noqa: E402
from verification.cli import main, register  # noqa: E402
from verification.pipeline import FAST_CHECKS, _guard  # noqa: E402

DATA = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data")


@pytest.fixture(scope="module")
def clean_report():
    return run_all(checks=FAST_CHECKS)


def test_clean_run_passes(clean_report):
    assert clean_report.ok, clean_report.format(color=False)
    groups = {r.group for r in clean_report.rows}
    assert groups == set(FAST_CHECKS)
    assert all(r.cases > 0 and math.isfinite(r.worst) for r in clean_report.rows)
    # every derived tolerance names its formula, and the table prints it
    derived = [r for r in clean_report.rows if r.unit == "× bound"]
    assert len(derived) >= 15 and all(r.formula for r in derived)
    assert "tolerances from (docs/design.md §10):" in clean_report.format(color=False)


# The seed that CI sweeps (the committed 100-seed sweep is docs/verify_seeds.json, scripts/verify_seeds.py).
SEEDS = range(1, 10)


@pytest.mark.slow_without_jit
def test_fast_groups_pass_at_every_seed():
    failed = {}
    for seed in SEEDS:
        rep = run_all(seed=seed, checks=FAST_CHECKS)
        if not rep.ok:
            failed[seed] = [(r.check, r.worst, r.tolerance) for r in rep.failures]
    assert not failed, failed


def test_a_group_alone_draws_the_cases_of_the_full_run():
    # each group has its own random stream: --only G reproduces the full run's rows for G
    full = run_all(seed=4, checks=("umeyama", "pipeline", "solver"))
    alone = run_all(seed=4, checks=("solver",))
    assert [r for r in full.rows if r.group == "solver"] == alone.rows
    assert [r for r in full.rows if r.group == "umeyama"] == run_all(seed=4, checks=("umeyama",)).rows


def _ulp_noise(monkeypatch, ulps: int, seed: int):
    """Emulate another CPU's float32 rounding: the ray caster's float32 outputs moved by up to ±ulps."""
    import geo6d.sim.render as render_mod

    cast = render_mod._cast
    rng = np.random.default_rng(seed)

    def noisy_cast(meshes_cam, rays):
        t_hit, label, prim, uvs = cast(meshes_cam, rays)

        def shift(a):
            k = rng.integers(-ulps, ulps + 1, size=a.shape)
            out = a.astype(np.float32).copy()
            for _ in range(ulps):
                up, down = k > 0, k < 0
                out[up] = np.nextafter(out[up], np.float32(np.inf))
                out[down] = np.nextafter(out[down], np.float32(-np.inf))
                k = k - np.sign(k)
            return out

        return shift(t_hit), label, prim, shift(uvs)

    monkeypatch.setattr(render_mod, "_cast", noisy_cast)


@pytest.mark.slow_without_jit
@pytest.mark.parametrize("seed", [0, 7])
def test_report_passes_under_another_machines_rounding(monkeypatch, seed):
    _ulp_noise(monkeypatch, 4, seed)
    rep = run_all(seed=seed, checks=FAST_CHECKS)
    assert rep.ok, rep.format(color=False)


@pytest.mark.parametrize("fault", FAULTS)
def test_corrupted_input_turns_rows_red(fault):
    rep = run_all(checks=("pipeline",), fault=fault)
    assert not rep.ok
    failed = {r.check for r in rep.failures}
    assert any(c.startswith("(a)") for c in failed) or fault == "mirror_x"
    assert any(c.startswith("(b)") for c in failed) and any(c.startswith("(c)") for c in failed)
    text = rep.format(color=True)
    assert "\033[31m" in text and "FAIL" in text
    assert "FAILED" in rep.format(color=False)


def test_row_semantics():
    assert Row("g", "c", 1, 0.5, 1.0).passed
    assert not Row("g", "c", 1, 1.5, 1.0).passed
    assert not Row("g", "c", 1, float("nan"), 1.0).passed
    assert Row("g", "c", 1, 2.0, 1.0, comparison=">=").passed
    assert not Row("g", "c", 1, 0.5, 1.0, comparison=">=").passed
    skipped = Row("g", "c", 0, float("nan"), 0.0, skipped=True)
    assert skipped.passed and skipped.status == "skip"
    rows = _guard("boom", lambda: 1 / 0)
    assert len(rows) == 1 and not rows[0].passed and "ZeroDivisionError" in rows[0].detail


def test_json_round_trip(tmp_path, clean_report):
    path = tmp_path / "sub" / "report.json"
    clean_report.write_json(path)
    doc = json.loads(path.read_text())
    assert doc["ok"] is True and doc["n_rows"] == len(clean_report.rows) == len(doc["rows"])
    row = doc["rows"][0]
    assert set(row) >= {"group", "check", "cases", "worst", "tolerance", "unit", "status", "passed"}
    assert not [p for p in os.listdir(path.parent) if p.startswith(".verify-")]  # no temp left
    bad = Report([Row("g", "c", 1, float("nan"), 1.0)])
    assert json.loads(bad.to_json())["rows"][0]["worst"] is None


def test_cli_exit_codes_and_json(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["--only", "umeyama", "--json", str(out), "--no-color"]) == 0
    assert json.loads(out.read_text())["ok"] is True
    assert main(["--only", "pipeline", "--inject-fault", "pose_offset", "--no-color"]) == 1
    assert "FAIL" in capsys.readouterr().out


def test_register_adds_verify_subcommand():
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="cmd"))
    args = parser.parse_args(["verify", "--only", "identity", "--json", "x.json"])
    assert args.func.__name__ == "run" and args.only == ["identity"] and args.json == "x.json"


def test_bad_data_dir_is_a_failed_row(tmp_path):
    rep = run_all(tmp_path / "nope", checks=("real",))
    assert not rep.ok and rep.rows[0].group == "real"


@pytest.fixture(scope="module")
def real_report():
    if not os.path.isdir(os.path.join(DATA, "lmo")):
        pytest.skip("shared data not present")
    return run_all(DATA, checks=("real",))


def test_real_data_rows_present(real_report):
    rep = real_report
    checks = [r.check for r in rep.rows]
    assert any("LM-O" in c for c in checks) and any("YCB-V" in c for c in checks)
    # exactness of the identity on real points holds regardless of ICP
    exact = [r for r in rep.rows if "object_targets(GT)" in r.check]
    assert exact and all(r.passed for r in exact)


def test_real_data_robust_rows_and_exclusions(real_report):
    rep = real_report
    e_rows = [r for r in rep.rows if "(e)" in r.check and "reports supported" not in r.check]
    assert len(e_rows) == 9 and all(r.cases > 0 for r in e_rows)
    # what the default (gated) robust solve vouches for is accurate: never vouched-for and wrong
    vouched = [r for r in e_rows if "vouched for" in r.check]
    assert len(vouched) == 3 and all(r.passed and r.worst == 0 for r in vouched)
    # solve_pose_robust's diagnostics are true on the real crops: every accurate fit says supported
    sup = [r for r in rep.rows if "reports supported" in r.check]
    assert len(sup) == 6 and all(r.passed and r.worst == 1.0 for r in sup)
    # the stated exclusion (visib_fract < 0.5) names what it left out
    assert any("obj 1 (visib_fract 0.20" in r.detail for r in rep.rows)
    # YCB-V: the robust solver on the whole mask passes, where plain solve_pose is metres off
    ycb = [r for r in e_rows if "YCB-V" in r.check]
    assert ycb and all(r.passed for r in ycb)
    assert all("plain solve_pose" in r.detail for r in e_rows if r not in vouched)


@pytest.fixture(scope="module")
def data_report():
    if not os.path.isdir(os.path.join(DATA, "lmo")):
        pytest.skip("shared data not present")
    return run_all(DATA)


def test_data_report_has_no_failing_rows(data_report):
    assert any(r.group == "real" for r in data_report.rows)
    assert data_report.ok, "\n".join(f"{r.check}: {r.worst:.3g} (tol {r.tolerance:g}) {r.detail}"
                                     for r in data_report.failures)


def test_real_icp_rows_split_convergence_and_annotation(data_report):
    real = [r for r in data_report.rows if r.group == "real"]
    assert not [r for r in real if r.check.endswith("ICP point-to-plane vs GT: rotation")]  # replaced
    conv = [r for r in real if "(convergence)" in r.check]
    annot = [r for r in real if "(annotation agreement)" in r.check]
    # 3 frames × 2 methods × (rotation, translation), each with its stated tolerance
    assert len(conv) == len(annot) == 12
    assert {(r.unit, r.tolerance) for r in conv} == {("deg", 1.0), ("mm", 3.0)}
    assert {(r.unit, r.tolerance) for r in annot} == {("deg", 10.0), ("mm", 15.0)}
    assert all("not geo6d" in r.detail for r in annot)
    e_t = [r for r in real if "|Δt| / (rms·d0/depth_spread)" in r.check]
    assert len(e_t) == 6 and all(r.tolerance == 2.0 and r.cases > 0 for r in e_t)


def test_real_rows_are_deterministic(real_report):
    # same seed -> identical worst values, bit for bit (Open3D single-threaded in the real checks)
    again = run_all(DATA, checks=("real",))
    assert [r.check for r in again.rows] == [r.check for r in real_report.rows]
    for a, b in zip(real_report.rows, again.rows):
        assert a.worst == b.worst or (math.isnan(a.worst) and math.isnan(b.worst)), a.check


def test_informational_rows_show_but_do_not_decide():
    from verification.report import Report, Row

    over = Row("real", "third-party measurement", 3, 12.0, 10.0, "deg", informational=True)
    ok = Row("real", "geo6d check", 3, 1.0, 2.0)
    rep = Report([over, ok])
    assert rep.ok and over.status == "info: over" and not over.within
    assert "info: over" in rep.format(color=False)
    assert Report([over, Row("real", "geo6d check", 3, 3.0, 2.0)]).ok is False


def test_real_icp_rows_are_informational(data_report):
    real = [r for r in data_report.rows if r.group == "real"]
    assert all(r.informational for r in real if "(convergence)" in r.check or "(annotation agreement)" in r.check)
    assert not any(r.informational for r in real if "solve_pose" in r.check)

"""The benchmark harness and the README renderer (not the timings themselves)."""
import json

import pytest

from benchmarks.harness import timeit_many
from benchmarks.render import render_readme


def test_timeit_many_interleaves_and_counts_calls():
    calls = {"a": 0, "b": 0}
    order = []

    def make(name):
        def fn():
            calls[name] += 1
            order.append(name)
        return fn

    out = timeit_many({"a": make("a"), "b": make("b")}, repeat=5, min_time=0.0, warmup=1)
    assert set(out) == {"a", "b"} and all(v > 0 for v in out.values())
    # warm-up, then the sizing call, which counts as the first sample of a call slower than
    # min_time; then the 4 other samples of one call each, alternating a, b, a, b, ...
    assert calls == {"a": 6, "b": 6}
    assert order == ["a", "a", "b", "b"] + ["a", "b"] * 4


def fake_results(numpy_s, floor_s, reused=(0.010, 0.006)):
    seconds = {"geo6d": 1.6e-4, "geo6d, threads=2": 1e-4, "numpy": numpy_s, "torch": 8e-4, "floor": floor_s}
    batch = {"sample_batch + Workspace, 1 thread": reused[0], "sample_batch + Workspace, 2 threads": reused[1],
             "sample_batch, 1 thread": 0.02, "sample_batch, 2 threads": 0.016, "sample loop, 1 thread": 0.03,
             "floor (fresh copy of the batch's bytes)": 0.015}
    return {"machine": {"cpu": "test"}, "quick": True, "started": "now",
            "features": {"rows": [{"n": 16_384, "bytes_in": 1, "bytes_out": 2, "seconds": seconds}],
                         "batch": {"crops": 64, "n": 16_384, "bytes_out": 71e6, "seconds": batch}}}


@pytest.mark.parametrize("numpy_s, floor_s, reused, verdicts", [
    (1.5e-3, 5e-5, (0.010, 0.006), ["met", "met", "met", "met"]),
    (4e-4, 2e-5, (0.010, 0.009), ["**missed**", "met", "**missed**", "**missed**"]),
])
def test_readme_verdicts_follow_the_numbers(tmp_path, numpy_s, floor_s, reused, verdicts):
    render_readme(fake_results(numpy_s, floor_s, reused), tmp_path)
    text = (tmp_path / "README.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| features N=16k") or line.startswith("| batch")]
    assert [r.split("|")[4].strip() for r in rows] == verdicts
    assert f"{numpy_s / 1.6e-4:.1f}× (threads=2: {numpy_s / 1e-4:.1f}×)" in text
    assert ("## Where a target is missed, and why" in text) == (verdicts != ["met"] * 4)
    assert (tmp_path / "scaling.png").stat().st_size > 1000
    json.dumps(fake_results(numpy_s, floor_s))  # results are plain JSON


def test_targets_show_the_range_of_every_recorded_run(tmp_path):
    """history.json: each full run's target values; the table gives this run's value and the range
    over the full runs (quick ones not counted), with how many runs and CPU models, and in how many
    of them the target was met (issue 20: the spread seen, not one run's figure)."""
    from benchmarks.render import history_entry, readme_section

    runs = [fake_results(t, 5e-5) for t in (1.5e-3, 0.8e-3, 2.4e-3)]
    history = [{**history_entry(r, ["features"]), "cpu": cpu, "quick": False} for r, cpu in zip(runs, ["A", "B", "A"])]
    history.append({**history_entry(fake_results(9e-3, 5e-5), ["features"]), "quick": True})  # not counted
    assert history[0]["targets"]["features N=16k vs numpy"] == pytest.approx(1.5e-3 / 1.6e-4)
    assert history_entry(runs[0], ["pose"])["targets"] == {}  # a module that did not run adds nothing
    render_readme(runs[0], tmp_path, history)
    row = next(line for line in (tmp_path / "README.md").read_text().splitlines()
               if line.startswith("| features N=16k vs numpy"))
    assert row.split("|")[3].strip().startswith("9.4×") and row.split("|")[5].strip() == "5.00× – 15.00× (3, 2)"
    # the target's own rule (≥ 8×) applied to every recorded value: 9.4× and 15× meet it, 5× does not
    assert row.split("|")[6].strip() == "2 of 3 runs"  # this run's CPU ("test") is none of the runs'
    section = readme_section(runs[0], history)
    assert "the 3 full runs recorded" in section and "(2 CPU models)" in section and row in section
    for cpu, met in (("A", "2 of 2"), ("B", "0 of 1")):  # A's runs gave 9.4× and 15×, B's 5×
        here = {**runs[0], "machine": {"cpu": cpu}}
        render_readme(here, tmp_path, history)
        row = next(line for line in (tmp_path / "README.md").read_text().splitlines()
                   if line.startswith("| features N=16k vs numpy"))
        assert row.split("|")[6].strip() == f"2 of 3 runs; this CPU: {met}"
        assert f"this CPU: {met} |" in readme_section(here, history)
    render_readme(runs[0], tmp_path, [])
    assert "| one run | – |" in (tmp_path / "README.md").read_text()


def test_the_code_each_module_measured_is_recorded_and_named(tmp_path, monkeypatch):
    """results.json keeps geo6d._provenance.source() per module that ran (a partial run merges the
    older modules' with theirs); history entries and the README header name it ("not recorded" before)."""
    import benchmarks.__main__ as bench
    from benchmarks.render import code_text, history_entry

    a = {"version": "0.1.0", "commit": "a" * 40, "dirty": False}
    b = {"version": "0.1.0", "commit": "b" * 40, "dirty": True}
    res = fake_results(1.5e-3, 5e-5)
    assert code_text(res) == "not recorded" and history_entry(res, ["features"])["code"] == ["not recorded"]
    res["sources"] = {"features": a}
    render_readme(res, tmp_path)
    assert "on now; code measured: geo6d 0.1.0 at aaaaaaa." in (tmp_path / "README.md").read_text()
    assert history_entry(res, ["features"])["code"] == ["geo6d 0.1.0 at aaaaaaa"]
    res["pose"], res["sources"]["pose"] = {"rows": []}, b
    assert code_text(res) == "geo6d 0.1.0 at aaaaaaa (features); geo6d 0.1.0 at bbbbbbb + local changes (pose)"
    # the runner records it: a partial run of one stub module over the committed-looking results
    out = tmp_path / "bench"
    out.mkdir()
    (out / "results.json").write_text(json.dumps({**fake_results(1.5e-3, 5e-5), "machine": bench.machine()}))
    stub = type("M", (), {"run": staticmethod(lambda quick: {"rows": []})})
    monkeypatch.setattr(bench.importlib, "import_module", lambda name: stub)
    monkeypatch.setattr(bench._provenance, "source", lambda: dict(b))
    monkeypatch.setattr(bench, "render_readme", lambda *a, **k: None)
    assert bench.main(["--only", "pose", "--quick", "--out", str(out)]) == 0
    saved = json.loads((out / "results.json").read_text())
    assert saved["sources"] == {"pose": b} and "features" in saved  # the merged module: not recorded
    assert code_text(saved) == "geo6d 0.1.0 at bbbbbbb + local changes (pose); not recorded (features)"


def test_readme_names_the_batches_where_open3d_wins(tmp_path):
    def row(b, ours, o3d):
        return {"b": b, "n": 500, "seconds": {"geo6d": ours, "open3d loop": o3d, "numpy SVD loop": 1.0}}

    pose = {"umeyama": [row(1, 3e-5, 1e-5), row(100, 5e-4, 9e-4), row(1000, 6e-3, 1e-2)],
            "umeyama_one": {"umeyama, one problem": 3e-5, "its kernel alone": 1e-5},
            "solve_pose": [{"n": 1024, "seconds": {"solve_pose": 1e-4, "umeyama (same N)": 3e-5}}]}
    render_readme({"machine": {"cpu": "test"}, "quick": True, "started": "now", "pose": pose}, tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "| Umeyama B=1000 vs open3d loop | > 1× | 1.7× | met |" in text
    assert "slower for small batches (B = 1: 30 µs against 10 µs)" in text
    assert "compiled kernel alone 10 µs" in text and "From B = 100 on" in text


def test_readme_says_when_the_thread_split_did_not_pay(tmp_path):
    res = fake_results(1e-3, 4e-5)
    seconds = res["features"]["rows"][0]["seconds"]
    render_readme(res, tmp_path)
    assert "did not pay" not in (tmp_path / "README.md").read_text()
    seconds["geo6d, threads=2"] = 2e-4  # slower than the serial 1.6e-4
    render_readme(res, tmp_path)
    assert "did not pay at 16k (serial / threads=2: 0.80×" in (tmp_path / "README.md").read_text()
    res["features"]["parallel_min_pixels"] = 32768  # a run whose 16k crop is below the split's threshold
    render_readme(res, tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "did not pay" not in text and "At 16k `threads=2` runs serial" in text and "(32768)" in text
    assert "splits crops of ≥ 32768 mask pixels" in text


def test_readme_renders_the_compile_rows(tmp_path):
    row = {"seconds_per_step": {"eager": 0.04, "compiled": 0.025}, "speedup": 1.6, "first_compiled_step_s": 42.0,
           "setup": "batch 32"}
    compile_ = {"hosts": {"global": row, "dense": dict(row, speedup=0.9)}, "description": "test"}
    render_readme({"machine": {"cpu": "test"}, "quick": True, "started": "now", "compile": compile_}, tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "| global | batch 32 | 40.0 | 25.0 | 1.60× | 42 s |" in text
    assert "| dense | batch 32 | 40.0 | 25.0 | 0.90× | 42 s |" in text


def _cold_seconds(imp, first, later):
    return {"processes": 3, "import_s": imp, "first_calls_s": first, "import_and_first_s": imp + first,
            "process_wall_s": imp + first + 0.1, "later_calls_s": later, "first_call_per_model_s": {}}


def test_readme_renders_the_adds_real_and_cold_tables(tmp_path):
    seconds = {"geo6d": 1e-3, "scipy cKDTree per pose": 3e-2, "torch cdist": 5e-2}
    cold = {"b": 100, "repeat": 3, "empty_cache_repeat": 1, "sets": {"LM-O driller": {
        "models": {"obj_000008": 10_215},
        "seconds": {"geo6d": _cold_seconds(0.5, 0.3, 0.06),
                    "scipy cKDTree per pose": _cold_seconds(0.4, 1.6, None),
                    "geo6d, empty numba cache": _cold_seconds(0.5, 30.0, 0.06)}}}}
    adds = {"rows": [{"b": 1, "m": 500, "seconds": seconds}], "started": "then", "cold": cold,
            "real": [{"set": "LM-O driller", "model": "obj_000008", "m": 10_215, "b": 100,
                      "seconds": {"geo6d": 0.05, "scipy cKDTree per pose": 1.5}}]}
    render_readme({"machine": {"cpu": "test"}, "quick": True, "started": "now", "adds": adds}, tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "| LM-O driller (obj_000008) | 10,215 | 100 | 50,000 µs | 1,500.0 ms | 30.0× |" in text
    assert "| LM-O driller (10,215 points) | geo6d | 0.50 s | 0.30 s | 0.80 s | 0.06 s | 2.50× |" in text
    assert "| LM-O driller (10,215 points) | scipy cKDTree per pose | 0.40 s | 1.60 s | 2.00 s | – | 1.00× |" in text
    assert "| geo6d, empty numba cache | 0.50 s | 30.00 s | 30.50 s | 0.06 s | 0.07× |" in text
    assert ("| ADD-S cold process, LM-O driller, B=100: import + first call vs cKDTree per pose | > 1× | 2.50× "
            "| met |") in text
    assert "run on then by `python -m benchmarks.bench_adds`" in text


def test_adds_cold_child_agrees_with_ckdtree(tmp_path):
    """The fresh-process child of the cold benchmark runs both ways and they agree (tiny model)."""
    import numpy as np

    from benchmarks.bench_adds import _child, model, poses

    Re, te, Rg, tg = poses(2)
    np.savez(tmp_path / "d.npz", Re=Re, te=te, Rg=Rg, tg=tg, tiny_pts=model(200))
    ours = _child("geo6d", str(tmp_path / "d.npz"))
    ref = _child("ckdtree", str(tmp_path / "d.npz"))
    np.testing.assert_allclose(ours["values"]["tiny"], ref["values"]["tiny"], rtol=1e-10)
    assert set(ours["first"]) == {"tiny"} and ours["later"]["tiny"] > 0 and ref["later"] == {}
    assert ours["import"] > 0 and ours["wall"] > ours["import"]


@pytest.mark.parametrize("rule, value, ok", [((">=", 8), 8.0, True), ((">=", 8), 7.99, False), ((">", 1), 1.0, False),
                                             (("<=", 1.3), 1.3, True), (("<", 0.5), 0.5, False)])
def test_target_rules_hand_checked(rule, value, ok):
    from benchmarks.render import meets

    assert meets(rule, value) is ok


def test_outermost_compile_seconds_hand_worked():
    """The cold benchmark's compile share: nested compiles count once, only inside the window."""
    from benchmarks.bench_cold import outermost_seconds

    buf = [(1.0, True), (1.5, True), (2.0, False), (3.0, False),  # 1–3 with a nested 1.5–2: 2 s
           (4.0, True), (4.5, False),                            # 0.5 s
           (9.0, True), (9.5, False)]                             # outside the window
    assert outermost_seconds(buf, 0.5, 5.0) == pytest.approx(2.5)
    assert outermost_seconds(buf, 3.5, 5.0) == pytest.approx(0.5)


def _cold_result(**extra) -> dict:
    """A cold-start result of bench_cold.run's shape, its numbers hand-picked: worst first sample 3.6 s,
    one kernel ``_k`` compiling 3.0 s of the median process's 3.5 s."""
    stats = {k: {"median": v, "min": v, "max": v} for k, v in
             (("import_s", 0.4), ("first_sample_s", 3.6), ("first_solve_s", 2.0), ("later_sample_s", 1e-3),
              ("later_solve_s", 1e-3))}
    return {"processes": 3, "empty_cache": stats, "warm_cache": stats,
            "first_sample_breakdown": {"first_sample_s": 3.5, "compiling_s": 3.0,
                                       "passes": {"geo6d.sample._k": {"typing": 1.0, "lowering": 1.5, "total": 3.0}}},
            **extra}


def test_cold_start_note_splits_the_first_call(tmp_path):
    cold = _cold_result(kernels={"geo6d.sample._k": 1})
    render_readme({"machine": {"cpu": "test"}, "quick": True, "started": "now", "cold": cold}, tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "**The first `geo6d.sample` with an empty numba cache: 3.60 s in the worst process" in text
    assert "`_k` 3.00 s (type inference 1.00 s, lowering with LLVM's optimisation 1.50 s)" in text
    assert "The other 0.50 s is outside numba's compile events" in text


def test_fresh_processes_keep_python_bytecode(monkeypatch, tmp_path):
    """The cold benchmarks' processes import geo6d's bytecode as a user's copy has it, even where the
    environment forbids writing it: a child with fresh_process_env writes __pycache__ for a new module."""
    import subprocess
    import sys

    from benchmarks.harness import fresh_process_env

    monkeypatch.setenv("PYTHONDONTWRITEBYTECODE", "1")
    (tmp_path / "probe_mod.py").write_text("X = 1\n")
    env = fresh_process_env(EXTRA_FLAG="1")
    assert "PYTHONDONTWRITEBYTECODE" not in env and env["EXTRA_FLAG"] == "1"
    subprocess.run([sys.executable, "-c", "import probe_mod"], cwd=tmp_path, env=env, check=True)
    assert list((tmp_path / "__pycache__").glob("probe_mod.*.pyc"))


@pytest.mark.parametrize("ckdtree_first, noted", [(0.2, True), (2.0, False)])
def test_cold_adds_note_only_where_cKDTree_wins(tmp_path, ckdtree_first, noted):
    def side(imp, first, later):
        return {"processes": 3, "import_s": imp, "first_calls_s": first, "import_and_first_s": imp + first,
                "process_wall_s": imp + first + 0.1, "later_calls_s": later, "first_call_per_model_s": {"m": first}}

    cold = {"b": 100, "repeat": 3, "empty_cache_repeat": 1, "bytecode": True, "sets": {"one model": {
        "models": {"m": 2600}, "seconds": {"geo6d": side(0.4, 0.5, 0.01),
                                           "scipy cKDTree per pose": side(0.5, ckdtree_first, None)}}}}
    rows = [{"b": 10, "m": 50, "seconds": {"geo6d": 1e-3, "scipy cKDTree per pose": 2e-3, "torch cdist": 3e-3}}]
    render_readme({"machine": {"cpu": "test"}, "quick": True, "started": "now", "adds": {"rows": rows, "cold": cold}},
                  tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert ("**ADD-S in a cold process, one model: 0.78× cKDTree (wanted > 1×).**" in text) == noted
    assert ("geo6d's import 0.40 s and first call 0.50 s against cKDTree's 0.50 s and 0.20 s" in text) == noted


@pytest.mark.parametrize("rule, unit, note, text", [(("<=", 0.5), " s", "", "≤ 0.5 s"), ((">=", 8), "×", "", "≥ 8×"),
                                                   (("<=", 5), " %", "", "≤ +5 %"),
                                                   ((">", 1.2), "×", "uses both cores", "> 1.2× (uses both cores)")])
def test_wanted_text_comes_from_the_rule(rule, unit, note, text):
    """A target's "wanted" column and the notes' "wanted …" are printed from the rule that decides it."""
    from benchmarks.render import _wanted

    assert _wanted(rule, unit, note) == text


def test_step_versus_baseline_alternates_trees_and_renders_its_target(tmp_path, monkeypatch):
    """Issue 22 item 3's before/after: fresh processes alternate between the baseline's tree and this
    one; the speed-up is the ratio of the medians by row, each round's ratio gives the range, and the
    worst row decides the ≥ 1.5× target (a stub child, its numbers hand-picked)."""
    from benchmarks import bench_training as bt

    order = []
    before = iter([150.0, 200.0, 160.0])
    after = iter([100.0, 100.0, 120.0])

    def child(tree, code):
        assert code == bt.STEP_CHILD
        order.append(tree.name)
        if tree.name == "before":
            b = next(before)
            return {"(1) offset XYD ms": b, "Geo6D + Geo head ms": b + 30.0}
        a = next(after)
        return {"(1) offset XYD ms": a, "Geo6D + Geo head ms": a + 20.0}

    monkeypatch.setattr(bt, "archive_tree", lambda commit, dest: dest)
    monkeypatch.setattr(bt, "tree_child", child)
    v = bt.versus_baseline()
    assert order[0::2] == ["before"] * 3 and len(order) == 6 and "before" not in order[1::2]
    assert v["speedup"]["(1) offset XYD"] == pytest.approx(160 / 100)
    assert v["speedup"]["Geo6D + Geo head"] == pytest.approx(190 / 120)
    assert v["speedup_range"]["(1) offset XYD"] == pytest.approx([160 / 120, 200 / 100])
    r = {"machine": {"cpu": "test"}, "quick": True, "started": "now",
         "training": {"kinds": {}, "overhead": 0.01, "description": "d", "dense_step_vs_baseline": v}}
    render_readme(r, tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "(1) offset XYD 160 → 100 ms, 1.60× (rounds 1.33–2.00×)" in text
    row = next(line for line in text.splitlines() if line.startswith("| the study's training step vs"))
    assert row.split("|")[3].strip() == "worst row 1.58×" and row.split("|")[4].strip() == "met"
    # slower than 1.5× in one row: missed
    v["speedup"]["Geo6D + Geo head"] = 1.2
    render_readme(r, tmp_path)
    row = next(line for line in (tmp_path / "README.md").read_text().splitlines()
               if line.startswith("| the study's training step vs"))
    assert row.split("|")[4].strip() == "**missed**"
    # no git history: said, and no target row
    monkeypatch.setattr(bt, "archive_tree", lambda commit, dest: None)
    r["training"]["dense_step_vs_baseline"] = bt.versus_baseline()
    render_readme(r, tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "not measured, no git history holding the baseline commit" in text
    assert "| the study's training step vs" not in text


def test_first_sample_versus_baseline_alternates_and_is_reported(tmp_path, monkeypatch):
    """Issue 19's before/after of the cold first sample: fresh processes alternate between the baseline's
    tree and this one, starting with each in turn; the ratio is median after / median before, each round's
    ratio gives the range, and the cold section and the missed target's note say it (a stub child)."""
    from benchmarks import bench_cold as bc

    order = []
    before = iter([4.0, 4.4, 3.6, 4.2, 4.0])
    after = iter([3.0, 3.2, 3.1, 2.9, 3.6])

    def child(tree, code):
        assert code == bc.BASELINE_CHILD
        order.append(tree.name)
        return {"first_sample_s": next(before) if tree.name == "before" else next(after)}

    monkeypatch.setattr(bc, "archive_tree", lambda commit, dest: dest)
    monkeypatch.setattr(bc, "tree_child", child)
    v = bc.versus_baseline()
    assert len(order) == 10 and order[0] == "before" and order[2] != "before"  # pairs alternate who goes first
    assert sorted(order) == sorted(["before"] * 5 + [order[1]] * 5)
    assert v["ratio"] == pytest.approx(3.1 / 4.0)
    # rounds pair the i-th runs of each tree: 3.0/4.0, 3.2/4.4, 3.1/3.6, 2.9/4.2, 3.6/4.0
    assert v["ratio_range"] == pytest.approx([2.9 / 4.2, 3.6 / 4.0])
    cold = _cold_result(first_sample_vs_baseline=v)
    render_readme({"machine": {"cpu": "test"}, "quick": True, "started": "now", "cold": cold}, tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "4.00 s → 3.10 s, 0.78× the time (rounds 0.69–0.90×)" in text
    assert "alternating fresh processes: 0.78× its time (4.00 s → 3.10 s in this run)." in text
    monkeypatch.setattr(bc, "archive_tree", lambda commit, dest: None)
    cold["first_sample_vs_baseline"] = bc.versus_baseline()
    render_readme({"machine": {"cpu": "test"}, "quick": True, "started": "now", "cold": cold}, tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "cold-start baseline (7643b6a): not measured, no git history holding the baseline commit" in text
    assert "Side by side with the tree before" not in text


def test_archive_tree_and_tree_child_refuse_what_they_cannot_do(tmp_path):
    from benchmarks.harness import archive_tree, tree_child

    assert archive_tree("0" * 40, tmp_path / "x") is None  # no such commit
    with pytest.raises(RuntimeError, match="did not import geo6d from"):
        tree_child(tmp_path, "import json, geo6d; print(json.dumps({'geo6d': geo6d.__file__}))")


def test_floor_note_cites_the_layout_measurement(tmp_path):
    """The missed floor target's note gives the feature loop's time into the row-major (N, 7) inputs and
    into 7 separate columns, from the run's own layout measurement; without one it says neither."""
    res = fake_results(1e-3, 2e-5)  # floor missed: 1.6e-4 / 2e-5 = 8×
    render_readme(res, tmp_path)
    assert "separate columns" not in (tmp_path / "README.md").read_text()
    res["features"]["layout"] = {"n": 16_384, "seconds": {"row-major (N, 7), geo6d's loop": 3.6e-5,
                                                         "7 columns, the same arithmetic": 1.2e-5}}
    render_readme(res, tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "36 µs into the (N, 7) inputs, 12 µs for the same arithmetic into 7 separate columns (3.0×)" in text


def test_loader_section_renders_the_uint16_full_frame(tmp_path):
    """The loader section gives the full-frame call on the sensor's uint16 depth when the run measured
    it, and reads as before for runs that did not."""
    loader = {"items": 8, "epochs": 3, "frame_decode_s": 0.02,
              "items_per_s": {"PoseDataset, 0 workers": [200.0, 190.0, 210.0]},
              "full_frame_vs_crop": {"instances": 8, "full_s": 8 * 40e-6, "crop_s": 8 * 31e-6}}
    res = {"machine": {"cpu": "test"}, "quick": True, "started": "now", "loader": loader}
    render_readme(res, tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "40 µs per instance, against 31 µs on its bounding-box crop (1.29×, 8 instances; the scan follows the mask's box)." in text
    loader["full_frame_vs_crop"]["full_uint16_s"] = 8 * 44e-6
    render_readme(res, tmp_path)
    assert "; on the sensor's uint16 frame with `depth_scale`, 44 µs (only the box is converted to float)." in (
        tmp_path / "README.md").read_text()


def test_full_frame_note_gives_the_box_search_share(tmp_path):
    """A missed full-frame target is explained with the run's own box-search time; a met one is not."""
    loader = {"items": 8, "epochs": 3, "frame_decode_s": 0.02,
              "items_per_s": {"PoseDataset, 0 workers": [200.0, 190.0, 210.0]},
              "full_frame_vs_crop": {"instances": 8, "full_s": 8 * 44e-6, "crop_s": 8 * 33e-6, "box_s": 8 * 6e-6}}
    res = {"machine": {"cpu": "test"}, "quick": True, "started": "now", "loader": loader}
    render_readme(res, tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "The full-frame call takes 11 µs more per instance, of which finding the mask's box takes 6 µs" in text
    loader["full_frame_vs_crop"]["full_s"] = 8 * 40e-6  # 1.21×: met, no note
    render_readme(res, tmp_path)
    assert "finding the mask's box" not in (tmp_path / "README.md").read_text()


def test_cpu_model_tells_hosts_of_one_name_apart():
    # A VM names Milan and Turin hosts alike ("AMD EPYC"): the history must count them as two models.
    from benchmarks.harness import cpu_model

    def info(family, model, flags):
        return (f"processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: {family}\nmodel\t\t: {model}\n"
                f"model name\t: AMD EPYC\nflags\t\t: {flags}\n\nprocessor\t: 1\ncpu family\t: 99\n")

    milan, turin = cpu_model(info(25, 1, "fpu sse2 avx2")), cpu_model(info(26, 2, "fpu avx2 avx512f avx512bw"))
    assert milan == "AMD EPYC (family 25, model 1)"
    assert turin == "AMD EPYC (family 26, model 2, AVX-512)"
    assert cpu_model("model name\t: Some CPU\n") == "Some CPU"  # no family/model given: the name alone

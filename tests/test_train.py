"""geo6d train / eval: determinism, metrics files, atomic resumable checkpoints
(a real SIGKILL mid-run, then --resume, gives the uninterrupted run's weights),
safe loading, plots, the CLI, and the synthetic benchmark."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from geo6d.sim import synthetic  # noqa: E402
from geo6d.app import train_cli as cli  # noqa: E402
from geo6d.nn.train import TrainConfig, load_checkpoint, model_from_checkpoint, train  # noqa: E402

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
DATA = dict(n_train=64, n_test=16, n_gap=16, n_points=32, n_model_points=64, seed=3)


@pytest.fixture(scope="module")
def cache(synthetic_cache):  # this module's DATA benchmark (conftest.synthetic_cache)
    return synthetic_cache


def _cfg(out, cache, **kw):
    base = dict(model=dict(width=16, hidden=16), data=DATA, cache_dir=str(cache), out_dir=str(out), epochs=4,
                batch_size=16, lr=3e-3, seed=1, progress=False, threads=1)
    return TrainConfig.from_dict({**base, **kw})


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_synthetic_benchmark(cache):
    splits = synthetic.load_or_generate(synthetic.SyntheticConfig(**DATA), cache)  # from the cache
    tr, gap = splits["train"], splits["gap"]
    assert set(splits) == set(synthetic.SPLITS) and len(tr) == 64 and len(gap) == 16
    assert tr.symmetric.any() and not tr.symmetric.all()
    assert np.all(tr.mask.sum(1) >= min(32, synthetic.SyntheticConfig().min_points))
    cfg = synthetic.SyntheticConfig(**DATA)
    # the gap split is outside the training box in every coordinate
    assert np.all((tr.t[:, 2] >= cfg.train_z[0]) & (tr.t[:, 2] <= cfg.train_z[1]))
    assert np.all(gap.t[:, 2] > cfg.train_z[1]) and np.all(np.abs(gap.t[:, :2]) > cfg.train_xy[1])
    # points are the objects' surface: back in the object frame they lie within its radius
    for s in range(8):
        a = (tr.points[s][tr.mask[s]] - tr.t[s]) @ tr.R[s]
        assert np.linalg.norm(a, axis=1).max() < 0.5 * tr.diameter[tr.obj[s]] + 0.02  # + depth noise
    assert np.all(np.abs(np.einsum("sji,sjk->sik", tr.R, tr.R) - np.eye(3)) < 1e-12)
    again = synthetic.generate(synthetic.SyntheticConfig(**DATA))  # deterministic in the seed
    assert np.array_equal(again["train"].points, tr.points)
    with pytest.raises(ValueError, match="gap_xy"):
        synthetic.SyntheticConfig(gap_xy=(0.05, 0.1))
    with pytest.raises(ValueError, match="unknown"):
        synthetic.SyntheticConfig.from_dict({"n_trian": 3})


def test_resume_after_stop_equals_straight_run(tmp_path, cache):
    straight = train(_cfg(tmp_path / "a", cache), verbose=False)
    part = train(_cfg(tmp_path / "b", cache), stop_after=2, verbose=False)
    assert not part["finished"] and len(part["history"]) == 2
    done = train(_cfg(tmp_path / "b", cache), resume=True, verbose=False)
    assert done["finished"] and len(done["history"]) == 4
    assert _same(straight["model"].state_dict(), done["model"].state_dict())
    # files
    out = tmp_path / "a"
    hist = json.loads((out / "metrics.json").read_text())
    assert [h["epoch"] for h in hist] == [1, 2, 3, 4]
    assert {"train_loss", "train_rot_part", "train_trans_part", "train_geo", "test_acc", "gap_acc"} <= set(hist[0])
    assert (out / "metrics.csv").read_text().splitlines()[0].startswith("epoch,")
    for f in ("eval.json", "config.json"):
        assert (out / f).stat().st_size > 0
    assert not list(out.glob("*.png"))  # the plug-in's loop draws nothing: the application does
    from geo6d.app.plots import draw_run
    assert sorted(p.name for p in draw_run(straight)) == ["accuracy_threshold.png", "loss_balance.png"]
    for f in ("loss_balance.png", "accuracy_threshold.png"):
        assert (out / f).stat().st_size > 0
    assert draw_run(part) == []  # an unfinished run: nothing to draw
    assert not list(out.glob(".*tmp*"))  # no stray temporaries
    ck = load_checkpoint(out / "checkpoint.pt")  # weights_only=True
    assert ck["epoch"] == 4
    # resuming with a different config is refused
    with pytest.raises(ValueError, match="different"):
        train(_cfg(tmp_path / "b", cache, lr=1e-2), resume=True, verbose=False)


def test_kill_mid_run_then_resume(tmp_path, cache):
    """SIGKILL a CLI run after its first checkpoint, resume: same weights as straight."""
    ref = train(_cfg(tmp_path / "ref", cache, epochs=6), verbose=False)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "geo6d.app.train_cli", "train", "--out", str(out), "--epochs", "6", "--batch-size", "16",
           "--lr", "3e-3", "--seed", "1", "--threads", "1", "--width", "16", "--hidden", "16", "--no-progress",
           "--cache-dir", str(cache)]
    cfg_file = tmp_path / "cfg.json"
    cfg_file.write_text(json.dumps({"data": DATA}))
    cmd += ["--config", str(cfg_file)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ck = out / "checkpoint.pt"
    deadline = time.time() + 40
    while not ck.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    if not ck.exists():
        pytest.fail(f"no checkpoint before the kill: {proc.stderr.read().decode()[-2000:]}")
    epoch = load_checkpoint(ck)["epoch"]  # loadable: the write was atomic
    assert 1 <= epoch <= 6
    assert cli.main(cmd[3:] + ["--resume"]) == 0
    model, cfg = model_from_checkpoint(ck)
    assert cfg.epochs == 6
    assert _same(ref["model"].state_dict(), model.state_dict())


def test_eval_cli_and_pose_sources(tmp_path, cache):
    train(_cfg(tmp_path / "r", cache, epochs=1), verbose=False)
    ck = tmp_path / "r" / "checkpoint.pt"
    for source in ("head", "solver", "fused"):
        out = tmp_path / f"eval_{source}.json"
        assert cli.main(["eval", str(ck), "--pose-source", source, "--out", str(out), "--threads", "1"]) == 0
        rep = json.loads(out.read_text())
        assert set(rep) == {"test", "gap"} and 0 <= rep["test"]["acc"] <= 1 and rep["test"]["n"] == 16
        assert out.with_suffix(".png").stat().st_size > 0
    # the head pose of eval equals the one train measured
    hist = json.loads((tmp_path / "r" / "metrics.json").read_text())
    head = json.loads((tmp_path / "eval_head.json").read_text())
    assert np.isclose(head["test"]["adds_mean"], hist[-1]["test_adds_mean"], rtol=1e-12)


def test_cli_precedence(tmp_path):
    import argparse

    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    cli.register(sub)
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"epochs": 7, "model": {"width": 32, "lambda_geo": 0.5}, "data": {"n_train": 10}}))
    args = p.parse_args(["train", "--config", str(f), "--row", "(2) + Geo head ΔABC", "--lambda-geo", "2", "--n-train", "20",
                         "--train-fraction", "0.1", "--out", str(tmp_path / "o")])
    cfg = cli.config_from_args(args)
    assert cfg.epochs == 7 and cfg.train_fraction == 0.1 and cfg.data["n_train"] == 20
    m = cfg.model_config
    assert m.kind == "offset" and m.geo_head and m.width == 32 and m.lambda_geo == 2.0
    # a switch the row cannot honour is refused, never ignored
    args = p.parse_args(["train", "--row", "(1) offset XYD", "--lambda-geo", "2"])
    with pytest.raises(ValueError, match="geo_head=True for lambda_geo"):
        cli.config_from_args(args)
    with pytest.raises(ValueError, match="train_fraction"):
        TrainConfig(train_fraction=0.0)


def test_synthetic_on_real_lmo_models(tmp_path):
    models = Path(os.environ.get("GEO6D_DATA", ROOT.parent / "shared" / "data")) / "lmo" / "models_eval"
    if not (models / "models_info.json").is_file():
        pytest.skip(f"LM-O models not found at {models}")
    cfg = synthetic.SyntheticConfig(models_dir=str(models), obj_ids=(1, 10), n_train=6, n_test=2, n_gap=2,
                                    n_points=32, n_model_points=64)
    splits = synthetic.load_or_generate(cfg, tmp_path)
    tr = splits["train"]
    assert list(tr.names) == ["obj_000001", "obj_000010"]
    assert list(tr.symmetric) == [False, True]  # eggbox (10) has symmetries_discrete
    info = json.loads((models / "models_info.json").read_text())
    assert np.allclose(tr.diameter, [info["1"]["diameter"] / 1000, info["10"]["diameter"] / 1000], rtol=0.02)
    assert np.all(tr.mask.sum(1) >= 3)

"""--resume and what a killed run leaves behind: paths compared resolved, a missing checkpoint
is an error, stale temporaries of atomic writes are removed, damaged render caches re-render,
and files that are not checkpoints fail with one clear error."""
from __future__ import annotations

import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

from geo6d._io import atomic_write_bytes, remove_stale_temporaries, temporary_name
from geo6d.sim import lmo_like, synthetic

DATA = dict(n_train=32, n_test=8, n_gap=8, n_points=32, n_model_points=64, seed=5)


def _dead_pid() -> int:
    """The id of a process that has exited (and been reaped)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


# ----------------------------------------------------------------------------- atomic writes
def test_stale_temporary_of_a_killed_write_is_removed(tmp_path):
    target = tmp_path / "checkpoint.pt"
    dead = _dead_pid()
    stale = temporary_name(target, dead)
    legacy = tmp_path / f".checkpoint.pt.tmp{dead}"  # the name before the geo6d-tmp tag
    live = temporary_name(target, os.getppid())  # a concurrent writer that is alive: kept
    other = tmp_path / f".metrics.json.geo6d-tmp{dead}"
    foreign = tmp_path / ".checkpoint.pt.tmpfoo"  # not this writer's pattern
    for p in (stale, legacy, live, other, foreign):
        p.write_bytes(b"half")
    assert stale.name == f".checkpoint.pt.geo6d-tmp{dead}"
    atomic_write_bytes(target, b"whole")  # the next write of the file cleans its own
    assert target.read_bytes() == b"whole"
    assert not stale.exists() and not legacy.exists()
    assert live.exists() and other.exists() and foreign.exists()
    assert remove_stale_temporaries(tmp_path) == [other]  # a folder: every stale one in it
    assert live.exists() and foreign.exists()
    assert remove_stale_temporaries(tmp_path / "missing" / "x") == []


# ----------------------------------------------------------------------------- render caches
def test_damaged_synthetic_cache_warns_and_renders_again(tmp_path):
    cfg = synthetic.SyntheticConfig(**DATA)
    first = synthetic.load_or_generate(cfg, tmp_path)
    path = tmp_path / f"synthetic-{cfg.key()}.npz"
    for damage in (path.read_bytes()[: path.stat().st_size // 2], b"not a zip at all", b""):
        path.write_bytes(damage)
        with pytest.raises(ValueError, match="expected an .npz written by geo6d.sim.synthetic.save"):
            synthetic.load(path)
        with pytest.warns(RuntimeWarning, match="damaged render cache"):
            again = synthetic.load_or_generate(cfg, tmp_path)
        np.testing.assert_array_equal(again["train"].points, first["train"].points)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            synthetic.load(path)  # repaired on disk
    with pytest.raises(FileNotFoundError):
        synthetic.load(tmp_path / "missing.npz")


def test_damaged_lmo_like_cache_warns_without_verbose(tmp_path):
    cfg = lmo_like.LmoLikeConfig(n_train=2, n_val=1, n_test=1, n_gap=1, grid_side=8, min_points=8, n_model_points=16,
                                 objects=("rock",))
    lmo_like.load_or_generate(cfg, cache_dir=tmp_path)
    (tmp_path / f"lmo_like-{cfg.key()}" / "config.json").write_text("{not json")
    with pytest.warns(RuntimeWarning, match="damaged render cache"):
        lmo_like.load_or_generate(cfg, cache_dir=tmp_path)


# ----------------------------------------------------------------------------- training
torch = pytest.importorskip("torch")

from geo6d.nn.train import (CHECKPOINT, TrainConfig, config_differences, load_checkpoint,  # noqa: E402
                            model_from_checkpoint, train)


@pytest.fixture(scope="module")
def cache(synthetic_cache):  # this module's DATA benchmark (conftest.synthetic_cache)
    return synthetic_cache


def _cfg(out, cache, **kw):
    base = dict(model=dict(width=8, hidden=8), data=DATA, cache_dir=str(cache), out_dir=str(out), epochs=2,
                batch_size=16, lr=3e-3, seed=1, progress=False, threads=1, plots=False)
    return TrainConfig.from_dict({**base, **kw})


def test_resume_accepts_the_same_folders_spelled_differently(tmp_path, cache, monkeypatch):
    monkeypatch.chdir(tmp_path)
    part = train(_cfg("r", os.path.relpath(cache, tmp_path)), stop_after=1, verbose=False)
    assert len(part["history"]) == 1
    # "r/" vs "r", relative vs absolute: the same folders
    done = train(_cfg(str(tmp_path / "r") + "/", str(cache) + "/"), resume=True, verbose=False)
    assert done["finished"] and len(done["history"]) == 2
    saved = _cfg("r", cache).to_dict()
    assert config_differences(_cfg(tmp_path / "r", str(cache) + "//"), saved) == []
    assert config_differences(_cfg(tmp_path / "elsewhere", cache), saved) == ["out_dir"]
    assert config_differences(_cfg("r", cache, data_path="x.npz"), {**saved, "data_path": "./x.npz"}) == []
    assert config_differences(_cfg("r", cache, data_path="x.npz"), {**saved, "data_path": "y.npz"}) == ["data_path"]


def test_resume_without_a_checkpoint_is_an_error(tmp_path, cache):
    with pytest.raises(ValueError, match="expected a checkpoint to resume at .*checkpoint.pt, got none"):
        train(_cfg(tmp_path / "mistyped", cache), resume=True, verbose=False)
    assert not (tmp_path / "mistyped" / CHECKPOINT).exists()


def test_training_removes_the_temporaries_a_killed_run_left(tmp_path, cache):
    out = tmp_path / "run"
    train(_cfg(out, cache), stop_after=1, verbose=False)
    dead = _dead_pid()
    stale = [temporary_name(out / CHECKPOINT, dead), out / f".{CHECKPOINT}.tmp{dead}",
             temporary_name(out / "config.json", dead)]
    for p in stale:
        p.write_bytes(b"half a checkpoint")
    train(_cfg(out, cache), resume=True, verbose=False)
    assert not [p for p in stale if p.exists()]
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]


def test_files_that_are_not_checkpoints(tmp_path):
    with pytest.raises(FileNotFoundError, match="expected a checkpoint file, got no such file"):
        load_checkpoint(tmp_path / "missing.pt")
    junk = tmp_path / "passwd"
    junk.write_text("root:x:0:0:root:/root:/bin/bash\n")
    with pytest.raises(ValueError, match="expected a checkpoint written by geo6d train.*torch.load cannot read"):
        load_checkpoint(junk)
    weights = tmp_path / "weights.pt"
    torch.save({"w": torch.zeros(2)}, weights)
    with pytest.raises(ValueError, match="expected a checkpoint of geo6d train .*'model' and 'config'.*got"):
        model_from_checkpoint(weights)
    with pytest.raises(ValueError, match="expected a positive data 'n_train'"):
        _cfg(tmp_path, tmp_path, data={**DATA, "n_train": 0})
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="expected 'device' cpu here"):
            train(_cfg(tmp_path / "c", tmp_path, device="cuda"), verbose=False)


def test_check_device():
    from geo6d.nn.ddp import check_device

    assert check_device("cpu") == torch.device("cpu")
    with pytest.raises(ValueError, match="expected 'device' as cpu, cuda or cuda:N, got 'gpu'"):
        check_device("gpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="expected 'device' cpu here .*got 'cuda:1'"):
            check_device("cuda:1")
    else:
        with pytest.raises(ValueError, match="expected 'device' cuda:0"):
            check_device(f"cuda:{torch.cuda.device_count()}")


def test_the_cache_folder_rule(tmp_path, monkeypatch):
    # one owner of where benchmarks are cached: the argument, else $GEO6D_CACHE, else ~/.cache/geo6d
    from geo6d._io import cache_folder

    monkeypatch.delenv("GEO6D_CACHE", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_folder() == tmp_path / "home" / ".cache" / "geo6d"
    monkeypatch.setenv("GEO6D_CACHE", str(tmp_path / "env"))
    assert cache_folder() == tmp_path / "env"
    assert cache_folder(tmp_path / "given") == tmp_path / "given"
